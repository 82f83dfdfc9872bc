"""Benchmark: problems per second of `jaxadmm.app.batch` (one compiled, vmapped ADMM solve over a
problem axis) on perturbed 3-quadrotor formations (the built-in R19 C config, overlay
configs/overlays/batch_perturbed.toml) at batch sizes 1, 16, 64 and 256, against the
single-problem solve (`jaxadmm.solve`) run serially in a Python loop on the same problems with
the same settings (overlays batch_tuned.toml and batch_caps.toml), with the success rates.
Everything is measured in one run; compile times are reported apart (each batch size is its
own compiled shape; the loop compiles once). Solve times count the compiled calls only
(host-side problem building excluded, in both).

    python experiments/bench_batch.py                   # sizes 1, 16, 64, 256
    python experiments/bench_batch.py --quick           # smoke run: size 4, N = 5, 20 outer iterations
    python experiments/bench_batch.py --sizes 1 16 --devices 1
"""

from __future__ import annotations

import argparse
import time

import common
import numpy as np

from jaxadmm.app import batch

common.enable_x64()
# the schedule of the batch experiments, its inner caps, formations around R19 C (radius
# 0.943 m, height 1.333 m, 10 m in x, masses 1, 0.5)
OVERLAYS = (common.BATCH_TUNED, common.BATCH_CAPS, common.BATCH_PERTURBED)
QUICK = {"problem": {"knots": 5}, "solver": {"max_outer_iterations": 20}}


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true")
    ap.add_argument("--config", default=None, help="TOML config (default: built-in r19_3quad)")
    ap.add_argument("--sizes", type=int, nargs="+")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--devices", type=int, default=None)
    ap.add_argument("--set", action="append", default=[], metavar="SECTION.KEY=VALUE")
    ap.add_argument("--json", help="write the rows to this file")
    args = ap.parse_args(argv)
    sizes = args.sizes or ([4] if args.quick else [1, 16, 64, 256])
    config = common.load(args.config, OVERLAYS, args.set, quick=QUICK if args.quick else None)
    M = max(sizes)
    samples = batch.sample_formations(config, M, args.seed)
    configs = batch.problem_configs(config, samples)

    # the serial loop on the largest set (problem i is the same in every batch size)
    t0 = time.perf_counter()
    loop, loop_compile = common.loop_solves(configs)
    loop_wall = time.perf_counter() - t0
    loop_times = np.array([s["time_s"] for s in loop])
    loop_ok = np.array([s["converged"] for s in loop])

    rows = []
    for m in sizes:
        r = batch.solve_batch(
            config,
            m,
            seed=args.seed,
            chunk_size=m,
            devices=args.devices,
            progress=False,
            scheduler="chunks",
        )
        loop_pps = m / loop_times[:m].sum()
        same = [a.status_code == b["status"] for a, b in zip(r.solutions, loop[:m])]
        # agreement with the single solves, over the problems both converged on
        diffs = [
            float(np.max(np.abs(a.agent_states - b["XA"])))
            for a, b in zip(r.solutions, loop[:m])
            if a.converged and b["converged"]
        ]
        diff = max(diffs) if diffs else float("nan")
        rows.append(
            dict(
                size=m,
                devices=r.devices,
                compile_s=r.compile_time_s,
                solve_s=r.solve_time_s,
                problems_per_s=r.problems_per_second,
                success=r.success_rate,
                mean_outer=float(np.mean([s.outer_iterations for s in r.solutions])),
                max_outer=int(max(s.outer_iterations for s in r.solutions)),
                loop_problems_per_s=loop_pps,
                loop_success=float(loop_ok[:m].mean()),
                ratio=r.problems_per_second / loop_pps,
                same_status=float(np.mean(same)),
                max_state_diff=diff,
            )
        )

    caps = config.inner_caps(config.solver["method"])
    print(
        f"{config.name}: {config.problem['num_agents']} {config.problem['agent']}s, "
        f"N = {config.problem['knots']}, inner caps {caps[0]} (first {caps[1]}), max outer "
        f"{config.solver['max_outer_iterations']}; serial loop: compile {loop_compile:.1f} s, "
        f"{M} solves in {loop_wall:.1f} s wall"
    )
    head = (
        f"{'batch':>5} {'dev':>3} {'compile s':>9} {'solve s':>8} {'problems/s':>10} "
        f"{'success':>7} {'outer mean/max':>14} {'loop p/s':>9} {'loop succ':>9} "
        f"{'ratio':>6} {'same status':>11} {'max |dX| conv':>13}"
    )
    print(head)
    for r in rows:
        print(
            f"{r['size']:>5} {r['devices']:>3} {r['compile_s']:>9.1f} {r['solve_s']:>8.3f} "
            f"{r['problems_per_s']:>10.2f} {r['success']:>7.2f} "
            f"{r['mean_outer']:>9.1f}/{r['max_outer']:<4} {r['loop_problems_per_s']:>9.2f} "
            f"{r['loop_success']:>9.2f} {r['ratio']:>6.2f} {r['same_status']:>11.2f} "
            f"{r['max_state_diff']:>13.1e}"
        )
    common.dump_rows(args.json, rows)
    return rows


if __name__ == "__main__":
    main()
