"""The hand-over lever: ADMM for K outer iterations with the default settings, then the joint
AL-iLQR (the centralized Newton-type solve, `jaxadmm.team.joint`) from ADMM's controls, against
the joint solve from the config's guess ("cold").

A coordination phase with second-order information across the split is the lever the
convergence notes name; the joint AL-iLQR's inner iLQR pass on the stacked team is such a step
(the Gauss-Newton Hessians of every body, the coupling rows in its penalty), so handing ADMM's
iterate to it is the simplest form of that lever. Variants per K: the joint solve starts from
ADMM's multipliers mapped to the joint rows (`joint.joint_rows`) or from zero, and at the joint
settings' first penalty (1) or at 100. Every joint solve uses the config's joint settings
otherwise (`solver.joint_*`, 300 outer iterations); each ADMM row stops at K outer
iterations (or earlier when its stop tests pass).

Gap: to the lowest converged joint cost of the problem's rows (the cold solve included).
Times: one call after compilation and a first, untimed call, up to `block_until_ready`;
"ADMM + joint" adds ADMM's K iterations to the joint solve's time.

    python experiments/handover.py [--out FILE] [--json FILE]   # R19 A, B, C, the doorway and
                                                                # five generated teams
    python experiments/handover.py --quick                      # R19 B, K = 5 (the tests)
"""

from __future__ import annotations

import argparse
import datetime
import platform
import time

import common
import jax
import numpy as np

from jaxadmm.app import build
from jaxadmm.app import solve as solver
from jaxadmm.core.status import Status
from jaxadmm.team import admm, joint
from jaxadmm.team import model as tm

common.enable_x64()

CONFIG_PROBLEMS = {
    "R19 A": "r19_2di_2d",
    "R19 B": "r19_3di_3d",
    "R19 C": "r19_3quad",
    "doorway": "ral20_doorway",
}
GENERATED = ("g02", "g03", "g06", "g07", "g10")  # tests/team_generator.py teams, by prefix
# (K, first joint penalty, multipliers from ADMM)
VARIANTS = ((10, 1.0, True), (10, 1.0, False), (10, 100.0, True), (40, 1.0, True))
QUICK = dict(problems=("R19 B",), variants=((5, 1.0, True),))


def problems(labels):
    """label -> config, for config labels and generated-team prefixes."""
    teams = {t.name[:3]: t for t in common.generated_teams()}
    out = {}
    for label in labels:
        if label in CONFIG_PROBLEMS:
            out[label] = common.load(CONFIG_PROBLEMS[label])
        else:
            t = teams[label]
            out[t.name] = common.load(t.base, overrides=t.overrides)
    return out


def _timed(program, *args):
    t0 = time.perf_counter()
    out = jax.block_until_ready(program(*args))
    return out, time.perf_counter() - t0


def run_problem(label, config, variants, log=print) -> list[dict]:
    """The cold joint solve and every hand-over variant of one problem. -> rows."""
    s = config.solver
    team, data, guess = build.from_config(config)
    jset = solver.joint_settings(config)
    jstatic = dict(
        max_outer_iterations=s["max_outer_iterations"],
        inner_max_iterations=s["joint_inner_max_iterations"],
    )
    aset = solver.admm_settings(config)
    zero = None
    joint_program = None

    def joint_row(name, K, mu0, UL, UA, lam, admm_s):
        nonlocal joint_program
        settings = jset._replace(penalty_initial=np.asarray(mu0, guess.UL.dtype))
        args = (data, UL, UA, settings)
        if joint_program is None:
            joint_program = joint.solve.lower(team, *args, lam0=lam, **jstatic).compile()
            jax.block_until_ready(joint_program(*args, lam0=lam))  # a first call, untimed
        (sol, XL, UL_, XA, UA_), t = _timed(lambda *a: joint_program(*a, lam0=lam), *args)
        status = int(sol.status)
        row = dict(
            problem=label,
            variant=name,
            K=K,
            penalty=mu0,
            status=Status(status).label,
            converged=status == Status.CONVERGED,
            outer=int(sol.outer_iterations),
            inner=int(sol.inner_iterations),
            cost=float(tm.team_cost(team, data, XL, UL_, XA, UA_)),
            violation=float(sol.max_violation),
            joint_ms=1e3 * t,
            total_ms=1e3 * (t + admm_s),
        )
        log(
            f"{label}: {name} K={K} mu0={mu0}: {row['status']}, {row['outer']} outer, "
            f"cost {row['cost']:.6f}"
        )
        return row

    rows = []
    admm_runs = {}  # K -> (ADMM's solution after K outer iterations, its solve seconds)
    for K, mu0, warm in variants:
        if K not in admm_runs:
            static = dict(solver.admm_static(config, "admm"), max_outer_iterations=K)
            args = (data, guess.UL, guess.UA, aset)
            program = admm.solve.lower(team, *args, **static).compile()
            sol, _, t_admm = common.first_and_median(program, args, 1)  # a first call, untimed
            admm_runs[K] = sol, t_admm
        sol, t_admm = admm_runs[K]
        if zero is None:
            zero = jax.tree.map(np.zeros_like, sol.lam)
            cold_penalty = float(jset.penalty_initial)
            rows.append(joint_row("cold", 0, cold_penalty, guess.UL, guess.UA, zero, 0.0))
        name = "ADMM multipliers" if warm else "zero multipliers"
        row = joint_row(name, K, mu0, sol.UL, sol.UA, sol.lam if warm else zero, t_admm)
        row.update(
            admm_status=Status(int(sol.status)).label,
            admm_ms=1e3 * t_admm,
            admm_violation=float(sol.max_violation),
        )
        rows.append(row)
    best = min((r["cost"] for r in rows if r["converged"]), default=float("nan"))
    for r in rows:
        r["gap"] = r["cost"] / best - 1.0
    return rows


def report(rows, quick: bool) -> str:
    header = [
        "problem",
        "start",
        "K",
        "μ0",
        "status",
        "outer it.",
        "inner it.",
        "cost",
        "max\\|c\\|",
        "gap",
        "joint [ms]",
        "ADMM + joint [ms]",
    ]
    cells = [
        [
            r["problem"],
            r["variant"],
            str(r["K"]),
            f"{r['penalty']:g}",
            r["status"],
            str(r["outer"]),
            str(r["inner"]),
            f"{r['cost']:.6f}",
            f"{r['violation']:.1e}",
            f"{100 * r['gap']:+.2f} %",
            f"{r['joint_ms']:.0f}",
            f"{r['total_ms']:.0f}",
        ]
        for r in rows
    ]
    head = (
        f"Command: `python experiments/handover.py{' --quick' if quick else ''}`. "
        f"Date: {datetime.date.today()}. Machine: {platform.machine()} CPU, "
        f"Python {platform.python_version()}, JAX {jax.__version__}, float64."
    )
    return head + "\n\n" + common.markdown_table(header, cells) + "\n"


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--quick", action="store_true", help="R19 B, K = 5, one variant")
    p.add_argument("--out", help="write the Markdown report here")
    p.add_argument("--json", help="write the rows as JSON here")
    a = p.parse_args(argv)
    labels = QUICK["problems"] if a.quick else (*CONFIG_PROBLEMS, *GENERATED)
    variants = QUICK["variants"] if a.quick else VARIANTS
    rows = []
    for label, config in problems(labels).items():
        with build.precision(config):
            rows += run_problem(label, config, variants)
    text = report(rows, a.quick)
    print(text)
    if a.out:
        with open(a.out, "w") as f:
            f.write(text)
    common.dump_rows(a.json, rows)
    return rows


if __name__ == "__main__":
    main()
