"""Batch experiments: many sampled formations solved by one compiled, vmapped ADMM solve.

    import jaxadmm
    from jaxadmm.app import batch
    config = jaxadmm.load_config("configs/r19_3quad.toml", batch.TUNED + batch.BATCH_CAPS +
                                 ["batch.radius=[0.8, 1.1]", "batch.load_mass=[0.5, 1.5]"])
    result = batch.solve_batch(config, num=256, seed=0)      # -> BatchResult
    batch.save_batch(result, "runs/batch")   # batch.npz, batch_summary.json, figures
    result.solutions[3]                       # a jaxadmm.Solution, as jaxadmm.solve returns

or `jaxadmm batch configs/r19_3quad.toml --num 256 --set batch.radius=[0.8,1.1] ...`.

Sampling (`sample_formations`): the `[batch]` config section gives uniform ranges [low, high]
of `radius`, `height` (or `cable_length`, and then the height is sqrt(length² − radius²)),
`azimuth_offset`, the load's horizontal goal displacement `goal_distance` and `goal_heading`
(radians from +x; the vertical part of the config's goal displacement is kept), `load_mass`
and `agent_mass` (one mass for all agents of a problem). A parameter without a range keeps the
config's value. Every draw comes from one (num, 8) table of U[0, 1) numbers of
`numpy.random.default_rng(seed)`, one column per parameter: problem i is the same whatever
`num` is and whichever other ranges are given. Each sample becomes a full config
(`config.replace(formation=..., load=..., agent=...)`, validated like any config) and a
`team.from_config` problem.

One agent count per batch: `vmap` stacks the problems' arrays along a new axis, so every
problem must have the same shapes (b agents, N knots, the same model and options); the static
`Team` structure is shared and compiled once. Run one batch per agent count.

Solving (`solve_batch`): C lanes (config `batch.chunk_size`, default 64; never more than the
number of problems) run the ADMM solve vmapped over the problem axis of `TeamData` and the
initial guesses, the ADMM settings shared; memory is bounded by the C lanes. Three schedulers
(`batch.scheduler`):

- "chunks" (default): `jax.jit(jax.vmap(admm.solve))` per chunk of C problems; the batched
  `lax.while_loop` runs until every lane of the chunk has stopped (each lane is frozen where it
  stopped), so every problem of a chunk costs as much as the slowest one.
- "refill": the solve is split into `admm.init` / `admm.step` / `admm.finish`
  (`lane_functions`). One compiled call advances every lane by `batch.refill_every` outer
  iterations (a lane whose problem stopped is left as it is); then the host reads the lanes'
  statuses, collects the solutions of the problems that stopped and places the next problems
  (initialised C at a time, ahead of need) into the freed lanes. A slow problem holds one lane,
  not the batch: the lanes compute about Σ outer iterations / C steps instead of the slowest
  problem's count for every chunk (`BatchResult.lane_utilisation` reports the ratio).
- "loop": no vmap; the single-problem `admm.solve` (the executable `jaxadmm.solve` compiles,
  so the results are the single solves' exactly) called on every problem from `batch.threads`
  host threads at once (default one per CPU core). On a CPU, where vmap of these small
  matrices does not amortise XLA's per-operation cost, this is the fastest (README); one
  device only.

With chunks or refill a problem's result equals a single solve of the same config up to
rounding (`tests/test_batch.py` checks 1e-8 on double integrators and on 3 quadrotor
formations; the batched XLA kernels round differently, and ADMM amplifies that difference
about 10⁷-fold before it stops, so a few of 256 quadrotor problems differ by up to 6e-7);
with loop exactly. Inside an outer iteration the inner iLQR solves run to a cost tolerance, so
under vmap they wait for the slowest agent of the slowest lane: batches cap them
(`solver.inner_max_iterations`, with a larger `solver.inner_first_max_iterations` for the
first outer iteration): `BATCH_CAPS` below. `TUNED` is the ADMM schedule the batch
experiments use. Pads (a first group smaller than C, a last chunk) repeat a problem and are
dropped.

Sharding: with K devices (`devices`: a count or a list; default all of `jax.devices()`), the
chunk size is rounded up to a multiple of K and the problem axis of every input is sharded over
a 1-D `Mesh(devices, ("problems",))` with `NamedSharding(mesh, PartitionSpec("problems"))`;
the settings are replicated. Each device solves its share of the lanes; the results equal the
unsharded run (the batched loops only stop when all lanes on all devices have stopped). On one
CPU, `XLA_FLAGS=--xla_force_host_platform_device_count=4 JAX_PLATFORMS=cpu` makes 4 devices
(set it before jax is imported).

Multi-host: start the same command on every host, each first calling
`jax.distributed.initialize` (after it, `jax.devices()` lists the devices of all hosts and
the mesh spans them; every host samples the same problems from the same seed, the inputs are
built with `jax.make_array_from_callback`, results are gathered with
`multihost_utils.process_allgather`, and only process 0 writes files). Two hosts:

    # on host 0 (10.0.0.1); then the same on host 1 with process_id=1
    python -c "import jax; jax.distributed.initialize('10.0.0.1:8476', num_processes=2, \\
        process_id=0); from jaxadmm.app.cli import main; raise SystemExit(main(['batch', \\
        'configs/r19_3quad.toml', '--num', '1024', '--out', 'runs/batch1024']))"

(On SLURM, Cloud TPU and similar clusters `jax.distributed.initialize()` needs no arguments.)
"""

from __future__ import annotations

import concurrent.futures
import dataclasses
import functools
import math
import os
import pathlib
import time

import jax
import jax.numpy as jnp
import numpy as np
from jax import lax

from jaxadmm.app import build
from jaxadmm.app import results as io
from jaxadmm.app import solve as solver
from jaxadmm.app.config import BATCH_RANGES, BATCH_SCHEDULERS, Config, ConfigError, from_dict
from jaxadmm.core.status import Status
from jaxadmm.team import admm

# the ADMM schedule of the batch experiments (overrides; the shipped configs keep R19's)
TUNED = [
    "solver.penalty_initial=1e-4",
    "solver.penalty_scaling=3",
    "solver.penalty_max=1e4",
    "solver.inner_cost_tolerance=1e-6",
    "solver.constraint_tolerance=1e-4",
    "solver.max_outer_iterations=100",
]
# small fixed inner caps: under vmap every lane waits for the slowest inner solve
BATCH_CAPS = ["solver.inner_max_iterations=20", "solver.inner_first_max_iterations=50"]

BATCH_FILES = ("batch.npz", "batch_summary.json")
BATCH_FIGURES = ("batch_success.png", "batch_iterations.png")
MESH_AXIS = "problems"


# --- sampling ------------------------------------------------------------------------------


def _base_goal(config: Config):
    fm, d = config.formation, config.problem["dim"]
    start = np.zeros(d) if fm["load_start"] is None else np.array(fm["load_start"], float)
    goal = (
        start + np.eye(d)[0] * 10.0 if fm["load_goal"] is None else np.array(fm["load_goal"], float)
    )
    return start, goal


def sample_formations(config: Config, num: int, seed: int | None = None) -> dict:
    """Sample `num` formations from the `[batch]` ranges of config. -> dict of NumPy arrays.

    Keys (each with a leading axis num): radius, height, azimuth_offset, goal_distance,
    load_mass, agent_mass (num,) — agent_mass is (num, b) when the config gives one mass per
    agent and no range — load_start, load_goal (num, d); in 3-D also cable_length and
    goal_heading (num,). seed None: config.batch["seed"].
    """
    if not isinstance(num, (int, np.integer)) or isinstance(num, bool) or num < 1:
        raise ConfigError(f"{config.source}: --num: must be a positive integer, got {num!r}")
    bt, fm, d = config.batch, config.formation, config.problem["dim"]
    seed = bt["seed"] if seed is None else seed
    if not isinstance(seed, (int, np.integer)) or isinstance(seed, bool) or seed < 0:
        raise ConfigError(f"{config.source}: batch.seed: must be an integer >= 0, got {seed!r}")
    u = np.random.default_rng(int(seed)).uniform(size=(int(num), len(BATCH_RANGES)))
    col = {k: u[:, j] for j, k in enumerate(BATCH_RANGES)}

    def draw(key, fixed):
        r = bt[key]
        if r is None:
            return np.broadcast_to(np.asarray(fixed, float), (num,) + np.shape(fixed)).copy()
        return r[0] + col[key] * (r[1] - r[0])

    start, goal = _base_goal(config)
    delta = goal - start
    out = {
        "radius": draw("radius", fm["radius"]),
        "azimuth_offset": draw("azimuth_offset", fm["azimuth_offset"]),
    }
    if bt["cable_length"] is not None:
        out["cable_length"] = draw("cable_length", 0.0)
        out["height"] = np.sqrt(out["cable_length"] ** 2 - out["radius"] ** 2)
    else:
        out["height"] = draw("height", fm["height"])
        if d == 3:
            out["cable_length"] = np.hypot(out["radius"], out["height"])
    if d == 3:
        out["goal_distance"] = draw("goal_distance", math.hypot(delta[0], delta[1]))
        out["goal_heading"] = draw("goal_heading", math.atan2(delta[1], delta[0]))
        disp = np.stack(
            [
                out["goal_distance"] * np.cos(out["goal_heading"]),
                out["goal_distance"] * np.sin(out["goal_heading"]),
                np.full(num, delta[2]),
            ],
            axis=1,
        )
    else:
        out["goal_distance"] = draw("goal_distance", delta[0])
        disp = np.stack([out["goal_distance"], np.full(num, delta[1])], axis=1)
    out["load_start"] = np.tile(start, (num, 1))
    out["load_goal"] = start + disp
    out["load_mass"] = draw("load_mass", config.load["mass"])
    out["agent_mass"] = draw("agent_mass", config.agent["mass"])
    return out


def problem_configs(config: Config, samples: dict) -> list[Config]:
    """One validated config per sample (ConfigError names the problem that is invalid)."""
    num = samples["radius"].shape[0]
    out = []
    for i in range(num):
        formation = {
            "radius": float(samples["radius"][i]),
            "height": float(samples["height"][i]),
            "azimuth_offset": float(samples["azimuth_offset"][i]),
            "cable_length": None,  # from radius and height
            "load_start": samples["load_start"][i].tolist(),
            "load_goal": samples["load_goal"][i].tolist(),
        }
        mass = samples["agent_mass"][i]
        try:
            out.append(
                config.replace(
                    formation=formation,
                    load={"mass": float(samples["load_mass"][i])},
                    agent={"mass": mass.tolist() if mass.ndim else float(mass)},
                )
            )
        except ConfigError as e:
            raise ConfigError(f"{e} (sampled problem {i})") from None
    return out


# --- solving -------------------------------------------------------------------------------


@dataclasses.dataclass
class BatchResult:
    """The outcome of `solve_batch`: one `solver.Solution` per problem (solutions[i]), the
    sampled parameters (samples: dict of (M, ...) arrays) and the timings.

    compile_time_s: the one compilation (lower + compile, first chunk's shape);
    solve_time_s: the compiled calls of all chunks, transfers included (the pads too);
    build_time_s: sampling, configs and problem arrays on the host. Each solution's own
    solve_time_s is its share of its chunk's time, its compile_time_s the batch's.
    """

    config: Config
    method: str
    seed: int
    samples: dict
    solutions: list
    compile_time_s: float
    solve_time_s: float
    build_time_s: float
    chunk_size: int
    devices: int
    scheduler: str = "chunks"
    lane_iterations: int = 0

    @property
    def lane_utilisation(self) -> float:
        """Outer iterations the problems needed / lane iterations computed (1: no lane ever
        waited; the chunks scheduler makes lanes wait for the slowest of their chunk)."""
        used = sum(s.outer_iterations for s in self.solutions)
        return used / self.lane_iterations if self.lane_iterations else math.nan

    @property
    def num_problems(self) -> int:
        return len(self.solutions)

    @property
    def num_converged(self) -> int:
        return sum(bool(s.converged) for s in self.solutions)

    @property
    def success_rate(self) -> float:
        return self.num_converged / self.num_problems

    @property
    def problems_per_second(self) -> float:
        return self.num_problems / self.solve_time_s if self.solve_time_s > 0 else math.inf

    def summary(self) -> dict:
        """The batch_summary.json object."""
        problems = []
        for i, s in enumerate(self.solutions):
            entry = s.summary()
            entry["index"] = i
            entry["sampled"] = {k: v[i] for k, v in self.samples.items()}
            problems.append(entry)
        return {
            "problems": problems,
            "num_problems": self.num_problems,
            "num_converged": self.num_converged,
            "success_rate": self.success_rate,
            "solve_time_s": self.solve_time_s,
            "problems_per_second": self.problems_per_second,
            "compile_time_s": self.compile_time_s,
            "build_time_s": self.build_time_s,
            "chunk_size": self.chunk_size,
            "scheduler": self.scheduler,
            "lane_iterations": self.lane_iterations,
            "lane_utilisation": self.lane_utilisation,
            "devices": self.devices,
            "method": self.method,
            "seed": self.seed,
            "config": self.config.name,
            "ranges": {k: self.config.batch[k] for k in BATCH_RANGES},
        }

    def arrays(self) -> dict:
        """The batch.npz arrays: `io.result_arrays` of every problem stacked on a leading
        axis M (histories NaN-padded to the longest), status, outer_iterations, cost,
        max_violation, converged (M,), and the sampled parameters."""
        per = [io.result_arrays(s) for s in self.solutions]
        out = {}
        for key in per[0]:
            parts = [p[key] for p in per]
            if key.endswith("_history") or key.startswith("iterate_"):
                K = max(a.shape[0] for a in parts)
                parts = [
                    np.concatenate([a, np.full((K - a.shape[0],) + a.shape[1:], np.nan)])
                    for a in parts
                ]
            out[key] = np.stack(parts)
        out["status"] = np.array([s.status_code for s in self.solutions], np.int32)
        out["converged"] = np.array([s.converged for s in self.solutions])
        out["outer_iterations"] = np.array([s.outer_iterations for s in self.solutions], np.int32)
        out["cost"] = np.array([s.cost for s in self.solutions])
        out["max_violation"] = np.array([s.max_violation for s in self.solutions])
        for k, v in self.samples.items():
            out[k] = np.asarray(v)
        return out


def resolve_devices(devices=None) -> list:
    """None: all of jax.devices(); an int K: the first K; or a list of devices."""
    avail = jax.devices()
    if devices is None:
        return list(avail)
    if isinstance(devices, (int, np.integer)) and not isinstance(devices, bool):
        if not 1 <= devices <= len(avail):
            raise ConfigError(
                f"--devices: must be between 1 and {len(avail)} (the devices "
                f"JAX sees), got {devices}"
            )
        return list(avail[:devices])
    devices = list(devices)
    if not devices:
        raise ConfigError("--devices: empty device list")
    return devices


def chunk_shape(num: int, chunk_size: int, num_devices: int) -> int:
    """Problems per compiled call: min(chunk_size, num) rounded up to a multiple of K."""
    c = min(int(chunk_size), int(num))
    return -(-c // num_devices) * num_devices


def batched_solver(team, static: dict):
    """jit(vmap(admm.solve)) over (data, UL0, UA0), the settings shared. One function per
    (team, static options), so a repeated batch of the same shapes reuses its compilation."""
    return _batched_solver(team, tuple(sorted(static.items())))


@functools.lru_cache(maxsize=16)
def _batched_solver(team, static: tuple):
    def one(data, UL0, UA0, settings):
        return admm.solve(team, data, UL0, UA0, settings, **dict(static))

    return jax.jit(jax.vmap(one, in_axes=(0, 0, 0, None)))


@functools.lru_cache(maxsize=16)
def lane_functions(team, static: tuple):
    """The compiled pieces of the refill scheduler, each vmapped over W lanes:
    start(data, UL0, UA0, settings) -> admm.State after `admm.init` and the first outer
    iteration (the one with the larger inner cap, done for a whole group at once);
    advance(data, states, settings, n) -> the states after n more outer iterations (a lane
    that stopped is left as it is); finish(data, states) -> admm.Solution;
    place(states, data, new_states, new_data, mask, src) -> lanes j with mask[j] take row
    src[j] of the new states and data."""
    st = dict(static)
    init_kw = dict(
        max_outer_iterations=st["max_outer_iterations"],
        store_iterates=st["store_iterates"],
        presolve=st["presolve"],
    )
    step_kw = dict(
        order=st["order"], schedule=st["schedule"], inner_max_iterations=st["inner_max_iterations"]
    )

    def init_one(data, UL0, UA0, settings):
        return admm.init(team, data, UL0, UA0, settings, **init_kw)

    def start_one(data, UL0, UA0, settings):
        return admm.step(team, data, init_one(data, UL0, UA0, settings), settings, **step_kw)

    def advance_one(data, s, settings, n):
        def body(_, s):
            new = admm.step(team, data, s, settings, **step_kw)
            go = admm.running(s)
            return jax.tree.map(lambda a, b: jnp.where(go, a, b), new, s)

        return lax.fori_loop(0, n, body, s)

    def place(states, data, new_states, new_data, mask, src):
        def take(new, old):
            m = mask.reshape(mask.shape + (1,) * (old.ndim - 1))
            return jnp.where(m, new[src], old)

        return jax.tree.map(take, (new_states, new_data), (states, data))

    return dict(
        start=jax.jit(jax.vmap(start_one, in_axes=(0, 0, 0, None))),
        advance=jax.jit(jax.vmap(advance_one, in_axes=(0, 0, None, None))),
        finish=jax.jit(jax.vmap(lambda data, s: admm.finish(team, data, s))),
        place=jax.jit(place),
    )


def _stack(trees):
    return jax.tree.map(lambda *a: np.stack([np.asarray(x) for x in a]), *trees)


def _placer(devices):
    """host pytree -> device pytree, the problem axis sharded over several devices (the
    settings stay Python numbers, as in `solver.solve`: replicated, weakly typed)."""
    if len(devices) == 1 and jax.process_count() == 1:
        return lambda tree: jax.device_put(tree, devices[0])
    mesh = jax.sharding.Mesh(np.array(devices), (MESH_AXIS,))
    split = jax.sharding.NamedSharding(mesh, jax.sharding.PartitionSpec(MESH_AXIS))

    def leaf(a):
        a = np.asarray(a)
        return jax.make_array_from_callback(a.shape, split, lambda idx: a[idx])

    return lambda tree: jax.tree.map(leaf, tree)


def _to_host(tree):
    if jax.process_count() > 1:
        from jax.experimental import multihost_utils

        return multihost_utils.process_allgather(tree, tiled=True)
    return jax.tree.map(np.asarray, tree)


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
    vmapped ADMM solve over `chunk_size` lanes, sharded over `devices` (module docstring).

    chunk_size None: config.batch["chunk_size"] (default 64). seed None: config.batch["seed"].
    method: "admm" or "admm-parallel" (default config.solver.method; the joint solver is not
    batched). scheduler: "chunks", "refill" or "loop" (default config.batch["scheduler"]).
    progress: a tqdm bar over the problems (on stderr).
    Raises ConfigError (one line) for bad input before anything is compiled. Runs in the
    precision of problem.dtype (`build.precision`).
    """
    with build.precision(config):
        return _solve_batch(config, num, seed, chunk_size, devices, progress, method, scheduler)


def _solve_batch(config, num, seed, chunk_size, devices, progress, method, scheduler):
    t_build0 = time.perf_counter()
    config = from_dict(config.to_dict(), config.source, config.name)
    method = method or config.solver["method"]
    if method not in ("admm", "admm-parallel"):
        raise ConfigError(
            f"{config.source}: solver.method: batches solve with admm or "
            f"admm-parallel, got {method!r}"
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
    if scheduler == "loop" and (len(devs) > 1 or jax.process_count() > 1):
        raise ConfigError(
            f"{config.source}: batch.scheduler: 'loop' runs on one device of "
            f"one host; use 'chunks' or 'refill' to shard over {len(devs)}"
        )
    seed = config.batch["seed"] if seed is None else seed
    samples = sample_formations(config, num, seed)
    configs = problem_configs(config, samples)
    C = chunk_shape(num, chunk_size, len(devs))
    settings = solver.admm_settings(config)
    static = solver.admm_static(config, method, progress=False)
    team = build.from_config(configs[0])[0]
    put = _placer(devs)
    clock = {"build": time.perf_counter() - t_build0, "compile": 0.0, "solve": 0.0}

    def problem(i):
        """Host inputs (data, UL0, UA0) of problem i."""
        t, data, guess = build.from_config(configs[i])
        if t != team:  # only numbers may differ between the problems of a batch
            raise ConfigError(f"{config.source}: sampled problems differ in structure")
        return data, np.asarray(guess.UL), np.asarray(guess.UA)

    def group(idx):
        """Device inputs of the problems idx, stacked and padded to C lanes by repeating the
        last one."""
        t0 = time.perf_counter()
        idx = list(idx) + [idx[-1]] * (C - len(idx))
        out = put(_stack([problem(i) for i in idx]))
        clock["build"] += time.perf_counter() - t0
        return out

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
        # when they already agree
        args = jax.tree.map(
            lambda a, sh: (
                jax.device_put(a, sh) if isinstance(a, jax.Array) and a.sharding != sh else a
            ),
            args,
            fn.input_shardings[0],
        )
        out = jax.block_until_ready(fn(*args))
        clock["solve"] += time.perf_counter() - t0
        return out

    compiled: dict = {}
    bar = None
    if progress:
        from tqdm.auto import tqdm

        bar = tqdm(total=num, desc="batch", unit="problem", leave=True)
    lanes: list = [None] * num
    try:
        if scheduler == "chunks":
            lane_iterations = _run_chunks(team, static, settings, num, C, group, call, lanes, bar)
        elif scheduler == "loop":
            lane_iterations = _run_loop(
                team,
                static,
                settings,
                num,
                problem,
                config.batch["threads"] or os.cpu_count() or 1,
                put,
                clock,
                lanes,
                bar,
            )
        else:
            lane_iterations = _run_refill(
                team,
                static,
                settings,
                config.batch["refill_every"],
                num,
                C,
                len(devs),
                group,
                put,
                call,
                lanes,
                bar,
            )
    finally:
        if bar is not None:
            bar.close()
    share = clock["solve"] / num
    results = [
        solver.admm_solution(configs[i], method, lanes[i], share, clock["compile"])
        for i in range(num)
    ]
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
    )


def _lane(tree, j):
    return jax.tree.map(lambda a: a[j], tree)


def _run_chunks(team, static, settings, num, C, group, call, lanes, bar):
    """Chunks of C problems, each one vmapped `admm.solve` run until its slowest lane stops.
    -> lane iterations computed (C per outer iteration of each chunk)."""
    fn = batched_solver(team, static)
    work = 0
    for start in range(0, num, C):
        idx = list(range(start, min(start + C, num)))
        out = _to_host(call(fn, *group(idx), settings))
        for j, i in enumerate(idx):
            lanes[i] = _lane(out, j)
        work += C * int(np.max(out.outer_iterations))
        if bar is not None:
            bar.update(len(idx))
    return work


def _run_loop(team, static, settings, num, problem, threads, put, clock, lanes, bar):
    """The single-problem `admm.solve` (the executable `jaxadmm.solve` compiles), called on
    each problem from `threads` host threads at once: nothing waits for another problem.
    Solve time is the wall time of the calls. -> outer iterations computed."""
    t0 = time.perf_counter()
    inputs = [put(problem(i)) for i in range(num)]
    clock["build"] += time.perf_counter() - t0
    t0 = time.perf_counter()
    fn = admm.solve.lower(team, *inputs[0], settings, **static).compile()
    clock["compile"] += time.perf_counter() - t0

    def one(i):
        out = jax.tree.map(np.asarray, jax.block_until_ready(fn(*inputs[i], settings)))
        if bar is not None:
            bar.update(1)
        return out

    t0 = time.perf_counter()
    with concurrent.futures.ThreadPoolExecutor(max_workers=threads) as pool:
        lanes[:] = list(pool.map(one, range(num)))
    clock["solve"] += time.perf_counter() - t0
    return sum(int(s.outer_iterations) for s in lanes)


def _run_refill(team, static, settings, refill_every, num, C, K, group, put, call, lanes, bar):
    """C lanes; every `refill_every` outer iterations the lanes whose problem stopped hand in
    their solution and take the next problems, started C at a time ahead of need (`init` and
    the first outer iteration, whose inner cap is larger, done for the whole group at once).
    Once no problem waits and at most an eighth of the lanes are busy, the busy lanes move to
    C/8 lanes (a multiple of the K devices; one more compiled width), so a slow last problem
    does not keep every lane computing. -> lane iterations computed."""
    fns = lane_functions(team, tuple(sorted(static.items())))
    n = np.int32(refill_every)
    cap = static["max_outer_iterations"]
    pending = list(range(num))
    work = 0

    def next_group():
        nonlocal work
        idx = pending[:C]
        del pending[:C]
        data, UL, UA = group(idx)
        work += C
        return call(fns["start"], data, UL, UA, settings), data, idx

    states, data, idx = next_group()
    held = np.full(C, -1)  # problem index of each lane, -1: idle
    held[: len(idx)] = idx
    buffer = None  # (states, data, problems, next row) started ahead

    def waiting():  # problems not yet in a lane
        return bool(pending) or (buffer is not None and buffer[3] < len(buffer[2]))

    while True:
        status, outer = _to_host((states.status, states.outer))
        stopped = (held >= 0) & ((status != Status.RUNNING) | (outer >= cap))
        if stopped.any():
            out = _to_host(call(fns["finish"], data, states))
            for j in np.flatnonzero(stopped):
                lanes[held[j]] = _lane(out, j)
            held[stopped] = -1
            if bar is not None:
                bar.update(int(stopped.sum()))
        free = np.flatnonzero(held < 0)  # idle lanes (and the first group's pads)
        while len(free) and waiting():
            if buffer is None or buffer[3] == len(buffer[2]):
                buffer = (*next_group(), 0)
            new_states, new_data, idx, row = buffer
            k = min(len(free), len(idx) - row)
            mask = np.zeros(len(held), bool)
            src = np.zeros(len(held), np.int32)
            mask[free[:k]] = True
            src[free[:k]] = np.arange(row, row + k)
            states, data = call(fns["place"], states, data, new_states, new_data, mask, src)
            held[free[:k]] = idx[row : row + k]
            buffer = (new_states, new_data, idx, row + k)
            free = free[k:]
        busy = np.flatnonzero(held >= 0)
        if not len(busy):
            return work
        narrower = -(-(C // 8) // K) * K
        if not waiting() and len(busy) <= narrower < len(held):
            keep = np.concatenate([busy, np.full(narrower - len(busy), busy[0])])
            states, data = put(_lane(_to_host((states, data)), keep))
            held = np.concatenate([held[busy], np.full(narrower - len(busy), -1)])
        states = call(fns["advance"], data, states, settings, n)
        work += len(held) * int(n)


# --- files ---------------------------------------------------------------------------------


def check_writable(directory, force: bool = False) -> pathlib.Path:
    """As `io.check_writable`, for the batch files. Raises io.OutputExistsError."""
    directory = pathlib.Path(directory)
    io.check_writable(directory, force=True)
    existing = [n for n in BATCH_FILES if (directory / n).exists()]
    if existing and not force:
        raise io.OutputExistsError(
            f"{directory}: already holds {', '.join(existing)} (use --force to overwrite)"
        )
    return directory


def save_batch(
    result: BatchResult, directory, force: bool = False, figures: bool = True
) -> pathlib.Path:
    """Write batch.npz, batch_summary.json and the figures (batch_success.png: success against
    each sampled parameter; batch_iterations.png: histogram of outer iterations), each file
    atomically; batch_summary.json last (an old one is removed first), so it marks a complete
    batch. Refuses (io.OutputExistsError) a directory holding a batch unless force."""
    directory = check_writable(directory, force)
    directory.mkdir(parents=True, exist_ok=True)
    arrays, summary = result.arrays(), result.summary()
    (directory / "batch_summary.json").unlink(missing_ok=True)
    io.write_npz(directory / "batch.npz", arrays)
    if figures:
        save_figures(result, directory)
    io.write_json(directory / "batch_summary.json", summary)
    return directory


def save_figures(result: BatchResult, directory) -> None:
    import io as _io

    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    directory = pathlib.Path(directory)
    ok = np.array([s.converged for s in result.solutions], float)
    params = [(k, v) for k, v in result.samples.items() if np.ndim(v) == 1]

    def save(fig, name):
        buf = _io.BytesIO()
        fig.savefig(buf, format="png", dpi=100, bbox_inches="tight")
        plt.close(fig)
        io.atomic_write_bytes(directory / name, lambda f: f.write(buf.getvalue()))

    cols = 3
    rows = max(1, -(-len(params) // cols))
    fig, axes = plt.subplots(rows, cols, figsize=(4.2 * cols, 2.8 * rows), squeeze=False)
    jitter = np.random.default_rng(0).uniform(-0.05, 0.05, ok.size)
    for ax, (key, v) in zip(axes.ravel(), params):
        ax.plot(v, ok + jitter, ".", ms=4, alpha=0.5, color="tab:gray")
        lo, hi = float(np.min(v)), float(np.max(v))
        if hi > lo:
            edges = np.linspace(lo, hi, 9)
            which = np.clip(np.digitize(v, edges) - 1, 0, 7)
            centers, rates = [], []
            for b in range(8):
                m = which == b
                if m.any():
                    centers.append(0.5 * (edges[b] + edges[b + 1]))
                    rates.append(ok[m].mean())
            ax.plot(centers, rates, "-o", color="tab:blue", ms=4, label="success rate")
        else:
            ax.plot([lo], [ok.mean()], "o", color="tab:blue", label="success rate (fixed)")
        ax.set_ylim(-0.1, 1.1)
        ax.set_xlabel(key)
        ax.grid(alpha=0.3)
    for ax in axes.ravel()[len(params) :]:
        ax.axis("off")
    axes[0, 0].set_ylabel("converged")
    axes[0, 0].legend(fontsize=7)
    fig.suptitle(f"{result.config.name}: {result.num_converged}/{result.num_problems} converged")
    save(fig, "batch_success.png")

    fig, ax = plt.subplots(figsize=(6, 3.5))
    its = np.array([s.outer_iterations for s in result.solutions])
    bins = np.arange(0, its.max() + 2) - 0.5 if its.max() < 60 else 30
    ax.hist(
        [its[ok == 1], its[ok == 0]],
        bins=bins,
        stacked=True,
        label=["converged", "not converged"],
        color=["tab:green", "tab:red"],
    )
    ax.set_xlabel("outer iterations")
    ax.set_ylabel("problems")
    ax.legend(fontsize=8)
    ax.grid(alpha=0.3)
    save(fig, "batch_iterations.png")
