"""`solve_batch`: check the request, sample the problems, build the lanes' helpers and hand
them to a scheduler; one `Solution` per problem comes back in a `BatchResult`."""

from __future__ import annotations

import functools
import os
import time

import jax
import numpy as np

from jaxadmm.app import build
from jaxadmm.app import solve as solver
from jaxadmm.app.batch.devices import (
    chunk_shape,
    lane,
    lane_mesh,
    pick_scheduler,
    placer,
    resolve_devices,
    stack,
)
from jaxadmm.app.batch.results import BatchResult
from jaxadmm.app.batch.sampling import problem_configs, sample_formations
from jaxadmm.app.batch.schedulers import SCHEDULERS, Lanes
from jaxadmm.app.config import BATCH_SCHEDULERS, Config, ConfigError, from_dict
from jaxadmm.team import optimality


def solve_batch(
    config: Config,
    num: int,
    seed: int | None = None,
    chunk_size: int | None = None,
    devices=None,
    progress: bool = True,
    method: str | None = None,
    scheduler: str | None = None,
) -> BatchResult:
    """Sample `num` formations (`sample_formations`) and solve them all with one compiled,
    vmapped ADMM solve over `chunk_size` lanes, sharded over `devices` (package docstring).

    chunk_size None: config.batch["chunk_size"] (default 64). seed None: config.batch["seed"].
    method: "admm" or "admm-parallel" (default config.solver.method; the joint solver is not
    batched). scheduler: "auto", "chunks", "refill", "resident" or "loop" (default
    config.batch["scheduler"]; "auto" is resolved by `devices.pick_scheduler`, and the result
    records the scheduler that ran).
    progress: a tqdm bar over the problems (on stderr).
    Raises ConfigError (one line) for bad input before anything is compiled. Runs in the
    precision of problem.dtype (`build.precision`).
    """
    with build.precision(config):
        return _solve_batch(config, num, seed, chunk_size, devices, progress, method, scheduler)


def _solve_batch(config, num, seed, chunk_size, devices, progress, method, scheduler):
    t_build0 = time.perf_counter()
    config = from_dict(config.to_dict(), config.source, config.name, config.overlays)
    method = method or config.solver["method"]
    if method not in ("admm", "admm-parallel"):
        raise ConfigError(
            f"{config.source}: solver.method: batches solve with admm or "
            f"admm-parallel, got {method!r}"
        )
    if config.solver["agent_devices"] != 1:
        raise ConfigError(
            f"{config.source}: solver.agent_devices: single solves only (a batch spreads its "
            f"problems over the devices, --devices); set 1, got {config.solver['agent_devices']}"
        )
    scheduler = scheduler or config.batch["scheduler"]
    if scheduler not in BATCH_SCHEDULERS:
        raise ConfigError(
            f"{config.source}: batch.scheduler: must be one of "
            f"{', '.join(BATCH_SCHEDULERS)}, got {scheduler!r}"
        )
    chunk_size = config.batch["chunk_size"] if chunk_size is None else chunk_size
    if (
        not isinstance(chunk_size, (int, np.integer))
        or isinstance(chunk_size, bool)
        or chunk_size < 1
    ):
        raise ConfigError(
            f"{config.source}: --chunk: must be a positive integer, got {chunk_size!r}"
        )
    devs = resolve_devices(devices)
    scheduler = pick_scheduler(scheduler, devs)
    if scheduler == "loop" and (len(devs) > 1 or jax.process_count() > 1):
        raise ConfigError(
            f"{config.source}: batch.scheduler: 'loop' runs on one device of "
            f"one host; use 'chunks', 'refill' or 'resident' to shard over {len(devs)}"
        )
    seed = config.batch["seed"] if seed is None else seed
    samples = sample_formations(config, num, seed)
    configs = problem_configs(config, samples)
    C = chunk_shape(num, chunk_size, len(devs))
    settings = solver.admm_settings(config, method)
    static = solver.admm_static(config, method, progress=False)
    team = build.from_config(configs[0])[0]
    put = placer(devs)
    clock = {"build": time.perf_counter() - t_build0, "compile": 0.0, "solve": 0.0}
    compiled: dict = {}

    def problem(i):
        """Host inputs (data, UL0, UA0) of problem i."""
        t, data, guess = build.from_config(configs[i])
        if t != team:  # only numbers may differ between the problems of a batch
            raise ConfigError(f"{config.source}: sampled problems differ in structure")
        return data, np.asarray(guess.UL), np.asarray(guess.UA)

    def group_of(problem):
        def group(idx):
            """Device inputs of the problems idx, stacked and padded to C lanes by repeating
            the last one."""
            t0 = time.perf_counter()
            idx = list(idx) + [idx[-1]] * (C - len(idx))
            out = put(stack([problem(i) for i in idx]))
            clock["build"] += time.perf_counter() - t0
            return out

        return group

    def call(fn, *args):
        """Compile fn for args on its first use (timed apart), then run it (timed)."""
        key = (id(fn), jax.tree.leaves(args)[0].shape)
        if key not in compiled:
            t0 = time.perf_counter()
            compiled[key] = fn.lower(*args).compile()
            clock["compile"] += time.perf_counter() - t0
        fn = compiled[key]
        t0 = time.perf_counter()

        # XLA may lay out an output differently from how the compiled consumer expects it
        # (replicated instead of split over the devices): move such arrays, without copies
        # when they already agree (over several processes only onto the mesh's shardings: an
        # input that the program does not use reports none, or one device)
        def move(a, sh):
            if not isinstance(a, jax.Array) or a.sharding == sh:
                return a
            if jax.process_count() > 1 and not isinstance(sh, jax.sharding.NamedSharding):
                return a
            return jax.device_put(a, sh)

        args = jax.tree.map(move, args, fn.input_shardings[0])
        out = jax.block_until_ready(fn(*args))
        clock["solve"] += time.perf_counter() - t0
        return out

    bar = None
    if progress:
        from tqdm.auto import tqdm

        bar = tqdm(total=num, desc="batch", unit="problem", leave=True)
    lanes = Lanes(
        team=team,
        static=static,
        settings=settings,
        num=num,
        width=C,
        num_devices=len(devs),
        mesh=lane_mesh(devs),
        refill_every=config.batch["refill_every"],
        threads=config.batch["threads"] or os.cpu_count() or 1,
        problem=problem,
        group=group_of(problem),
        put=put,
        call=call,
        clock=clock,
        precision=functools.partial(build.precision, config),
        out=[None] * num,
        times=[None] * num,
        bar=bar,
    )
    try:
        lane_iterations = SCHEDULERS[scheduler](lanes)
    finally:
        if bar is not None:
            bar.close()
    results = [
        solver.admm_solution(configs[i], method, lanes.out[i], lanes.times[i], clock["compile"])
        for i in range(num)
    ]
    # ADMM's second solve (`Config.retry_start`) of the problems that did not converge: one
    # more pass of the same scheduler over them, from the other quadrotor start
    start = config.retry_start()
    failed = [i for i in range(num) if not results[i].converged] if start else []
    if failed:

        def retried(j):
            return problem(failed[j])

        again = lanes._replace(
            static=solver.admm_static(solver.retry_config(config), method, progress=False),
            num=len(failed),
            problem=retried,
            group=group_of(retried),
            out=[None] * len(failed),
            times=[None] * len(failed),
            bar=None,
        )
        lane_iterations += SCHEDULERS[scheduler](again)
        for j, i in enumerate(failed):  # the stop tests' tolerances are the first's
            second = solver.admm_solution(configs[i], method, again.out[j], again.times[j], 0.0)
            results[i] = solver.with_retry(results[i], second, start)
    for r in results:
        r.compile_time_s = clock["compile"]
    t0 = time.perf_counter()
    with lanes.precision():
        certify_all(configs, team, results, problem, C)
    clock["certify"] = time.perf_counter() - t0
    return BatchResult(
        config=config,
        method=method,
        seed=int(seed),
        samples=samples,
        solutions=results,
        compile_time_s=clock["compile"],
        solve_time_s=clock["solve"],
        build_time_s=clock["build"],
        chunk_size=C,
        devices=len(devs),
        scheduler=scheduler,
        lane_iterations=lane_iterations,
        certify_time_s=clock["certify"],
    )


def certify_all(configs, team, results, problem, width: int) -> None:
    """Every problem's first-order certificate (`optimality.certify`, vmapped over groups of
    `width` problems, compiled once), stored as each Solution's optimality test."""
    certify = jax.jit(jax.vmap(optimality.certify, in_axes=(None, 0, 0, 0, None)), static_argnums=0)
    tol = configs[0].solver["constraint_tolerance"]
    for start in range(0, len(results), width):
        idx = list(range(start, min(start + width, len(results))))
        idx += [idx[-1]] * (width - len(idx))
        data = stack([problem(i)[0] for i in idx])
        dtype = data.x0_load.dtype
        UL = np.stack([results[i].load_controls for i in idx]).astype(dtype)
        UA = np.stack([results[i].agent_controls for i in idx]).astype(dtype)
        c = certify(team, data, UL, UA, np.asarray(tol, dtype))
        for j, i in enumerate(idx[: min(width, len(results) - start)]):
            one = solver.finite_certificate(
                lane(c, j), team, lane(data, j), UL[j], UA[j], np.asarray(tol, dtype)
            )
            results[i].optimality = solver.optimality_test(
                one, configs[i].solver["optimality_tolerance"]
            )
