"""Benchmark: the 3-quadrotor problem (R19 C) after compilation: ADMM and parallel ADMM (the
config's report schedule and the tuned one), the joint AL-iLQR, and CasADi + Ipopt (MUMPS) on
the same joint problem when casadi is installed (`pip install .[bench]`). Medians of repeats,
measured in one run, with the ratios.

    python experiments/bench_admm.py [--repeats 11]
    python experiments/bench_admm.py --quick           # smoke run (no Ipopt)
"""

from __future__ import annotations

import argparse
import statistics
import time

import common

from jaxadmm.app import build
from jaxadmm.app import solve as solver
from jaxadmm.team import admm, joint
from jaxadmm.team import model as tm

common.enable_x64()
QUICK = {"problem": {"knots": 6}}


def jax_rows(config, repeats, methods=("admm", "admm-parallel", "joint"), label=""):
    team, data, guess = build.from_config(config)
    rows = []
    for method in methods:
        if method == "joint":
            st = solver.joint_settings(config)
            s = config.solver
            static = dict(
                max_outer_iterations=s["max_outer_iterations"],
                inner_max_iterations=s["joint_inner_max_iterations"],
            )
            fn = joint.solve
        else:
            st = solver.admm_settings(config)
            static = solver.admm_static(config, method)
            fn = admm.solve
        t0 = time.perf_counter()
        compiled = fn.lower(team, data, guess.UL, guess.UA, st, **static).compile()
        t_compile = time.perf_counter() - t0
        t, out = common.median_time(lambda: compiled(data, guess.UL, guess.UA, st), repeats)
        if method == "joint":
            sol, XL, UL, XA, UA = out
        else:
            sol = out
            XL, UL, XA, UA = out.XL, out.UL, out.XA, out.UA
        rows.append(
            dict(
                method=method + label,
                time_s=t,
                compile_s=t_compile,
                cost=float(tm.team_cost(team, data, XL, UL, XA, UA)),
                violation=float(sol.max_violation),
                status=int(sol.status),
                outer=int(sol.outer_iterations),
            )
        )
    return rows


def ipopt_row(repeats):
    try:
        from baselines import ipopt_joint
    except ImportError as e:  # casadi missing
        print(f"(CasADi + Ipopt skipped: {e})")
        return None
    ts, res = [], None
    for _ in range(repeats):
        res = ipopt_joint.solve_joint("C", init="straight_line")
        ts.append(res["solve_time_s"])
    return dict(
        method="casadi+ipopt (joint)",
        time_s=statistics.median(ts),
        compile_s=res.get("build_time_s", float("nan")),
        cost=res["cost"],
        violation=res["max_violation"],
        status=0 if res["success"] else 1,
        outer=res["iterations"],
    )


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=11)
    ap.add_argument("--quick", action="store_true")
    ap.add_argument("--config", default=str(common.CONFIGS / "r19_3quad.toml"))
    args = ap.parse_args(argv)
    repeats = 1 if args.quick else args.repeats
    config = common.load(args.config, quick=QUICK if args.quick else None)
    rows = jax_rows(config, repeats)
    if not args.quick:
        tuned = common.load(args.config, common.SCHEDULES["tuned"])
        rows += jax_rows(tuned, repeats, ("admm", "admm-parallel"), " (tuned)")
    if not args.quick:
        r = ipopt_row(max(3, repeats // 2))
        if r:
            rows.append(r)
    base = next((r for r in rows if r["method"].startswith("casadi")), rows[-1])
    print(
        f"{'method':<22} {'median solve ms':>15} {'compile s':>9} {'ratio vs ' + base['method'][:6]:>16}"
        f" {'cost':>10} {'max|c|':>8} {'iters':>5}"
    )
    for r in rows:
        print(
            f"{r['method']:<22} {r['time_s'] * 1e3:>15.2f} {r['compile_s']:>9.2f} "
            f"{r['time_s'] / base['time_s']:>16.3f} {r['cost']:>10.5f} {r['violation']:>8.1e} "
            f"{r['outer']:>5}"
        )
    return rows


if __name__ == "__main__":
    main()
