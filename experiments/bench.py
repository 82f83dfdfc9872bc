"""Benchmark, all in one run on the same random 3-quadrotor formations (overlay
configs/overlays/bench_formations.toml: radius 0.7-1.2 m, height 1.0-1.6 m, load goal 5-15 m
away in any horizontal direction): jaxadmm ADMM one problem at a time and batched, the jaxadmm
joint solve one at a time, and CasADi + Ipopt on the same joint transcription
(`pip install ".[bench]"`; skipped without casadi). Problems per second (compiled calls only,
compile apart), success, the cost gap to Ipopt on the problems both solved and the peak
resident memory of each row; every batch size also in float32 (`problem.dtype`), with its
agreement with float64 on the same problems. Ipopt also runs in K worker processes (the fair
baseline on K cores; `--processes`, default 2). The ADMM settings are the defaults.

    python experiments/bench.py                 # loop 32 problems, batches 1 16 256 1024 4096
                                                # (chunks of 64 lanes and the threaded loop;
                                                # 256 also with lane refill; from 16 on also
                                                # chunks in 2 processes, `--processes 2`)
    python experiments/bench.py --loop 64 --sizes 1 16 256
    python experiments/bench.py --quick                 # 2 problems, batch of 2, 20 ADMM
                                                        # outer iterations (no second
                                                        # solves), a short L-BFGS,
                                                        # Ipopt in 2 processes
                                                        # (tests: the mechanics of every row;
                                                        # no jaxadmm process rows:
                                                        # tests/test_batch.py checks 2
                                                        # processes against 1)

The optax row is the first batched solver a JAX user would write for the joint problem
(`baselines/lbfgs_shooting.py`: single shooting, an augmented-Lagrangian outer loop, L-BFGS
with a fixed iteration count, vmapped; its settings `LBFGS` untuned beyond scaling the
objective); "success" for it is feasibility alone (it has no stationarity test).
"""

from __future__ import annotations

import argparse
import json
import multiprocessing
import os
import pathlib
import subprocess
import tempfile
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
# the default settings on the random formations
OVERLAYS = (common.BENCH_FORMATIONS,)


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


def ipopt_kwargs(config) -> dict:
    """`baselines.ipopt_joint.solve_joint`'s arguments for the formation of `config`."""
    fm, ag = config.formation, config.agent
    return dict(
        experiment="C",
        radius=fm["radius"],
        height=fm["height"],
        azimuth_offset=fm["azimuth_offset"],
        load_start=fm["load_start"],
        load_goal=fm["load_goal"],
        agent_mass=ag["mass"],
        load_mass=config.load["mass"],
        cable_length=fm["cable_length"],
        init="straight_line",
        cable_direction=config.problem["cable_direction"],
    )


def ipopt_loop(configs):
    """CasADi + Ipopt on each problem (its NLP built once). -> rows, or None without casadi."""
    try:
        from baselines import ipopt_joint
    except ImportError:
        return None
    out = []
    for c in configs:
        res = ipopt_joint.solve_joint(**ipopt_kwargs(c))
        out.append(dict(time_s=res["solve_time_s"], converged=res["success"], cost=res["cost"]))
    return out


def _ipopt_one(kwargs) -> dict:
    """One Ipopt solve in a worker process; with the worker's peak RSS and pid."""
    from baselines import ipopt_joint

    res = ipopt_joint.solve_joint(**kwargs)
    return dict(
        converged=res["success"], cost=res["cost"], rss_mb=common.peak_rss_mb(), pid=os.getpid()
    )


def _ipopt_worker_start(first, barrier):
    """A worker's start: build the NLP and solve `first` once (untimed), then wait for all."""
    _ipopt_one(first)
    barrier.wait()


def ipopt_processes(configs, processes):
    """CasADi + Ipopt on the problems spread over `processes` worker processes (each builds
    its NLP and solves the first problem once before the clock starts), the fair baseline on
    that many cores. -> (rows with the wall time shared equally, the workers' summed peak RSS
    in MB)."""
    ctx = multiprocessing.get_context("spawn")
    barrier = ctx.Barrier(processes + 1)
    jobs = [ipopt_kwargs(c) for c in configs]
    with ctx.Pool(processes, _ipopt_worker_start, (jobs[0], barrier)) as pool:
        barrier.wait()
        t0 = time.perf_counter()
        results = pool.map(_ipopt_one, jobs, chunksize=1)
        wall = time.perf_counter() - t0
    rss = {}
    for r in results:
        rss[r["pid"]] = max(rss.get(r["pid"], 0.0), r["rss_mb"])
    rows = [
        dict(time_s=wall / len(jobs), converged=r["converged"], cost=r["cost"]) for r in results
    ]
    return rows, sum(rss.values())


def processes_batch(m, seed, processes):
    """`jaxadmm batch --num m --processes K` with the bench's overlays, in a subprocess (each of
    the K processes joins one JAX distributed group). -> (rows, compile s, lane utilisation),
    the solve time that of process 0 (every process waits for the slowest lanes)."""
    overlays = [a for o in OVERLAYS for a in ("--overlay", str(o))]
    with tempfile.TemporaryDirectory() as tmp:
        out = pathlib.Path(tmp) / "batch"
        cmd = [common.PYTHON, "-m", "jaxadmm", "batch", "--num", str(m), "--seed", str(seed)]
        cmd += ["--out", str(out), "--quiet", "--processes", str(processes), *overlays]
        proc = subprocess.run(cmd, capture_output=True, text=True)
        summary = out / "batch_summary.json"
        # exit 1: not every problem converged (the files are written)
        if proc.returncode not in (0, 1) or not summary.exists():
            raise RuntimeError(f"{' '.join(cmd)}: exit {proc.returncode}: {proc.stderr[-2000:]}")
        s = json.loads(summary.read_text())
    rows = [
        dict(time_s=s["solve_time_s"] / m, converged=p["converged"], cost=p["cost"])
        for p in s["problems"]
    ]
    return rows, s["compile_time_s"], s["lane_utilisation"]


LBFGS = dict(outer=10, inner=200, penalty_initial=1.0, penalty_scaling=3.0, penalty_max=1e4)
# --quick checks the mechanics of every row, not their results: fewer iterations
QUICK_LBFGS = dict(LBFGS, outer=2, inner=20)
# (nothing converges in 20 outer iterations: no second solves, which would compile every
# scheduler's programs twice in the one test process)
QUICK_OVERRIDES = {("solver", "max_outer_iterations"): 20, ("solver", "retry_start"): "none"}


def lbfgs_batch(configs, width=64, settings=LBFGS):
    """optax L-BFGS single shooting with an AL outer loop (`baselines.lbfgs_shooting`, the
    settings `LBFGS` or `settings`), vmapped over `width` problems at a time. -> (rows, compile s); a problem
    "converged" when its max violation is within solver.constraint_tolerance."""
    from baselines import lbfgs_shooting

    static = {k: settings[k] for k in ("outer", "inner")}
    numbers = {k: v for k, v in settings.items() if k not in static}

    def one(data, UL, UA):
        return lbfgs_shooting.solve(team, data, UL, UA, **static, **numbers)

    team = build.from_config(configs[0])[0]
    fn = jax.jit(jax.vmap(one))
    tol = configs[0].solver["constraint_tolerance"]
    rows, compile_s, compiled = [], 0.0, {}
    for start in range(0, len(configs), width):
        group = [build.from_config(c) for c in configs[start : start + width]]
        args = batch.devices.stack([(d, g.UL, g.UA) for _, d, g in group])
        n = len(group)
        if n not in compiled:
            t0 = time.perf_counter()
            compiled[n] = fn.lower(*args).compile()
            compile_s += time.perf_counter() - t0
        t0 = time.perf_counter()
        out = jax.block_until_ready(compiled[n](*args))
        seconds = (time.perf_counter() - t0) / n
        for cost, viol in zip(np.asarray(out.cost), np.asarray(out.max_violation)):
            rows.append(dict(time_s=seconds, converged=bool(viol <= tol), cost=float(cost)))
    return rows, compile_s


def precision_agreement(r64, r32):
    """How the float32 batch r32 agrees with the float64 batch r64 on the same problems: the
    share with the same status, the median relative cost difference over the problems both
    converged on, and r32's largest constraint violation among its converged problems."""
    pairs = list(zip(r64.solutions, r32.solutions))
    both = [(a.cost, b.cost) for a, b in pairs if a.converged and b.converged]
    viol = [b.max_violation for _, b in pairs if b.converged]
    return dict(
        same_status_f64=float(np.mean([a.status == b.status for a, b in pairs])),
        median_cost_diff_f64=float(np.median([b / a - 1 for a, b in both])) if both else np.nan,
        max_violation_f32=float(max(viol)) if viol else np.nan,
    )


def with_peak_rss(fn, *args, **kwargs):
    """fn(*args, **kwargs) -> (its result, this process's peak RSS in MB during the call: the
    memory a process doing that call alone would need, plus what this one already held)."""
    common.reset_peak_rss()
    out = fn(*args, **kwargs)
    return out, common.peak_rss_mb()


def summarise(name, rows, reference=None, compile_s=0.0, rss_mb=None, extra=None):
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
        peak_rss_mb=rss_mb,
        **(extra or {}),
    )


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--loop", type=int, default=32, help="problems solved one at a time")
    ap.add_argument("--sizes", type=int, nargs="+", default=[1, 16, 256, 1024, 4096])
    ap.add_argument(
        "--refill-size",
        type=int,
        default=256,
        help="the batch size also run with the refill scheduler",
    )
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument(
        "--processes",
        type=int,
        default=2,
        help="the processes of the multi-process rows (jaxadmm and Ipopt)",
    )
    ap.add_argument("--quick", action="store_true")
    ap.add_argument("--json", help="write the rows to this file")
    args = ap.parse_args(argv)
    if args.quick:
        args.loop, args.sizes, args.refill_size = 2, [2], 2
    quick = QUICK_OVERRIDES if args.quick else {}
    config = common.load(None, OVERLAYS, quick)
    config32 = common.load(None, OVERLAYS, {**quick, ("problem", "dtype"): "float32"})
    M = max(args.loop, max(args.sizes))
    configs = batch.problem_configs(config, batch.sample_formations(config, M, args.seed))
    loop_cfgs = configs[: args.loop]

    ipopt, ipopt_rss = with_peak_rss(ipopt_loop, loop_cfgs)
    ipopt_k = ipopt_processes(loop_cfgs, args.processes) if ipopt is not None else None
    (admm_rows, admm_compile), admm_rss = with_peak_rss(common.loop_solves, loop_cfgs)
    (joint_rows, joint_compile), joint_rss = with_peak_rss(joint_loop, loop_cfgs)
    rows = []
    if ipopt is not None:
        rows.append(summarise("casadi+ipopt (loop)", ipopt, rss_mb=ipopt_rss))
    parallel = None  # Ipopt in K processes, the baseline of the "ratio K" column
    if ipopt_k is not None:
        name = f"casadi+ipopt ({args.processes} processes)"
        parallel = summarise(name, ipopt_k[0], ipopt, rss_mb=ipopt_k[1])
        rows.append(parallel)
    rows.append(summarise("jaxadmm joint (loop)", joint_rows, ipopt, joint_compile, joint_rss))
    rows.append(summarise("jaxadmm admm (loop)", admm_rows, ipopt, admm_compile, admm_rss))
    base_pps = rows[0]["problems_per_s"]
    for m in args.sizes:
        # the default 64 lanes; one batch size also with the refill scheduler; the loop
        # scheduler with one host thread per CPU core
        for scheduler in (
            ("chunks", "refill", "resident", "loop")
            if m == args.refill_size
            else ("chunks", "loop")
        ):
            r, rss = with_peak_rss(
                batch.solve_batch, config, m, seed=args.seed, progress=False, scheduler=scheduler
            )
            if scheduler == "chunks":
                r64 = r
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
                    rss,
                    extra=dict(lane_utilisation=r.lane_utilisation),
                )
            )
        lbfgs = QUICK_LBFGS if args.quick else LBFGS
        (lrows, lcompile), rss = with_peak_rss(lbfgs_batch, configs[:m], settings=lbfgs)
        name = f"optax L-BFGS shooting + AL (batch {m})"
        rows.append(summarise(name, lrows, ipopt, lcompile, rss))
        # the chunks again in float32, against the float64 chunks on the same problems
        r32, rss = with_peak_rss(
            batch.solve_batch, config32, m, seed=args.seed, progress=False, scheduler="chunks"
        )
        rows.append(
            summarise(
                f"jaxadmm admm (batch {m}, chunks, float32)",
                [
                    dict(time_s=r32.solve_time_s / m, converged=s.converged, cost=s.cost)
                    for s in r32.solutions
                ],
                ipopt,
                r32.compile_time_s,
                rss,
                extra=dict(lane_utilisation=r32.lane_utilisation, **precision_agreement(r64, r32)),
            )
        )
        if not args.quick and m >= 16:  # the chunks again, over K processes
            prow, compile_s, busy = processes_batch(m, args.seed, args.processes)
            rows.append(
                summarise(
                    f"jaxadmm admm (batch {m}, chunks, {args.processes} processes)",
                    prow,
                    ipopt,
                    compile_s,
                    extra=dict(lane_utilisation=busy),
                )
            )
    for r in rows:
        r["ratio_vs_first"] = r["problems_per_s"] / base_pps
        r["ratio_vs_ipopt_processes"] = (
            r["problems_per_s"] / parallel["problems_per_s"] if parallel else float("nan")
        )
    print(
        f"{M} formations (seed {args.seed}); loops over the first {args.loop}; ratio: "
        f"problems/s over the first row's; ratio K: over Ipopt's in {args.processes} processes; "
        f"peak RSS: of the row's work in this process (K processes: their sum; '-': not "
        f"measured)"
    )
    print(
        f"{'method':<36} {'problems':>8} {'problems/s':>10} {'ratio':>6} {'ratio K':>7} "
        f"{'success':>7} {'cost gap vs ipopt':>17} {'compile s':>9} {'lanes busy':>10} "
        f"{'peak RSS MB':>11}"
    )
    for r in rows:
        if "same_status_f64" in r:
            print(
                f"  {r['method']}: same status as float64 {r['same_status_f64']:.0%}, median "
                f"cost difference {r['median_cost_diff_f64']:+.2e}, max violation (converged) "
                f"{r['max_violation_f32']:.1e}"
            )
    for r in rows:
        busy, rss = r.get("lane_utilisation"), r["peak_rss_mb"]
        print(
            f"{r['method']:<36} {r['problems']:>8} {r['problems_per_s']:>10.2f} "
            f"{r['ratio_vs_first']:>6.2f} {r['ratio_vs_ipopt_processes']:>7.2f} "
            f"{r['success']:>7.2f} {r['median_cost_gap']:>+17.2%} {r['compile_s']:>9.1f} "
            f"{'' if busy is None else f'{busy:.0%}':>10} "
            f"{'-' if rss is None else f'{rss:.0f}':>11}"
        )
    common.dump_rows(args.json, rows)
    return rows


if __name__ == "__main__":
    main()
