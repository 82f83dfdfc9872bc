"""ADMM's levers one at a time: each row toggles one solver setting of the shipped config and
reports status, outer and inner iterations, solve time, cost, the gap to the joint optimum and
whether the plan is flyable.

Problems: R19 A, B, C (configs/r19_*.toml), RAL20 doorway and slot, RAL20 point-to-point with
L = 3, 9 and 15 quadrotors (`--problems` also takes any L from 3 to 15; `--levers` picks the
levers, none for the defaults rows alone). Every row is ADMM (method "admm", sequential,
unless the row is the order lever), with `solver.max_outer_iterations = 300` and
`solver.dual_tolerance = 1e-3` (the dual test on; the RAL20 configs ship with method "joint"
and are solved with ADMM and their configs' ADMM settings here all the same). "defaults" is
that baseline; every other row changes ONE lever relative to it (turned off where the config
has it on, on where it has it off; the setting column reads "config's -> row's"):

1. penalty hold: solver.penalty_hold_iterations 50 <-> 0;
2. Newton-row penalty: the resolved solver.newton_penalty_ratio (automatic: 0.1 on the force
   model, 0.03 on the tension model) -> 1 where it is below 1, else -> 0.03;
3. presolve: solver.presolve on (load or team) -> off; off -> on with presolve_cost "team";
4. penalty schedule: "geometric" <-> "adaptive" (residual balancing, admm.Settings' defaults);
5. order: method "admm-parallel" (agents first) instead of "admm";
6. inner cost tolerance: <= 1e-5 (tight) -> 1e-3, otherwise -> 1e-6;
7. inner caps: inexact inner solves (5 iterations, 100 in the first outer iteration: the
   automatic caps of the plain coordination) <-> 100 in every outer iteration (the automatic
   caps of the sensitivity coordination);
8. first-knot penalty: the resolved solver.first_knot_penalty_ratio (automatic: 10 on the
   force model, 1 on the tension model) -> 1 where it is above 1, else -> 10;
9. agent start (quadrotor teams): the resolved solver.presolve_agents (automatic: "tracking"
   on the force model, "rollout" on the tension model) toggled between "tracking" and
   "rollout" (the agents' controls after the presolve: tracking the carried formation, or
   level thrust);
10. second solve (quadrotor teams): solver.retry_start "auto" (a solve that did not converge
   is solved once more from the other quadrotor start) <-> "none";
11. the RAL20 paper's ADMM schedule (configs/overlays/ral20_paper_stop.toml, with the dual
   test kept on) as a bundle against the default schedule, which every config runs.

Joint optimum per problem: the lower cost of the converged ones among (a) the joint AL-iLQR
(`jaxadmm.team.joint.solve`, the config's joint settings, 300 outer iterations) from the
config's initial guess and (b) the same joint solve warm-started from the controls of the
baseline ADMM result (the plan it returns, after its second solve where there was one).
Gap = (cost - best) / best. Stationarity: the plan's first-order
certificate (`jaxadmm.team.optimality`: relative stationarity with least-squares multipliers)
and whether it meets solver.optimality_tolerance, whatever the row's status.

Solves. An ADMM solve is `jaxadmm.solve(config, method)`'s (the same `admm_settings`,
`admm_static` and `admm_solution`), but its executable is compiled once per problem and static
arguments (order, schedule, presolve, caps) and reused by the rows that change only settings
(arrays; as `common.loop_solves` does). Each new executable is first called once with
tolerances that stop it after one outer iteration, so every timed call is a warm call: "solve
[ms]" is one call after compilation, up to `block_until_ready`. With several problems each
runs in a child process of its own (`run_children`: a process keeps the memory maps of every
program it compiled, and the whole study would exceed the kernel's limit in one process).

    python experiments/admm_convergence.py [--out FILE]   # everything (tens of minutes)
    python experiments/admm_convergence.py --quick        # R19 B: baseline and two levers
                                                          # (the tests)
    python experiments/admm_convergence.py --problems "R19 B" doorway [--json FILE]
    python experiments/admm_convergence.py --problems "p2p L=4" "p2p L=5" --levers
                                                          # the defaults rows only
"""

from __future__ import annotations

import argparse
import pathlib
import time

import common
import jax
import jax.numpy as jnp
import numpy as np

from jaxadmm.app import build
from jaxadmm.app import solve as solver
from jaxadmm.app.config import FIRST_KNOT_RATIO_FORCE, NEWTON_RATIO_TENSION
from jaxadmm.team import admm, optimality

common.enable_x64()

# problem label -> (config name, overrides of the problem)
PROBLEMS = {
    "R19 A": ("r19_2di_2d", {}),
    "R19 B": ("r19_3di_3d", {}),
    "R19 C": ("r19_3quad", {}),
    "doorway": ("ral20_doorway", {}),
    "slot": ("ral20_slot", {}),
}
# point-to-point with L = 3 … 15 quadrotors; the table's own rows take L = 3, 9 and 15
PROBLEMS.update({f"p2p L={L}": ("ral20_p2p", {("problem", "num_agents"): L}) for L in range(3, 16)})
TABLE = ("R19 A", "R19 B", "R19 C", "doorway", "slot", "p2p L=3", "p2p L=9", "p2p L=15")
MAX_OUTER = 300
DUAL_TOLERANCE = 1e-3
BASELINE = {
    ("solver", "max_outer_iterations"): MAX_OUTER,
    ("solver", "dual_tolerance"): DUAL_TOLERANCE,
}
# a problem whose budget had to be lowered to keep the full run short: label -> outer iterations
CAPS: dict[str, int] = {}
LEVERS = (
    "penalty hold",
    "Newton-row penalty",
    "presolve",
    "penalty schedule",
    "order",
    "inner tolerance",
    "inner caps",
    "first-knot penalty",
    "agent start",
    "second solve",
    "RAL20 paper schedule",
)
SCRIPT = pathlib.Path(__file__).resolve()
QUICK = ("R19 B", ("penalty hold", "Newton-row penalty"))
# tolerances that stop any ADMM solve after its first outer iteration (the warm-up call)
STOP_AT_ONCE = dict(constraint_tolerance=1e300, dual_tolerance=1e300)


def baseline_overrides(label):
    """The problem's own overrides, then the baseline's budget and dual test."""
    overrides = dict(PROBLEMS[label][1])
    overrides.update(BASELINE)
    if label in CAPS:
        overrides[("solver", "max_outer_iterations")] = CAPS[label]
    return overrides


def _presolve_label(s):
    return s["presolve_cost"] if s["presolve"] else "off"


def lever(name, s, caps=(5, 100), ratio=1.0, start="rollout", newton=0.03):
    """One lever relative to the baseline solver section s -> (setting, overrides, overlays),
    or (setting, overrides, overlays, method) where it changes the method; caps: the
    baseline's inner caps (every outer iteration, the first; `Config.inner_caps`); ratio: its
    first-knot penalty ratio (`Config.first_knot_ratio`); start: its agent start
    (`Config.agent_start`); newton: its Newton-row penalty ratio (`Config.newton_ratio`)."""
    S = "solver"
    if name == "penalty hold":
        new = 0 if s["penalty_hold_iterations"] > 0 else 50
        return f"{s['penalty_hold_iterations']} -> {new}", {(S, "penalty_hold_iterations"): new}, ()
    if name == "Newton-row penalty":
        new = 1.0 if newton < 1.0 else NEWTON_RATIO_TENSION
        return f"{newton:g} -> {new:g}", {(S, "newton_penalty_ratio"): new}, ()
    if name == "presolve":
        if s["presolve"]:
            return f"{_presolve_label(s)} -> off", {(S, "presolve"): False}, ()
        return "off -> team", {(S, "presolve"): True, (S, "presolve_cost"): "team"}, ()
    if name == "penalty schedule":
        old = s["penalty_schedule"]
        new = "adaptive" if old == "geometric" else "geometric"
        return f"{old} -> {new}", {(S, "penalty_schedule"): new}, ()
    if name == "order":
        return "admm -> admm-parallel", {}, (), "admm-parallel"
    if name == "inner tolerance":
        old = s["inner_cost_tolerance"]
        new = 1e-3 if old <= 1e-5 else 1e-6
        return f"{old:.0e} -> {new:.0e}", {(S, "inner_cost_tolerance"): new}, ()
    if name == "inner caps":
        # inexact inner solves (the automatic caps of the plain coordination) <-> subproblems
        # solved to their tolerance in every outer iteration; caps: the baseline's, resolved
        cap, first = caps
        new = (100, 0) if cap < 100 else (5, 100)
        overrides = {(S, "inner_max_iterations"): new[0], (S, "inner_first_max_iterations"): new[1]}
        label = f"{new[0]}/{new[1] or 'same'}"
        return (
            f"{cap}/{first if first != cap else 'same'} -> {label} (cap/first cap)",
            overrides,
            (),
        )
    if name == "first-knot penalty":
        new = 1.0 if ratio > 1.0 else FIRST_KNOT_RATIO_FORCE
        return f"{ratio:g} -> {new:g}", {(S, "first_knot_penalty_ratio"): new}, ()
    if name == "agent start":
        new = "rollout" if start == "tracking" else "tracking"
        return f"{start} -> {new}", {(S, "presolve_agents"): new}, ()
    if name == "second solve":  # ADMM's retry from the other quadrotor start, on or off
        old = s["retry_start"]
        new = "none" if old != "none" else "auto"
        return f"{old} -> {new}", {(S, "retry_start"): new}, ()
    if name == "RAL20 paper schedule":  # its stop overlay's dual test is overridden back on
        return "ral20_paper_stop.toml", {}, (common.RAL20_PAPER_STOP,)
    raise ValueError(f"unknown lever {name!r}")


def variant(label, name, base):
    """The config and method of lever `name` on problem `label` -> (setting, config, method),
    or None where the lever would not change the baseline config `base` (the agent start and
    the second solve of a team of point masses, whose carried start is exact)."""
    if name in ("agent start", "second solve") and base.problem["agent"] != "quadrotor":
        return None
    setting, overrides, overlays, method = (
        *lever(
            name,
            base.solver,
            base.inner_caps("admm"),
            base.first_knot_ratio(),
            base.agent_start(),
            base.newton_ratio(),
        ),
        "admm",
    )[:4]
    config_name = PROBLEMS[label][0]
    all_overrides = baseline_overrides(label)
    all_overrides.update(overrides)
    # an overlay comes before the overrides: the baseline's budget and dual test still hold
    config = common.load(config_name, overlays, all_overrides)
    if method == "admm" and config.to_dict() == base.to_dict():
        return None
    return setting, config, method


class Compiler:
    """Compiled programs of one problem, by their static arguments."""

    def __init__(self):
        self.programs = {}

    def get(self, key, lower, warm):
        """The program under key (lower() -> compiled; warm(compiled): one untimed call),
        -> (compiled, compile seconds, 0 when reused)."""
        if key in self.programs:
            return self.programs[key], 0.0
        t0 = time.perf_counter()
        compiled = lower().compile()
        t_compile = time.perf_counter() - t0
        warm(compiled)
        self.programs[key] = compiled
        return compiled, t_compile


def admm_solve(config, method, programs: Compiler):
    """`jaxadmm.solve(config, method)` for an ADMM method, the executable from `programs`,
    with its second solve where the first did not converge (`solve.with_retry`).
    -> jaxadmm.app.solve.Solution."""
    with build.precision(config):
        team, data, guess = build.from_config(config)
        settings = solver.admm_settings(config)
        static = solver.admm_static(config, method)
        args = (data, guess.UL, guess.UA)
        key = ("admm", team, tuple(sorted(static.items())))
        stop = settings._replace(**STOP_AT_ONCE)
        compiled, t_compile = programs.get(
            key,
            lambda: admm.solve.lower(team, *args, settings, **static),
            lambda c: jax.block_until_ready(c(*args, stop)),
        )
        t0 = time.perf_counter()
        sol = jax.block_until_ready(compiled(*args, settings))
        t_solve = time.perf_counter() - t0
        out = solver.admm_solution(
            config, method, jax.tree.map(np.asarray, sol), t_solve, t_compile
        )
        out.optimality = certificate(config, team, data, sol.UL, sol.UA, programs)
    start = config.retry_start()
    if out.converged or start is None:
        return out
    # what `jaxadmm solve` does after a solve that did not converge (`solve.with_retry`)
    return solver.with_retry(out, admm_solve(solver.retry_config(config), method, programs), start)


def certificate(config, team, data, UL, UA, programs: Compiler) -> dict:
    """The plan's first-order certificate (`jaxadmm.app.solve.certificate`'s test), its
    executable from `programs`. -> {"value", "tolerance", "passed", ...}."""
    tol = jnp.asarray(config.solver["constraint_tolerance"], UL.dtype)
    compiled, _ = programs.get(
        ("certificate", team),
        lambda: jax.jit(optimality.certify, static_argnums=0).lower(team, data, UL, UA, tol),
        lambda c: None,
    )
    c = solver.finite_certificate(compiled(data, UL, UA, tol), team, data, UL, UA, tol)
    return solver.optimality_test(c, config.solver["optimality_tolerance"])


def joint_solve(config, programs: Compiler, UL0=None, UA0=None):
    """`common.joint_solve` of `config` from the initial controls (None: the config's guess),
    its executable from `programs`. -> dict(status, converged, cost, violation, outer,
    solve_ms)."""
    out = common.joint_solve(
        config, UL0, UA0, lambda key, lower: programs.get(key, lower, lambda c: None)[0]
    )
    out["solve_ms"] = out.pop("solve_s") * 1e3
    return out


def best_joint(a, b):
    """The lower cost of the converged joint solves a and b (both unconverged: the lower of
    the two, flagged). -> (cost, which, converged)."""
    runs = [(r["cost"], which) for which, r in (("default", a), ("warm", b)) if r["converged"]]
    if runs:
        cost, which = min(runs)
        return cost, which, True
    cost, which = min((a["cost"], "default"), (b["cost"], "warm"))
    return cost, which, False


def row(label, name, setting, sol):
    inner = sol.history.get("inner_iterations", np.zeros(0, int))
    return dict(
        problem=label,
        lever=name,
        setting=setting,
        method=sol.method,
        status=sol.status,
        converged=sol.converged,
        outer=sol.outer_iterations,
        inner=int(np.sum(inner)),
        solve_ms=sol.solve_time_s * 1e3,
        compile_s=sol.compile_time_s,
        cost=sol.cost,
        violation=sol.max_violation,
        dual=float(sol.history["dual_residual"][-1]) if sol.outer_iterations else np.nan,
        flyable=bool(sol.summary()["cables"]["realizable"]),
        stationarity=sol.optimality["value"],
        stationary=sol.optimality["passed"],
    )


def run_problem(label, levers, log=print):
    """The baseline, the levers and the joint optimum of one problem -> (rows, joint)."""
    programs = Compiler()
    base = common.load(PROBLEMS[label][0], overrides=baseline_overrides(label))
    t0 = time.perf_counter()
    sol = admm_solve(base, "admm", programs)
    rows = [row(label, "defaults", "as shipped", sol)]
    log(f"{label}: defaults {sol.status} {sol.outer_iterations} ({time.perf_counter() - t0:.0f} s)")
    baseline_controls = (sol.load_controls, sol.agent_controls)
    for name in levers:
        v = variant(label, name, base)
        if v is None:
            log(f"{label}: {name}: the config has it already, no row")
            continue
        setting, config, method = v
        sol = admm_solve(config, method, programs)
        rows.append(row(label, name, setting, sol))
        log(
            f"{label}: {name} {sol.status} {sol.outer_iterations} ({time.perf_counter() - t0:.0f} s)"
        )
    a = joint_solve(base, programs)
    b = joint_solve(base, programs, *baseline_controls)
    best, which, converged = best_joint(a, b)
    joint_row = dict(
        problem=label, default=a, warm=b, best=best, best_from=which, converged=converged
    )
    for r in rows:
        r["joint_best"] = best
        r["gap"] = (r["cost"] - best) / best
    log(f"{label}: joint {a['cost']:.6f} / warm {b['cost']:.6f} ({time.perf_counter() - t0:.0f} s)")
    return rows, joint_row


def run(labels, levers=LEVERS, log=print):
    rows, joints = [], []
    for label in labels:
        r, j = run_problem(label, levers, log)
        rows += r
        joints.append(j)
    return rows, joints


def title():
    caps = "".join(f"; {k}: max_outer_iterations = {v} (capped)" for k, v in CAPS.items())
    return (
        f"ADMM levers, one at a time, against the config as shipped (every row: "
        f"max_outer_iterations = {MAX_OUTER}, dual_tolerance = {DUAL_TOLERANCE:g}, the dual "
        f"test on{caps})"
    )


def table(rows) -> str:
    header = [
        "problem",
        "lever",
        "setting",
        "status",
        "outer it.",
        "inner it. (total)",
        "solve [ms]",
        "cost",
        "gap to joint",
        "flyable",
        "stationarity",
    ]
    cells = [
        [
            r["problem"],
            r["lever"],
            r["setting"],
            r["status"],
            str(r["outer"]),
            str(r["inner"]),
            f"{r['solve_ms']:.1f}",
            f"{r['cost']:.6f}",
            f"{100 * r['gap']:+.3f} %",
            "yes" if r["flyable"] else "no",
            f"{r['stationarity']:.1e} ({'yes' if r['stationary'] else 'no'})",
        ]
        for r in rows
    ]
    return common.markdown_table(header, cells)


def joint_table(joints) -> str:
    header = ["problem", "joint (config's guess)", "joint (from ADMM defaults)", "best"]

    def cell(j):
        return f"{j['status']}, {j['outer']} it., {j['cost']:.6f}, {j['solve_ms']:.0f} ms"

    cells = [
        [
            j["problem"],
            cell(j["default"]),
            cell(j["warm"]),
            f"{j['best']:.6f} ({j['best_from']}{'' if j['converged'] else ', NOT converged'})",
        ]
        for j in joints
    ]
    return common.markdown_table(header, cells)


def report(rows, joints) -> str:
    return (
        f"{title()}\n\n{table(rows)}\n\nStationarity: the plan's relative stationarity with "
        f"least-squares multipliers (jaxadmm.team.optimality) and whether it meets the "
        f"tolerance.\n\nJoint optimum (the lower converged cost; "
        f"gap = (cost - best) / best):\n\n{joint_table(joints)}\n"
    )


def run_children(labels, levers=LEVERS, log=print):
    """Each problem in its own process (this script with --problems LABEL --levers ...,
    `common.child_json`: the whole study compiles more programs than one process may map). ->
    (rows, joints, failed labels)."""
    rows, joints, failed = [], [], []
    for label in labels:
        out, rc = common.child_json(SCRIPT, ["--problems", label, "--levers", *levers])
        if out is None:
            log(f"{label}: the child process failed (exit status {rc}); no rows")
            failed.append(label)
            continue
        rows += out["rows"]
        joints += out["joints"]
    return rows, joints, failed


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="R19 B: defaults and two levers")
    ap.add_argument(
        "--problems",
        nargs="+",
        choices=tuple(PROBLEMS),
        default=TABLE,
        help="problems (default: the table's; any p2p L=3 … L=15)",
    )
    ap.add_argument(
        "--levers",
        nargs="*",
        choices=LEVERS,
        default=LEVERS,
        help="levers (default: all; none: the defaults row and the joint optimum only)",
    )
    ap.add_argument("--out", help="also write the tables (Markdown) to this file")
    ap.add_argument("--json", help="write the rows and joint optima (JSON) to this file")
    ap.add_argument(
        "--in-process",
        action="store_true",
        help="solve several problems in this process (default: one child process each)",
    )
    args = ap.parse_args(argv)
    failed = []
    if args.quick:
        label, levers = QUICK
        rows, joints = run((label,), levers)
    elif len(args.problems) == 1 or args.in_process:
        rows, joints = run(args.problems, tuple(args.levers))
    else:
        rows, joints, failed = run_children(args.problems, tuple(args.levers))
    text = report(rows, joints)
    if failed:
        text += f"\nNo rows (the solve's process failed): {', '.join(failed)}\n"
    if args.json:
        common.dump_rows(args.json, {"rows": rows, "joints": joints})
    else:
        print(text)
    if args.out:
        with open(args.out, "w") as f:
            f.write(text)
    return rows, joints


if __name__ == "__main__":
    main()
