"""The solvers' defaults on teams that are in no config (tests/team_generator.py, seeded).

For each generated team (its base config's settings, with the problem, formation, load and
agent keys changed) this runs, through `jaxadmm.solve`:

- ADMM with the base config's settings (the defaults) and both stop tests;
- the joint AL-iLQR from the config's initial guess ("joint, cold");
- the joint AL-iLQR started from ADMM's plan ("joint from ADMM", `jaxadmm.team.joint.solve`
  with ADMM's controls as the initial controls, `common.joint_solve`).

Reported per row: status, outer iterations, solve time (one call after compilation, from
`Solution.solve_time_s`), cost, max violation, the gap to the best joint optimum (the lower
cost of the converged joint solves), the first-order certificate's relative stationarity
(`jaxadmm.team.optimality`, reported, not a stop test) and whether the exported plan's cables
pull along themselves (summary.json's `cables.realizable`). "within 1 %" is the convergence
issue's criterion: converged with both stop tests and a gap of at most 1 %.

    python experiments/generated_teams.py [--out FILE.md] [--json FILE]   # 12 teams
    python experiments/generated_teams.py --quick        # the first team, 40 outer iterations
    python experiments/generated_teams.py --set solver.penalty_hold_iterations=0  # a lever on every team
"""

from __future__ import annotations

import argparse
import datetime
import platform

import common

QUICK = {"solver": {"max_outer_iterations": 40}}


def _row(team, method, sol=None, **fields):
    """One result row from a `jaxadmm` Solution (or the fields given)."""
    if sol is not None:
        fields = dict(
            status=sol.status,
            converged=sol.converged,
            cost=sol.cost,
            violation=sol.max_violation,
            outer=sol.outer_iterations,
            solve_s=sol.solve_time_s,
            stationarity=sol.optimality["value"],
            realizable=sol.summary()["cables"]["realizable"],
        )
    return dict(team=team.name, method=method, **fields)


def _overrides(sets) -> dict:
    """'section.key=value' strings as {(section, key): value} (`jaxadmm.load_config`'s)."""
    from jaxadmm.app.config import parse_override

    return {(sec, key): value for sec, key, value in map(parse_override, sets)}


def run_team(team, quick: bool, sets=None) -> list[dict]:
    """ADMM, the cold joint solve and the joint solve from ADMM's plan on one team. sets:
    {(section, key): value} overrides applied after the team's own keys (`_overrides`)."""
    import jaxadmm

    overrides = {**team.overrides, **(sets or {})}
    config = common.load(team.base, overrides=overrides, quick=QUICK if quick else None)
    admm = jaxadmm.solve(config, "admm")
    cold = jaxadmm.solve(config, "joint")
    warm = common.joint_solve(config, admm.load_controls, admm.agent_controls)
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


def report(rows, quick: bool, sets=()) -> str:
    """The Markdown report: how it was run, the table and the counts."""
    admm = [r for r in rows if r["method"] == "admm"]
    cold = [r for r in rows if r["method"] == "joint, cold"]
    teams = len(admm)
    lines = [
        "# The defaults on generated teams",
        "",
        f"Command: `python experiments/generated_teams.py{' --quick' if quick else ''}"
        f"{''.join(f' --set {t}' for t in sets)}`. "
        f"Date: {datetime.date.today().isoformat()}. Machine: {platform.machine()}, "
        f"{platform.system()}, Python {platform.python_version()}, float64, CPU.",
        "",
        common.markdown_table(HEADER, [_fmt(r) for r in rows]),
        "",
        f"ADMM with the default settings{''.join(f', {t}' for t in sets)}: "
        f"{sum(r['converged'] for r in admm)} of {teams} "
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
    ap.add_argument(
        "--set",
        action="append",
        default=[],
        metavar="SECTION.KEY=VALUE",
        help="an override applied to every team after its own keys (repeatable)",
    )
    args = ap.parse_args(argv)
    teams = common.generated_teams()[: 1 if args.quick else None]
    from jaxadmm.app.config import ConfigError

    try:  # every override checked on every team before the first solve
        sets = _overrides(args.set)
        for team in teams:
            common.load(team.base, overrides={**team.overrides, **sets})
    except ConfigError as e:
        ap.error(str(e))
    rows = []
    for team in teams:
        rows += run_team(team, args.quick, sets)
        print(common.markdown_table(HEADER, [_fmt(r) for r in rows[-3:]]), flush=True)
    text = report(rows, args.quick, args.set)
    if args.out:
        with open(args.out, "w") as f:
            f.write(text)
    common.dump_rows(args.json, rows)
    print(text)
    return rows


if __name__ == "__main__":
    main()
