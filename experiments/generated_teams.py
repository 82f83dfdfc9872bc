"""The solvers' defaults on teams that are in no config (tests/team_generator.py, seeded).

For each generated team (its base config's settings, with the problem, formation, load and
agent keys changed) this runs, through `jaxadmm.solve`:

- ADMM with the base config's settings (the defaults) and both stop tests;
- the joint AL-iLQR from the config's initial guess ("joint, cold");
- the joint AL-iLQR started from ADMM's plan ("joint from ADMM", `jaxadmm.team.joint.solve`
  with ADMM's controls as the initial controls).

Reported per row: status, outer iterations, solve time (one call after compilation, from
`Solution.solve_time_s`), cost, max violation, the gap to the best joint optimum (the lower
cost of the converged joint solves), the first-order certificate's relative stationarity
(`jaxadmm.team.optimality`, reported, not a stop test) and whether the exported plan's cables
pull along themselves (summary.json's `cables.realizable`). "within 1 %" is the convergence
issue's criterion: converged with both stop tests and a gap of at most 1 %.

    python experiments/generated_teams.py [--out FILE.md] [--json FILE]   # 12 teams
    python experiments/generated_teams.py --quick        # the first team, 40 outer iterations
"""

from __future__ import annotations

import argparse
import datetime
import platform
import time

import common
import jax
import numpy as np

QUICK = {"solver": {"max_outer_iterations": 40}}


def joint_from(config, UL0, UA0):
    """The joint AL-iLQR of `config` from the controls UL0, UA0. -> dict(status, converged,
    cost, violation, outer, solve_s)."""
    from jaxadmm.app import build
    from jaxadmm.app import solve as solver
    from jaxadmm.core.status import Status
    from jaxadmm.team import joint
    from jaxadmm.team import model as tm

    s = config.solver
    with build.precision(config):
        team, data, guess = build.from_config(config)
        dtype = guess.UL.dtype
        args = (data, np.asarray(UL0, dtype), np.asarray(UA0, dtype), solver.joint_settings(config))
        static = dict(
            max_outer_iterations=s["max_outer_iterations"],
            inner_max_iterations=s["joint_inner_max_iterations"],
        )
        compiled = joint.solve.lower(team, *args, **static).compile()
        t0 = time.perf_counter()
        sol, XL, UL, XA, UA = jax.block_until_ready(compiled(*args))
        t_solve = time.perf_counter() - t0
        status, violation = int(sol.status), float(sol.max_violation)
        return dict(
            status=Status(status).label,
            converged=status == Status.CONVERGED and bool(np.isfinite(violation)),
            cost=float(tm.team_cost(team, data, XL, UL, XA, UA)),
            violation=violation,
            outer=int(sol.outer_iterations),
            solve_s=t_solve,
        )


def _row(team, method, sol=None, **fields):
    """One result row from a `jaxadmm` Solution (or the fields given)."""
    from jaxadmm.app import results

    if sol is not None:
        summary = results.summary(sol)
        fields = dict(
            status=sol.status,
            converged=sol.converged,
            cost=sol.cost,
            violation=sol.max_violation,
            outer=sol.outer_iterations,
            solve_s=sol.solve_time_s,
            stationarity=sol.optimality["value"],
            realizable=summary["cables"]["realizable"],
        )
    return dict(team=team.name, method=method, **fields)


def run_team(team, quick: bool) -> list[dict]:
    """ADMM, the cold joint solve and the joint solve from ADMM's plan on one team."""
    import jaxadmm

    config = common.load(team.base, overrides=team.overrides, quick=QUICK if quick else None)
    admm = jaxadmm.solve(config, "admm")
    cold = jaxadmm.solve(config, "joint")
    warm = joint_from(config, admm.load_controls, admm.agent_controls)
    rows = [
        _row(team, "admm", admm),
        _row(team, "joint, cold", cold),
        _row(team, "joint from ADMM", **warm),
    ]
    best = min((r["cost"] for r in rows[1:] if r["converged"]), default=float("nan"))
    for r in rows:
        r["gap"] = r["cost"] / best - 1.0
        r["within_1pct"] = bool(r["converged"] and r["gap"] <= 0.01)
    return rows


def _fmt(r) -> list[str]:
    opt = lambda k, f: f.format(r[k]) if r.get(k) is not None else "–"
    return [
        r["team"],
        r["method"],
        r["status"],
        str(r["outer"]),
        f"{r['solve_s'] * 1e3:.0f}",
        f"{r['cost']:.6f}" if abs(r["cost"]) < 1e6 else f"{r['cost']:.1e}",
        f"{r['violation']:.1e}",
        f"{100 * r['gap']:+.2f} %" if abs(r["gap"]) < 1e3 else f"{r['gap']:+.1e}×",
        opt("stationarity", "{:.1e}"),
        {True: "yes", False: "no"}.get(r.get("realizable"), "–"),
    ]


HEADER = [
    "team",
    "method",
    "status",
    "outer it.",
    "solve [ms]",
    "cost",
    "max\\|c\\|",
    "gap to best joint",
    "rel. stationarity",
    "cables flyable",
]


def report(rows, quick: bool) -> str:
    """The Markdown report: how it was run, the table and the counts."""
    admm = [r for r in rows if r["method"] == "admm"]
    cold = [r for r in rows if r["method"] == "joint, cold"]
    teams = len(admm)
    lines = [
        "# The defaults on generated teams",
        "",
        f"Command: `python experiments/generated_teams.py{' --quick' if quick else ''}`. "
        f"Date: {datetime.date.today().isoformat()}. Machine: {platform.machine()}, "
        f"{platform.system()}, Python {platform.python_version()}, float64, CPU.",
        "",
        common.markdown_table(HEADER, [_fmt(r) for r in rows]),
        "",
        f"ADMM with the default settings: {sum(r['converged'] for r in admm)} of {teams} "
        f"converged, {sum(r['within_1pct'] for r in admm)} of {teams} within 1 % of the best "
        f"joint optimum; the cold joint solve: {sum(r['converged'] for r in cold)} of {teams} "
        f"converged, {sum(r['within_1pct'] for r in cold)} within 1 %.",
    ]
    return "\n".join(lines) + "\n"


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="the first team, 40 outer iterations")
    ap.add_argument("--out", help="write the Markdown report here")
    ap.add_argument("--json", help="write the rows as JSON here")
    args = ap.parse_args(argv)
    teams = common.generated_teams()[: 1 if args.quick else None]
    rows = []
    for team in teams:
        rows += run_team(team, args.quick)
        print(common.markdown_table(HEADER, [_fmt(r) for r in rows[-3:]]), flush=True)
    text = report(rows, args.quick)
    if args.out:
        with open(args.out, "w") as f:
            f.write(text)
    common.dump_rows(args.json, rows)
    print(text)
    return rows


if __name__ == "__main__":
    main()
