"""Reproduce the three experiments of the 2019 report (Jackson & Howell): sequential ADMM,
parallel ADMM and the joint solve; a table beside the published outcome, and the figures.

    python experiments/reproduce_r19.py [--out runs/reproduce_r19]
    python experiments/reproduce_r19.py --quick      # experiment B, sequential ADMM and joint
                                                     # (used by the tests)
"""

from __future__ import annotations

import argparse
import pathlib

import numpy as np

import jaxadmm
from jaxadmm.app import plots

ROOT = pathlib.Path(__file__).resolve().parents[1]
EXPERIMENTS = {
    "A": (
        "r19_2di_2d",
        "not converged at 30 outer iterations, max|c| ≈ 6e-3 (both variants); "
        "ADMM 0.76 s, parallel 2.56 s, joint 0.16 s",
    ),
    "B": (
        "r19_3di_3d",
        "converged in 17 outer iterations (both); ADMM 2.58 s, parallel 18.44 s, joint 0.117 s",
    ),
    "C": (
        "r19_3quad",
        "sequential converged in 5 (max|c| ≈ 7e-4); parallel did not converge; "
        "ADMM 6.52 s, joint 18.19 s",
    ),
}
METHODS = ("admm", "admm-parallel", "joint")
# "report": the configs as published (μ0, φ, tolerances of R19 section 3). "tuned": the same
# problems with small penalties held for 50 outer iterations (the Newton rows smaller still),
# then a gentle growth, tighter inner solves and the team presolve (ADMM starts from the best
# rigid-formation motion of the team; see README, ADMM notes).
SCHEDULES = {
    "report": [],
    "tuned": [
        "solver.penalty_initial=1e-2",
        "solver.newton_penalty_ratio=0.03",
        "solver.penalty_hold_iterations=50",
        "solver.penalty_scaling=1.3",
        "solver.penalty_max=100",
        "solver.inner_cost_tolerance=1e-6",
        "solver.presolve=true",
        "solver.presolve_cost=team",
    ],
}
COMMON = ["solver.max_outer_iterations=300", "solver.constraint_tolerance=1e-4"]


def run(experiments, methods, out: pathlib.Path, schedules=("report", "tuned")):
    rows = []
    for key in experiments:
        name, published = EXPERIMENTS[key]
        sols = []
        for schedule in schedules:
            config = jaxadmm.load_config(
                ROOT / "configs" / f"{name}.toml", COMMON + SCHEDULES[schedule]
            )
            for method in methods:
                if method == "joint" and schedule != schedules[0]:
                    continue  # the joint solve has its own settings
                sol = jaxadmm.solve(config, method)
                sol.method = f"{method} ({schedule})" if method != "joint" else method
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
                        solve_s=sol.solve_time_s,
                        compile_s=sol.compile_time_s,
                        published=published,
                    )
                )
        plots.violation_figure(
            sols,
            out / name / "violation_all.png",
            title=f"R19 experiment {key}: max |c| per outer iteration",
        )
    return rows


def goal_error(sol) -> float:
    """Distance of the load's final position from its goal, metres."""
    d = sol.load_states.shape[1] // 2
    return float(np.linalg.norm(sol.load_states[-1, :d] - np.asarray(sol.config_goal())))


def table(rows) -> str:
    head = (
        "| exp | method | status | outer it. | max\\|c\\| | cable err. [m] | load to goal [m] "
        "| cost | solve [ms] | compile [s] | report |\n"
        "|---|---|---|---|---|---|---|---|---|---|---|"
    )
    lines = [head]
    for r in rows:
        lines.append(
            f"| {r['experiment']} | {r['method']} | {r['status']} | {r['outer']} | "
            f"{r['violation']:.1e} | {r['length_error']:.1e} | "
            f"{r['goal_error']:.1e} | {r['cost']:.6f} | "
            f"{r['solve_s'] * 1e3:.1f} | {r['compile_s']:.1f} | "
            f"{r['published'] if r['method'] == 'admm (report)' else ''} |"
        )
    return "\n".join(lines)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", default="runs/reproduce_r19")
    ap.add_argument(
        "--quick",
        action="store_true",
        help="experiment B with sequential ADMM (both schedules) and joint only",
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
