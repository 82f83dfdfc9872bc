"""Benchmark, all in one run on the same random 3-quadrotor formations (overlay
configs/overlays/bench_formations.toml: radius 0.7-1.2 m, height 1.0-1.6 m, load goal 5-15 m
away in any horizontal direction): jaxadmm ADMM one problem at a time and batched, the jaxadmm
joint solve one at a time, and CasADi + Ipopt on the same joint transcription
(`pip install ".[bench]"`; skipped without casadi). Problems per second (compiled calls only,
compile apart), success, and the cost gap to Ipopt on the problems both solved.

    python experiments/bench.py                 # loop 32 problems, batches 1 16 256 1024
                                                # (chunks of 64 lanes and the threaded loop;
                                                # 256 also with lane refill)
    python experiments/bench.py --loop 64 --sizes 1 16 256
    python experiments/bench.py --quick                 # 2 problems, batch of 2 (tests)

No optax shooting baseline (L-BFGS on a penalised objective): on this problem class the
penalty/shooting formulation needs its own tuning to be a fair comparison, and the Ipopt
column gives an exact joint reference.
"""

from __future__ import annotations

import argparse
import os
import time

import common
import jax
import numpy as np

from jaxadmm.app import batch, build
from jaxadmm.app import solve as solver
from jaxadmm.core.status import Status
from jaxadmm.team import joint
from jaxadmm.team import model as tm

common.enable_x64()
# the batch experiments' schedule and inner caps, the random formations
OVERLAYS = (common.BATCH_TUNED, common.BATCH_CAPS, common.BENCH_FORMATIONS)


def joint_loop(configs):
    """The joint AL-iLQR, compiled once, on each problem. -> (rows, compile s)."""
    config = configs[0]
    settings = solver.joint_settings(config)
    static = dict(
        max_outer_iterations=config.solver["max_outer_iterations"],
        inner_max_iterations=config.solver["joint_inner_max_iterations"],
    )
    team, data, guess = build.from_config(config)
    t0 = time.perf_counter()
    compiled = joint.solve.lower(team, data, guess.UL, guess.UA, settings, **static).compile()
    t_compile = time.perf_counter() - t0
    out = []
    for c in configs:
        _, data, guess = build.from_config(c)
        t0 = time.perf_counter()
        sol, XL, UL, XA, UA = jax.block_until_ready(compiled(data, guess.UL, guess.UA, settings))
        out.append(
            dict(
                time_s=time.perf_counter() - t0,
                converged=int(sol.status) == Status.CONVERGED,
                cost=float(tm.team_cost(team, data, XL, UL, XA, UA)),
            )
        )
    return out, t_compile


def ipopt_loop(configs):
    """CasADi + Ipopt on each problem (its NLP built once). -> rows, or None without casadi."""
    try:
        from baselines import ipopt_joint
    except ImportError:
        return None
    out = []
    for c in configs:
        fm, ag = c.formation, c.agent
        res = ipopt_joint.solve_joint(
            "C",
            radius=fm["radius"],
            height=fm["height"],
            azimuth_offset=fm["azimuth_offset"],
            load_start=fm["load_start"],
            load_goal=fm["load_goal"],
            agent_mass=ag["mass"],
            load_mass=c.load["mass"],
            cable_length=fm["cable_length"],
            init="straight_line",
            cable_direction=c.problem["cable_direction"],
        )
        out.append(dict(time_s=res["solve_time_s"], converged=res["success"], cost=res["cost"]))
    return out


def summarise(name, rows, reference=None, compile_s=0.0, extra=None):
    t = np.array([r["time_s"] for r in rows])
    ok = np.array([r["converged"] for r in rows])
    gap = float("nan")  # median relative cost gap over the problems both solved (zip: the first)
    if reference is not None:
        both = [
            (r["cost"], q["cost"])
            for r, q in zip(rows, reference)
            if r["converged"] and q["converged"]
        ]
        if both:
            gap = float(np.median([a / b - 1.0 for a, b in both]))
    return dict(
        method=name,
        problems=len(rows),
        problems_per_s=len(rows) / t.sum(),
        success=float(ok.mean()),
        median_cost_gap=gap,
        compile_s=compile_s,
        **(extra or {}),
    )


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--loop", type=int, default=32, help="problems solved one at a time")
    ap.add_argument("--sizes", type=int, nargs="+", default=[1, 16, 256, 1024])
    ap.add_argument(
        "--refill-size",
        type=int,
        default=256,
        help="the batch size also run with the refill scheduler",
    )
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--quick", action="store_true")
    ap.add_argument("--json", help="write the rows to this file")
    args = ap.parse_args(argv)
    if args.quick:
        args.loop, args.sizes, args.refill_size = 2, [2], 2
    config = common.load(None, OVERLAYS)
    M = max(args.loop, max(args.sizes))
    configs = batch.problem_configs(config, batch.sample_formations(config, M, args.seed))
    loop_cfgs = configs[: args.loop]

    ipopt = ipopt_loop(loop_cfgs)
    admm_rows, admm_compile = common.loop_solves(loop_cfgs)
    joint_rows, joint_compile = joint_loop(loop_cfgs)
    rows = []
    if ipopt is not None:
        rows.append(summarise("casadi+ipopt (loop)", ipopt))
    rows.append(summarise("jaxadmm joint (loop)", joint_rows, ipopt, joint_compile))
    rows.append(summarise("jaxadmm admm (loop)", admm_rows, ipopt, admm_compile))
    base_pps = rows[0]["problems_per_s"]
    for m in args.sizes:
        # the default 64 lanes; one batch size also with the refill scheduler; the loop
        # scheduler with one host thread per CPU core
        for scheduler in (
            ("chunks", "refill", "loop") if m == args.refill_size else ("chunks", "loop")
        ):
            r = batch.solve_batch(config, m, seed=args.seed, progress=False, scheduler=scheduler)
            brow = [
                dict(time_s=r.solve_time_s / m, converged=s.converged, cost=s.cost)
                for s in r.solutions
            ]
            # the cost gap over the problems Ipopt also solved (the first `loop` of them)
            name = f"jaxadmm admm (batch {m}, {scheduler})"
            if scheduler == "loop":
                threads = r.config.batch["threads"] or os.cpu_count()
                name = f"jaxadmm admm (batch {m}, loop ×{threads})"
            rows.append(
                summarise(
                    name,
                    brow,
                    ipopt,
                    r.compile_time_s,
                    extra=dict(lane_utilisation=r.lane_utilisation),
                )
            )
    for r in rows:
        r["ratio_vs_first"] = r["problems_per_s"] / base_pps
    print(
        f"{M} formations (seed {args.seed}); loops over the first {args.loop}; ratio: "
        f"problems/s over the first row's"
    )
    print(
        f"{'method':<36} {'problems':>8} {'problems/s':>10} {'ratio':>6} {'success':>7} "
        f"{'cost gap vs ipopt':>17} {'compile s':>9} {'lanes busy':>10}"
    )
    for r in rows:
        busy = r.get("lane_utilisation")
        print(
            f"{r['method']:<36} {r['problems']:>8} {r['problems_per_s']:>10.2f} "
            f"{r['ratio_vs_first']:>6.2f} {r['success']:>7.2f} "
            f"{r['median_cost_gap']:>+17.2%} {r['compile_s']:>9.1f} "
            f"{'' if busy is None else f'{busy:.0%}':>10}"
        )
    common.dump_rows(args.json, rows)
    return rows


if __name__ == "__main__":
    main()
