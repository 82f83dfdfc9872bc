"""Batch throughput on an accelerator: problems per second for many formations of R19 C and of
the RAL20 doorway, in float32 and float64, with the device's peak memory, for

- jaxadmm ADMM, the batch solver at the default settings (`jaxadmm.app.batch`, chunks of
  `--lanes` problems at once);
- the jaxadmm joint AL-iLQR, vmapped over the same chunks;
- jaxipm (the batched interior-point solver in JAX on PyPI; it needs an NVIDIA GPU with CUDA
  13 and Python >= 3.12) on the same joint problems, transcribed by
  `baselines/transcription.py`, where it can be imported; its row says why otherwise.

The formations: R19 C with the bench's random formations (configs/overlays/
bench_formations.toml); the doorway with load and agent masses drawn within ±20 % of the
config's (its geometry is fixed by the doorway). Times are of compiled calls only (compile
apart), `block_until_ready`; success is each solver's own convergence; the cost gap is the
median relative gap to the joint solve on the problems both solved.

    python experiments/gpu_bench.py                       # 1k, 8k, 64k; both problems, dtypes
    python experiments/gpu_bench.py --sizes 1024 --problems r19_c --dtypes float32
    python experiments/gpu_bench.py --quick               # 2 formations of R19 C, float64
                                                          # (tests, CPU)

Written to run where a GPU is lent; on this project's CPU machine only --quick is practical.
"""

from __future__ import annotations

import argparse
import time

import common
import jax
import numpy as np

from jaxadmm.app import batch, build
from jaxadmm.app import solve as solver
from jaxadmm.core.status import Status
from jaxadmm.team import joint
from jaxadmm.team import model as tm

SIZES = [1024, 8192, 65536]
DTYPES = ["float32", "float64"]
PROBLEMS = ("r19_c", "doorway")


def problem_config(name: str, dtype: str, quick: bool):
    """The batch config of a benchmark problem in precision `dtype`."""
    over = {("problem", "dtype"): dtype}
    if quick:
        over[("solver", "max_outer_iterations")] = 20
    if name == "r19_c":
        return common.load(None, (common.BENCH_FORMATIONS,), over)
    base = common.load("ral20_doorway")
    masses = {
        "batch": {
            "load_mass": [0.8 * base.load["mass"], 1.2 * base.load["mass"]],
            "agent_mass": [0.8 * np.min(base.agent["mass"]), 1.2 * np.min(base.agent["mass"])],
        }
    }
    return common.load("ral20_doorway", (masses,), {**over, ("solver", "method"): "admm"})


def peak_memory_mb() -> float:
    """The default device's peak bytes in use (GPU), else this process's peak RSS. -> MB."""
    stats = jax.devices()[0].memory_stats() or {}
    if "peak_bytes_in_use" in stats:
        return stats["peak_bytes_in_use"] / 2**20
    return common.peak_rss_mb()


def row(name, problem, dtype, m, solve_s, compile_s, converged, costs, reference=None):
    converged = np.asarray(converged, bool)
    gap = float("nan")
    if reference is not None:
        both = converged & reference["converged"]
        if both.any():
            gap = float(np.median(costs[both] / reference["costs"][both] - 1.0))
    return dict(
        method=name,
        problem=problem,
        dtype=dtype,
        problems=m,
        problems_per_s=m / solve_s,
        success=float(converged.mean()),
        median_cost_gap=gap,
        compile_s=compile_s,
        peak_memory_mb=peak_memory_mb(),
        converged=converged,
        costs=np.asarray(costs, float),
    )


def chunked(configs, lanes):
    """The formations' problems stacked in chunks of `lanes` (the last one padded with its
    first problem). -> team, [(data, UL, UA, real count)]."""
    team = build.from_config(configs[0])[0]
    out = []
    for start in range(0, len(configs), lanes):
        group = [build.from_config(c) for c in configs[start : start + lanes]]
        real = len(group)
        group += [group[0]] * (min(lanes, len(configs)) - real)
        out.append((batch.devices.stack([(d, g.UL, g.UA) for _, d, g in group]), real))
    return team, out


def joint_batch(configs, lanes):
    """The joint AL-iLQR vmapped over chunks of formations. -> (solve s, compile s,
    converged, costs)."""
    config = configs[0]
    settings = solver.joint_settings(config)
    static = dict(
        max_outer_iterations=config.solver["max_outer_iterations"],
        inner_max_iterations=config.solver["joint_inner_max_iterations"],
    )
    team, chunks = chunked(configs, lanes)

    def one(data, UL, UA):
        sol, XL, ULs, XA, UAs = joint.solve(team, data, UL, UA, settings, **static)
        return sol.status, tm.team_cost(team, data, XL, ULs, XA, UAs)

    fn = jax.jit(jax.vmap(one))
    t0 = time.perf_counter()
    compiled = fn.lower(*chunks[0][0]).compile()
    compile_s = time.perf_counter() - t0
    solve_s, status, costs = 0.0, [], []
    for args, real in chunks:
        t0 = time.perf_counter()
        st, cost = jax.block_until_ready(compiled(*args))
        solve_s += time.perf_counter() - t0
        status.append(np.asarray(st)[:real])
        costs.append(np.asarray(cost)[:real])
    status, costs = np.concatenate(status), np.concatenate(costs)
    return solve_s, compile_s, status == Status.CONVERGED, costs


def jaxipm_batch(configs, lanes):
    """jaxipm on the transcribed joint problems, vmapped over chunks, from the joint rollout
    of each formation's initial guess. -> (solve s, compile s, converged, costs), or the
    reason it cannot run (a str)."""
    try:
        import equinox as eqx
        import jaxipm
        from jaxipm.initialization import initialize_common_problem, initialize_problem_regular
        from jaxipm.solver import TerminationCode
        from jaxipm.solver import solve as ipm_solve
    except Exception as e:  # noqa: BLE001 (an absent package or CUDA: the row says which)
        return f"jaxipm not available here ({type(e).__name__}: {e})"
    from baselines import transcription

    team, data0, guess0 = build.from_config(configs[0])
    N = guess0.UL.shape[0] + 1
    nlp = transcription.transcribe(team, N)
    leaves0, treedef = jax.tree.flatten(data0)
    as_data = lambda leaves: jax.tree.unflatten(treedef, leaves)
    f = lambda x, *L: nlp.f(x.reshape(-1), as_data(L))
    c = lambda x, *L: nlp.c(x.reshape(-1), as_data(L))
    d = lambda x, *L: nlp.d(x.reshape(-1), as_data(L))

    def start(data, guess):
        XL, XA = tm.simulate(team, data, guess.UL, guess.UA)
        return nlp.pack(XL, guess.UL, XA, guess.UA)

    w0 = start(data0, guess0)
    ni = nlp.d(w0, data0).shape[0]
    big = 1e20 * np.ones(w0.shape[0])
    d_L, d_U = -np.inf * np.ones(ni), np.zeros(ni)
    t0 = time.perf_counter()
    args0 = tuple(leaves0)
    cp = initialize_common_problem(
        f, c, d, -big, big, d_L, d_U, w0, jaxipm.default_params(), [args0, args0, args0]
    )

    def one(w, *L):
        state = initialize_problem_regular(cp, w, args=[L, L, L])
        state, term = ipm_solve(cp, state)
        return state.it.x[: w.shape[0], 0], term.squeeze()

    fn = eqx.filter_jit(eqx.filter_vmap(one))
    starts = []
    for start_i in range(0, len(configs), lanes):
        group = [build.from_config(k) for k in configs[start_i : start_i + lanes]]
        real = len(group)
        group += [group[0]] * (min(lanes, len(configs)) - real)
        W = np.stack([np.asarray(start(dd, g)) for _, dd, g in group])
        L = batch.devices.stack([jax.tree.leaves(dd) for _, dd, _ in group])
        starts.append((W, L, real, group))
    jax.block_until_ready(fn(starts[0][0], *starts[0][1]))  # compile (and a first run)
    compile_s = time.perf_counter() - t0
    solve_s, ok, costs = 0.0, [], []
    for W, L, real, group in starts:
        t0 = time.perf_counter()
        x, term = jax.block_until_ready(fn(W, *L))
        solve_s += time.perf_counter() - t0
        term = np.asarray(term)[:real]
        ok.append((term == TerminationCode.CONVERGED) | (term == TerminationCode.ACCEPTABLE_POINT))
        costs += [float(nlp.f(x[j], group[j][1])) for j in range(real)]
    return solve_s, compile_s, np.concatenate(ok), np.array(costs)


def run(problem, dtype, m, lanes, seed, quick):
    config = problem_config(problem, dtype, quick)
    configs = batch.problem_configs(config, batch.sample_formations(config, m, seed))
    rows = []
    with build.precision(config):
        s, cs, ok, costs = joint_batch(configs, lanes)
        ref = dict(converged=np.asarray(ok, bool), costs=costs)
        rows.append(row("jaxadmm joint (vmapped)", problem, dtype, m, s, cs, ok, costs))
    r = batch.solve_batch(
        config, m, seed=seed, progress=False, scheduler="chunks", chunk_size=lanes
    )
    rows.append(
        row(
            "jaxadmm admm (batch, chunks)",
            problem,
            dtype,
            m,
            r.solve_time_s,
            r.compile_time_s,
            [x.converged for x in r.solutions],
            np.array([x.cost for x in r.solutions]),
            ref,
        )
    )
    with build.precision(config):
        out = jaxipm_batch(configs, lanes)
    if isinstance(out, str):
        rows.append(dict(method="jaxipm (vmapped)", problem=problem, dtype=dtype, note=out))
    else:
        rows.append(row("jaxipm (vmapped)", problem, dtype, m, *out, ref))
    return rows


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--sizes", type=int, nargs="+", default=SIZES)
    ap.add_argument("--problems", nargs="+", choices=PROBLEMS, default=list(PROBLEMS))
    ap.add_argument("--dtypes", nargs="+", choices=DTYPES, default=DTYPES)
    ap.add_argument("--lanes", type=int, default=1024, help="problems per compiled call")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--quick", action="store_true")
    ap.add_argument("--json", help="write the rows to this file")
    args = ap.parse_args(argv)
    if args.quick:
        args.sizes, args.problems, args.dtypes, args.lanes = [2], ["r19_c"], ["float64"], 2
    print(f"devices: {jax.devices()}")
    rows = []
    for problem in args.problems:
        for dtype in args.dtypes:
            for m in args.sizes:
                rows += run(problem, dtype, m, min(args.lanes, m), args.seed, args.quick)
    header = ["method", "problem", "dtype", "problems", "problems/s", "success", "gap", "peak MB"]
    cells = []
    for r in rows:
        if "note" in r:
            cells.append([r["method"], r["problem"], r["dtype"], r["note"], "", "", "", ""])
            continue
        cells.append(
            [
                r["method"],
                r["problem"],
                r["dtype"],
                str(r["problems"]),
                f"{r['problems_per_s']:.2f}",
                f"{r['success']:.0%}",
                f"{r['median_cost_gap']:+.2%}",
                f"{r['peak_memory_mb']:.0f}",
            ]
        )
    print(common.markdown_table(header, cells))
    if args.json:
        common.dump_rows(
            args.json,
            [{k: v for k, v in r.items() if k not in ("converged", "costs")} for r in rows],
        )
    return rows


if __name__ == "__main__":
    main()
