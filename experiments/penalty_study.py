"""Why the R19 tuned schedule holds small penalties: ADMM on R19 C (team presolve) at constant
penalties, per row type, and an unheld geometric schedule (mu0 1e-4, x3 per outer iteration,
mu_max 100) that stalls. Prints the cost and max|c| after `--short` and after all
`--iterations` outer iterations of every constant case (none of them stops: tolerance 0), and
where the geometric schedule stops.

    python experiments/penalty_study.py              # R19 C, 100 and 3000 outer iterations
    python experiments/penalty_study.py --quick      # R19 B, 5 and 20 (the tests)
"""

from __future__ import annotations

import argparse

import common
import jax

from jaxadmm.app import build
from jaxadmm.app import solve as solver
from jaxadmm.core import ilqr
from jaxadmm.team import admm

common.enable_x64()
# (label, penalty of the Newton rows, penalty of the other rows), held for the whole run
CONSTANT = [
    ("mu 1", 1.0, 1.0),
    ("mu 0.1", 0.1, 0.1),
    ("mu 0.01", 0.01, 0.01),
    ("newton 1e-3, length 1e-2", 1e-3, 1e-2),
    ("newton 0.1, length 1e-2", 0.1, 1e-2),
]
# the unheld geometric schedule: mu0 1e-4, x3 per outer iteration, mu_max 100
UNHELD = dict(penalty_initial=1e-4, penalty_scaling=3.0, penalty_max=100.0)


def run(name: str, iterations: int, short: int):
    config = common.load(name, common.SCHEDULES["tuned"])
    team, data, guess = build.from_config(config)
    base = solver.admm_settings(config)
    static = solver.admm_static(config, "admm")
    static["max_outer_iterations"] = iterations
    fn = jax.jit(lambda st: admm.solve(team, data, guess.UL, guess.UA, st, **static))
    rows = []
    for label, newton, other in CONSTANT:
        st = base._replace(
            penalty_initial=other,
            newton_penalty_ratio=newton / other,
            penalty_scaling=1.0,
            penalty_hold=0,
            constraint_tolerance=0.0,
        )
        h = fn(st).history
        rows.append(
            dict(
                case=label,
                cost_short=float(h.cost[short - 1]),
                violation_short=float(h.max_violation[short - 1]),
                cost=float(h.cost[-1]),
                violation=float(h.max_violation[-1]),
            )
        )
    stops = []
    for label, inner_tol, dual_tol in [
        ("previous schedule", 1e-6, 1e-3),
        ("previous schedule, tight inner solves", 1e-12, 1e-9),
    ]:
        st = base._replace(
            **UNHELD,
            penalty_hold=0,
            newton_penalty_ratio=1.0,
            dual_tolerance=dual_tol,
            inner=ilqr.Settings(cost_tolerance=inner_tol),
        )
        sol = fn(st)
        k = int(sol.outer_iterations)
        stops.append(
            dict(
                case=label,
                status=int(sol.status),
                outer=k,
                cost=float(sol.cost),
                violation=float(sol.max_violation),
                dual=float(sol.dual_residual),
            )
        )
    return rows, stops


def tables(rows, stops, iterations: int, short: int) -> str:
    constant = common.markdown_table(
        [
            "constant penalties",
            f"cost after {short}",
            "max\\|c\\|",
            f"cost after {iterations}",
            "max\\|c\\|",
        ],
        [
            [
                r["case"],
                f"{r['cost_short']:.4f}",
                f"{r['violation_short']:.1e}",
                f"{r['cost']:.4f}",
                f"{r['violation']:.1e}",
            ]
            for r in rows
        ],
    )
    schedules = common.markdown_table(
        ["schedule", "status", "outer it.", "cost", "max\\|c\\|", "last dual residual"],
        [
            [
                r["case"],
                str(r["status"]),
                str(r["outer"]),
                f"{r['cost']:.4f}",
                f"{r['violation']:.1e}",
                f"{r['dual']:.1e}",
            ]
            for r in stops
        ],
    )
    return constant + "\n\n" + schedules


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="R19 B, 5 and 20 outer iterations")
    ap.add_argument("--iterations", type=int, default=3000)
    ap.add_argument("--short", type=int, default=100)
    args = ap.parse_args(argv)
    name, iterations, short = (
        ("r19_3di_3d", 20, 5) if args.quick else ("r19_3quad", args.iterations, args.short)
    )
    rows, stops = run(name, iterations, short)
    print(tables(rows, stops, iterations, short))
    return rows, stops


if __name__ == "__main__":
    main()
