"""Reproduce the three experiments of the 2019 report (Jackson & Howell): sequential ADMM,
parallel ADMM and the joint solve; a table beside the published outcome, and the figures.

Each method runs twice: "report", the report's own problem and schedule (its relaxation of the
cable forces, configs/overlays/r19_report_EXP.toml, which may push or pull sideways), and
"default", the shipped config (cable forces along the cables, a flyable plan).

    python experiments/reproduce_r19.py [--out runs/reproduce_r19]
    python experiments/reproduce_r19.py --quick      # experiment B, sequential ADMM and joint
                                                     # (used by the tests)
"""

from __future__ import annotations

import argparse
import pathlib

import common
import numpy as np

import jaxadmm
from jaxadmm.app import plots, results

EXPERIMENTS = {
    "A": (
        "r19_2di_2d",
        "not converged at 30 outer iterations, max\\|c\\| ≈ 6e-3 (both variants); "
        "ADMM 0.76 s, parallel 2.56 s, joint 0.16 s",
    ),
    "B": (
        "r19_3di_3d",
        "converged in 17 outer iterations (both); ADMM 2.58 s, parallel 18.44 s, joint 0.117 s",
    ),
    "C": (
        "r19_3quad",
        "sequential converged in 5 (max\\|c\\| ≈ 7e-4); parallel did not converge; "
        "ADMM 6.52 s, joint 18.19 s",
    ),
}
METHODS = ("admm", "admm-parallel", "joint")


def run(experiments, methods, out: pathlib.Path, schedules=("report", "default")):
    rows = []
    for key in experiments:
        name, published = EXPERIMENTS[key]
        sols = []
        for schedule in schedules:
            config = common.load(name, common.schedule(name, schedule))
            for method in methods:
                sol = jaxadmm.solve(config, method)
                sol.method = f"{method} ({schedule})"
                sols.append(sol)
                jaxadmm.save(sol, out / name / f"{method}-{schedule}", force=True)
                rows.append(
                    dict(
                        experiment=key,
                        method=sol.method,
                        status=sol.status,
                        outer=sol.outer_iterations,
                        violation=sol.max_violation,
                        length_error=sol.max_cable_length_error_m,
                        cost=sol.cost,
                        goal_error=goal_error(sol),
                        flyable=sol.summary()["cables"]["realizable"],
                        solve_s=sol.solve_time_s,
                        compile_s=sol.compile_time_s,
                        published=published,
                    )
                )
        plots.violation_figure(
            sols,
            out / name / "violation_all.png",
            title=f"R19 experiment {key}: max |c| per outer iteration",
            write=results.write_bytes,
        )
    return rows


def goal_error(sol) -> float:
    """Distance of the load's final position from its goal, metres."""
    d = sol.load_states.shape[1] // 2
    return float(np.linalg.norm(sol.load_states[-1, :d] - np.asarray(sol.config_goal())))


def table(rows) -> str:
    header = [
        "exp",
        "method",
        "status",
        "outer it.",
        "max\\|c\\|",
        "cable err. [m]",
        "load to goal [m]",
        "cost",
        "cables flyable",
        "solve [ms]",
        "compile [s]",
        "report",
    ]
    cells = [
        [
            str(r["experiment"]),
            str(r["method"]),
            str(r["status"]),
            str(r["outer"]),
            f"{r['violation']:.1e}",
            f"{r['length_error']:.1e}",
            f"{r['goal_error']:.1e}",
            f"{r['cost']:.6f}",
            "yes" if r["flyable"] else "no",
            f"{r['solve_s'] * 1e3:.1f}",
            f"{r['compile_s']:.1f}",
            r["published"] if r["method"] == "admm (report)" else "",
        ]
        for r in rows
    ]
    return common.markdown_table(header, cells)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", default="runs/reproduce_r19")
    ap.add_argument(
        "--quick",
        action="store_true",
        help="experiment B with sequential ADMM and joint, report and default settings",
    )
    args = ap.parse_args(argv)
    if args.quick:
        rows = run(("B",), ("admm", "joint"), pathlib.Path(args.out))
    else:
        rows = run(tuple(EXPERIMENTS), METHODS, pathlib.Path(args.out))
    print(table(rows))
    return rows


if __name__ == "__main__":
    main()
