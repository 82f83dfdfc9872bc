"""RAL20 doorway and slot: ADMM (sequential and parallel) and the joint solve; status, outer
iterations, cost, max violation, the worst local constraint on the exported result, solve time
(after compilation) beside the paper's, and each run's files. ADMM stops as the paper's does,
on the violation alone (configs/overlays/ral20_paper_stop.toml; the shipped configs use the
joint solve).

    python experiments/ral20_scenarios.py [--out runs/ral20] [--repeats 3]
    python experiments/ral20_scenarios.py --quick     # doorway with N = 26, ADMM only (tests)
"""

from __future__ import annotations

import argparse
import pathlib
import statistics

import common

import jaxadmm
from jaxadmm.app import plots, results, verify

SCENARIOS = {
    "doorway": (
        "ral20_doorway",
        {"joint": "3.6 s, cost ≈ 4.6-5.5", "admm-parallel": "0.8 s, cost 3.6"},
    ),
    "slot": ("ral20_slot", {"joint": "4.0 s", "admm-parallel": "2.0 s"}),
}
METHODS = ("admm", "admm-parallel", "joint")
QUICK = {"problem": {"knots": 26}, "waypoint": {"knot": 13}}


def run(scenarios, methods, repeats, out: pathlib.Path, quick=None):
    """quick: quick-mode settings (a partial config) or None."""
    rows = []
    for key in scenarios:
        name, paper = SCENARIOS[key]
        config = common.load(name, overlays=[common.RAL20_PAPER_STOP], quick=quick)
        sols = []
        for method in methods:
            sol = jaxadmm.solve(config, method)
            times = [sol.solve_time_s] + [
                jaxadmm.solve(config, method).solve_time_s for _ in range(repeats - 1)
            ]
            check = verify.check_limits(sol)
            jaxadmm.save(sol, out / key / method, force=True)
            sols.append(sol)
            rows.append(
                dict(
                    scenario=key,
                    method=method,
                    status=sol.status,
                    outer=sol.outer_iterations,
                    cost=sol.cost,
                    violation=sol.max_violation,
                    worst_limit=check["worst"],
                    solve_s=statistics.median(times),
                    compile_s=sol.compile_time_s,
                    paper=paper.get(method, ""),
                )
            )
        plots.violation_figure(
            sols,
            out / key / "violation_all.png",
            title=f"RAL20 {key}: max violation per outer iteration",
            write=results.write_bytes,
        )
    return rows


def table(rows) -> str:
    header = [
        "scenario",
        "method",
        "status",
        "outer it.",
        "cost",
        "max viol.",
        "worst limit",
        "solve [s]",
        "compile [s]",
        "paper (16-core desktop)",
    ]
    cells = [
        [
            r["scenario"],
            r["method"],
            r["status"],
            str(r["outer"]),
            f"{r['cost']:.4f}",
            f"{r['violation']:.1e}",
            f"{r['worst_limit']:.1e}",
            f"{r['solve_s']:.3f}",
            f"{r['compile_s']:.1f}",
            r["paper"],
        ]
        for r in rows
    ]
    return common.markdown_table(header, cells)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", default="runs/ral20")
    ap.add_argument("--repeats", type=int, default=1)
    ap.add_argument("--quick", action="store_true", help="small doorway, ADMM only")
    args = ap.parse_args(argv)
    if args.quick:
        rows = run(("doorway",), ("admm",), 1, pathlib.Path(args.out), QUICK)
    else:
        rows = run(tuple(SCENARIOS), METHODS, args.repeats, pathlib.Path(args.out))
    print(table(rows))
    return rows


if __name__ == "__main__":
    main()
