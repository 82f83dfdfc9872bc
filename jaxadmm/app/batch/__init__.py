"""Batch experiments: many sampled formations solved by one compiled, vmapped ADMM solve.

    import jaxadmm
    from jaxadmm.app import batch
    config = jaxadmm.load_config("configs/r19_3quad.toml",
                                 ["batch.radius=[0.8, 1.1]", "batch.load_mass=[0.5, 1.5]"],
                                 overlays=["configs/overlays/batch_tuned.toml",
                                           "configs/overlays/batch_caps.toml"])
    result = batch.solve_batch(config, num=256, seed=0)      # -> BatchResult
    batch.save_batch(result, "runs/batch")   # batch.npz, batch_summary.json, figures
    result.solutions[3]                       # a jaxadmm.Solution, as jaxadmm.solve returns

or `jaxadmm batch configs/r19_3quad.toml --num 256 --set batch.radius=[0.8,1.1] ...`.

The package: `sampling` (the `[batch]` ranges -> formations -> one config per problem),
`devices` (devices, lane count, sharding), `processes` (several processes), `schedulers`
(chunks, refill, loop), `driver` (`solve_batch`) and `results` (`BatchResult`, the batch
files).

One agent count per batch: `vmap` stacks the problems' arrays along a new axis, so every
problem must have the same shapes (b agents, N knots, the same model and options); the static
`Team` structure is shared and compiled once. Run one batch per agent count.

Solving (`solve_batch`): C lanes (config `batch.chunk_size`, default 64; never more than the
number of problems) run the ADMM solve vmapped over the problem axis of `TeamData` and the
initial guesses, the ADMM settings shared; memory is bounded by the C lanes. The scheduler
(`batch.scheduler`: "chunks", "refill", "resident" or "loop"; the default "auto" picks "loop"
on one CPU device of one process and "chunks" otherwise, `devices.pick_scheduler`) decides how
the problems take the lanes (`schedulers`); `BatchResult.lane_utilisation` is the share of the computed lane
iterations that the problems needed.

With chunks or refill a problem's result equals a single solve of the same config up to
rounding (the batched XLA kernels round differently, and ADMM amplifies that difference before
it stops); with loop exactly. Inside an outer iteration the inner iLQR solves run to a cost
tolerance, so under vmap they wait for the slowest agent of the slowest lane: batches cap them
(`solver.inner_max_iterations`, with a larger `solver.inner_first_max_iterations` for the
first outer iteration): the overlay configs/overlays/batch_caps.toml;
configs/overlays/batch_tuned.toml is the ADMM schedule the batch experiments use. Pads (a
first group smaller than C, a last chunk) repeat a problem and are dropped.

Sharding: with K devices (`devices`: a count or a list; default all of `jax.devices()`), the
chunk size is rounded up to a multiple of K and the problem axis of every input is sharded over
the devices (`devices`); the settings are replicated. Each device solves its share of the
lanes; the results equal the unsharded run (the batched loops only stop when all lanes on all
devices have stopped). On one CPU, `XLA_FLAGS=--xla_force_host_platform_device_count=4
JAX_PLATFORMS=cpu` makes 4 devices (set it before jax is imported).

Several processes (`processes`): `jaxadmm batch ... --processes K` starts K processes on this
machine that join one group with JAX's multi-controller runtime (`jax.distributed`; Gloo
collectives on CPU); the problem axis is then sharded over the devices of all of them, every
process samples the same problems from the same seed, and process 0 writes the files. On
several hosts, run the same command on each with its own `--process-id` and process 0's
address:

    # on host 0 (10.0.0.1); then the same on host 1 with --process-id 1
    jaxadmm batch configs/r19_3quad.toml --num 1024 --out runs/batch1024 \
        --processes 2 --process-id 0 --coordinator 10.0.0.1:8476

"""

from __future__ import annotations

from jaxadmm.app.batch.devices import MESH_AXIS, chunk_shape, pick_scheduler, resolve_devices
from jaxadmm.app.batch.driver import solve_batch
from jaxadmm.app.batch.processes import check_group, join, launch
from jaxadmm.app.batch.results import (
    BATCH_FIGURES,
    BATCH_FILES,
    BatchResult,
    check_writable,
    save_batch,
    save_figures,
)
from jaxadmm.app.batch.sampling import problem_configs, sample_formations
from jaxadmm.app.batch.schedulers import SCHEDULERS, Lanes, batched_solver, lane_functions

__all__ = [
    "BATCH_FIGURES",
    "BATCH_FILES",
    "MESH_AXIS",
    "SCHEDULERS",
    "BatchResult",
    "Lanes",
    "batched_solver",
    "check_group",
    "check_writable",
    "chunk_shape",
    "join",
    "lane_functions",
    "launch",
    "pick_scheduler",
    "problem_configs",
    "resolve_devices",
    "sample_formations",
    "save_batch",
    "save_figures",
    "solve_batch",
]
