"""Benchmark: compile time and time per iLQR iteration, one quadrotor and b batched (vmap).

    python experiments/bench_ilqr.py            # full: b = 1, 3, 16, 256; N = 15, 51; f64, f32
    python experiments/bench_ilqr.py --quick    # smoke run used by the tests

Each case runs a fixed number of iLQR passes (tolerance 0) on the 10 m hover-to-hover flight;
times are medians of repeats after compilation (`block_until_ready`). The baseline, measured
in the same run, is the single-quadrotor solve called b times in a Python loop.
"""

from __future__ import annotations

import argparse
import time

import common
import jax
import jax.numpy as jnp
import numpy as np

from jaxadmm.core import costs, ilqr
from jaxadmm.models import Quadrotor, quadrotor_params
from jaxadmm.models.body_problem import BodyProblem, body_data

common.enable_x64()


def flight(N, b, dtype, seed=0):
    rng = np.random.default_rng(seed)
    body = Quadrotor()
    prob = BodyProblem(body, "rk3")

    def one(i):
        mass = 0.5 * (1 + 0.1 * rng.uniform(-1, 1)) if i else 0.5
        x0 = jnp.zeros(body.nx, dtype).at[3].set(1.0).at[2].set(1.0)  # level, 1 m up
        xg = x0.at[0].set(10.0 + (rng.uniform(-2, 2) if i else 0.0))
        cost = costs.quadratic_cost(
            1e-2, 1e-4, 1e3, jnp.tile(xg, (N, 1)), jnp.zeros((N - 1, body.nu), dtype), dtype=dtype
        )
        data = body_data(prob, quadrotor_params(mass, dtype=dtype), cost, 5.0 / (N - 1), N)
        hover = [mass * 9.81 / body.n_act] * body.n_act + [0.0] * body.n_cable
        U0 = jnp.tile(jnp.array(hover, dtype), (N - 1, 1))
        return data, x0, U0

    items = [one(i) for i in range(b)]
    stack = jax.tree.map(lambda *a: jnp.stack(a), *items)
    return prob, items, stack


def run_case(N, b, dtype, iterations, repeats, baseline):
    prob, items, (data, x0, U0) = flight(N, b, dtype)
    settings = ilqr.Settings(cost_tolerance=0.0)
    batched = jax.jit(jax.vmap(lambda d, x, U: ilqr.solve(prob, d, x, U, settings, iterations)))
    t0 = time.perf_counter()
    compiled = batched.lower(data, x0, U0).compile()
    t_compile = time.perf_counter() - t0
    t, sol = common.median_time(lambda: compiled(data, x0, U0), repeats)
    passes = int(np.sum(sol.iterations))
    row = dict(
        N=N,
        b=b,
        dtype=jnp.dtype(dtype).name,
        compile_s=t_compile,
        solve_ms=t * 1e3,
        per_iteration_ms=t / int(np.max(sol.iterations)) * 1e3,
        per_problem_iteration_ms=t / passes * 1e3,
    )
    if baseline:
        single = jax.jit(lambda d, x, U: ilqr.solve(prob, d, x, U, settings, iterations))
        jax.block_until_ready(single(*items[0]))
        tl, _ = common.median_time(lambda: [single(*it) for it in items], max(1, repeats // 2))
        row["loop_per_problem_iteration_ms"] = tl / passes * 1e3
        row["speedup_vs_loop"] = tl / t
    return row


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="tiny smoke run")
    ap.add_argument("--json", help="write the rows to this file")
    args = ap.parse_args(argv)
    if args.quick:
        cases = [(15, 1, jnp.float64), (15, 3, jnp.float64)]
        iterations, repeats = 3, 2
    else:
        cases = [
            (N, b, dt)
            for dt in (jnp.float64, jnp.float32)
            for N in (15, 51)
            for b in (1, 3, 16, 256)
        ]
        iterations, repeats = 20, 7
    print(
        f"{'N':>3} {'b':>4} {'dtype':>7} {'compile s':>9} {'ms/iter':>8} {'ms/prob-iter':>12} "
        f"{'loop ms/prob-iter':>17} {'speedup':>7}"
    )
    rows = []
    for N, b, dt in cases:
        r = run_case(N, b, dt, iterations, repeats, baseline=b > 1 and b <= 16)
        rows.append(r)
        print(
            f"{r['N']:>3} {r['b']:>4} {r['dtype']:>7} {r['compile_s']:>9.2f} "
            f"{r['per_iteration_ms']:>8.3f} {r['per_problem_iteration_ms']:>12.4f} "
            f"{r.get('loop_per_problem_iteration_ms', float('nan')):>17.4f} "
            f"{r.get('speedup_vs_loop', float('nan')):>7.2f}",
            flush=True,
        )
    common.dump_rows(args.json, rows)
    return rows


if __name__ == "__main__":
    main()
