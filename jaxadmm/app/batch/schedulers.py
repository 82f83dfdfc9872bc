"""The four ways a batch's problems are run on C lanes (`batch.scheduler`).

- "chunks": `jax.jit(jax.vmap(admm.solve))` per chunk of C problems; the batched
  `lax.while_loop` runs until every lane of the chunk (of the device's share of it, with
  several devices: `devices.per_device`) has stopped (each lane is frozen where it stopped),
  so every problem of a chunk costs as much as the slowest one on its device.
- "refill": the solve split into `admm.init` / `admm.step` / `admm.finish`
  (`lane_functions`). One compiled call advances every lane by `batch.refill_every` outer
  iterations (a lane whose problem stopped is left as it is); then the host reads the lanes'
  statuses, collects the solutions of the problems that stopped and places the next problems
  (initialised C at a time, ahead of need) into the freed lanes. A slow problem holds one lane,
  not the batch.
- "resident": the refill inside one compiled program (brax's auto-reset of finished
  environments): every problem is started at once (`admm.init` and the first outer
  iteration), then C lanes advance `batch.refill_every` outer iterations per pass of one
  `lax.while_loop`, and a lane whose problem stopped writes its solution into the output
  buffer and takes the next started problem, all on the device; the host is not in the loop.
  With several devices each one runs its own share of the problems on its own C/K lanes.
- "loop": no vmap; the single-problem `admm.solve` (the executable `jaxadmm.solve` compiles)
  called on every problem from `batch.threads` host threads at once; one device only.

Each scheduler takes a `Lanes` context (built by `solve_batch`), fills `lanes.out[i]` with
problem i's `admm.Solution` (NumPy) and `lanes.times[i]` with its solve time (loop: its own
call; chunks: its chunk's time over the chunk's problems; refill: each compiled call's time
over the problems in its lanes, summed over the calls it was in; resident: the call's time
over its problems), and returns the lane iterations it computed.
"""

from __future__ import annotations

import concurrent.futures
import functools
import time
from collections.abc import Callable
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
from jax import lax

from jaxadmm.app.batch.devices import lane, per_device, stack, to_host
from jaxadmm.core.status import Status
from jaxadmm.team import admm


class Lanes(NamedTuple):
    """What a scheduler works with: the shared problem structure and settings, the batch's
    sizes, and the host-side helpers of `solve_batch`."""

    team: Any  # the static `Team`, shared by every problem of the batch
    static: dict  # admm.solve's static options (`solve.admm_static`)
    settings: Any  # admm.Settings, shared by every lane
    num: int  # problems
    width: int  # C: lanes per compiled call, a multiple of num_devices
    num_devices: int  # K
    mesh: Any  # the lanes' mesh over the K devices (`devices.lane_mesh`), None for one
    refill_every: int  # "refill": outer iterations per compiled call
    threads: int  # "loop": host threads
    problem: Callable  # i -> host inputs (data, UL0, UA0) of problem i
    group: Callable  # problem indices -> device inputs, padded to C lanes
    put: Callable  # host pytree -> device pytree (sharded over the devices)
    call: Callable  # (jitted fn, *args) -> outputs; compiles on first use, times both
    clock: dict  # seconds of "build", "compile" and "solve", added to
    precision: Callable  # () -> the JAX precision context of the batch (`build.precision`)
    out: list  # out[i]: problem i's admm.Solution (NumPy), filled in
    times: list  # times[i]: problem i's solve time (seconds), filled in
    bar: Any  # a tqdm bar to update per problem, or None


def batched_solver(team, static: dict, mesh=None):
    """jit(vmap(admm.solve)) over (data, UL0, UA0), the settings shared; with a mesh, each
    device solves its own lanes (`devices.per_device`). One function per (team, static
    options, mesh), so a repeated batch of the same shapes reuses its compilation."""
    return _batched_solver(team, tuple(sorted(static.items())), mesh)


@functools.lru_cache(maxsize=16)
def _batched_solver(team, static: tuple, mesh):
    def one(data, UL0, UA0, settings):
        return admm.solve(team, data, UL0, UA0, settings, **dict(static))

    lanes = jax.vmap(one, in_axes=(0, 0, 0, None))
    return jax.jit(per_device(lanes, mesh, (True, True, True, False)))


def _lane_pieces(team, static: tuple):
    """The one-lane pieces of the lane schedulers: start(data, UL0, UA0, settings) ->
    admm.State after `admm.init` and the first outer iteration; advance(data, s, settings, n)
    -> the state after n more outer iterations (a stopped lane left as it is);
    finish(data, s) -> admm.Solution."""
    st = dict(static)
    init_kw = dict(
        max_outer_iterations=st["max_outer_iterations"],
        store_iterates=st["store_iterates"],
        presolve=st["presolve"],
        coordination=st["coordination"],
        anderson_memory=st.get("anderson_memory", 0),
        agent_start=st.get("agent_start", "rollout"),
    )
    step_kw = dict(
        order=st["order"],
        schedule=st["schedule"],
        inner_max_iterations=st["inner_max_iterations"],
        coordination=st["coordination"],
    )

    def start(data, UL0, UA0, settings):
        s = admm.init(team, data, UL0, UA0, settings, **init_kw)
        return admm.step(team, data, s, settings, **step_kw)

    def advance(data, s, settings, n):
        def body(_, s):
            new = admm.step(team, data, s, settings, **step_kw)
            go = admm.running(s)
            return jax.tree.map(lambda a, b: jnp.where(go, a, b), new, s)

        return lax.fori_loop(0, n, body, s)

    def finish(data, s):
        return admm.finish(team, data, s)

    return start, advance, finish


@functools.lru_cache(maxsize=16)
def lane_functions(team, static: tuple, mesh=None):
    """The compiled pieces of the refill scheduler, each vmapped over W lanes:
    start(data, UL0, UA0, settings) -> admm.State after `admm.init` and the first outer
    iteration (the one with the larger inner cap, done for a whole group at once);
    advance(data, states, settings, n) -> the states after n more outer iterations (a lane
    that stopped is left as it is); finish(data, states) -> admm.Solution;
    place(states, data, new_states, new_data, mask, src) -> lanes j with mask[j] take row
    src[j] of the new states and data."""
    start_one, advance_one, finish_one = _lane_pieces(team, static)

    def place(states, data, new_states, new_data, mask, src):
        def take(new, old):
            m = mask.reshape(mask.shape + (1,) * (old.ndim - 1))
            return jnp.where(m, new[src], old)

        return jax.tree.map(take, (new_states, new_data), (states, data))

    start = jax.vmap(start_one, in_axes=(0, 0, 0, None))
    advance = jax.vmap(advance_one, in_axes=(0, 0, None, None))
    finish = jax.vmap(finish_one)
    return dict(
        start=jax.jit(per_device(start, mesh, (True, True, True, False))),
        advance=jax.jit(per_device(advance, mesh, (True, True, False, False))),
        finish=jax.jit(per_device(finish, mesh, (True, True))),
        place=jax.jit(place),
    )


def run_chunks(lanes: Lanes) -> int:
    """Chunks of C problems, each one vmapped `admm.solve` run until its slowest lane stops.
    -> lane iterations computed (C per outer iteration of each chunk)."""
    C = lanes.width
    fn = batched_solver(lanes.team, lanes.static, lanes.mesh)
    work = 0
    for start in range(0, lanes.num, C):
        idx = list(range(start, min(start + C, lanes.num)))
        before = lanes.clock["solve"]
        out = to_host(lanes.call(fn, *lanes.group(idx), lanes.settings))
        for j, i in enumerate(idx):
            lanes.out[i] = lane(out, j)
            lanes.times[i] = (lanes.clock["solve"] - before) / len(idx)
        work += C * int(np.max(out.outer_iterations))
        if lanes.bar is not None:
            lanes.bar.update(len(idx))
    return work


def run_loop(lanes: Lanes) -> int:
    """The single-problem `admm.solve` (the executable `jaxadmm.solve` compiles), called on
    each problem from `lanes.threads` host threads at once: nothing waits for another problem.
    Solve time is the wall time of the calls. -> outer iterations computed."""
    clock, settings, bar = lanes.clock, lanes.settings, lanes.bar
    t0 = time.perf_counter()
    inputs = [lanes.put(lanes.problem(i)) for i in range(lanes.num)]
    clock["build"] += time.perf_counter() - t0
    t0 = time.perf_counter()
    fn = admm.solve.lower(lanes.team, *inputs[0], settings, **lanes.static).compile()
    clock["compile"] += time.perf_counter() - t0

    def one(i):
        with lanes.precision():  # JAX's precision setting is per thread
            t = time.perf_counter()
            out = jax.tree.map(np.asarray, jax.block_until_ready(fn(*inputs[i], settings)))
            lanes.times[i] = time.perf_counter() - t
        if bar is not None:
            bar.update(1)
        return out

    t0 = time.perf_counter()
    with concurrent.futures.ThreadPoolExecutor(max_workers=lanes.threads) as pool:
        lanes.out[:] = list(pool.map(one, range(lanes.num)))
    clock["solve"] += time.perf_counter() - t0
    return sum(int(s.outer_iterations) for s in lanes.out)


def run_refill(lanes: Lanes) -> int:
    """C lanes; every `refill_every` outer iterations the lanes whose problem stopped hand in
    their solution and take the next problems, started C at a time ahead of need (`init` and
    the first outer iteration, whose inner cap is larger, done for the whole group at once).
    Once no problem waits and at most an eighth of the lanes are busy, the busy lanes move to
    C/8 lanes (a multiple of the K devices; one more compiled width), so a slow last problem
    does not keep every lane computing. -> lane iterations computed."""
    C, K, call, settings = lanes.width, lanes.num_devices, lanes.call, lanes.settings
    fns = lane_functions(lanes.team, tuple(sorted(lanes.static.items())), lanes.mesh)
    n = np.int32(lanes.refill_every)
    cap = lanes.static["max_outer_iterations"]
    pending = list(range(lanes.num))
    work = 0

    def timed(fn, *args):
        """call(fn, *args) and its solve time."""
        before = lanes.clock["solve"]
        out = call(fn, *args)
        return out, lanes.clock["solve"] - before

    def charge(problems, seconds):
        for i in problems:
            lanes.times[i] = (lanes.times[i] or 0.0) + seconds / len(problems)

    def next_group():
        nonlocal work
        idx = pending[:C]
        del pending[:C]
        data, UL, UA = lanes.group(idx)
        work += C
        started, seconds = timed(fns["start"], data, UL, UA, settings)
        charge(idx, seconds)
        return started, data, idx

    states, data, idx = next_group()
    held = np.full(C, -1)  # problem index of each lane, -1: idle
    held[: len(idx)] = idx
    buffer = None  # (states, data, problems, next row) started ahead

    def waiting():  # problems not yet in a lane
        return bool(pending) or (buffer is not None and buffer[3] < len(buffer[2]))

    while True:
        status, outer = to_host((states.status, states.outer))
        stopped = (held >= 0) & ((status != Status.RUNNING) | (outer >= cap))
        if stopped.any():
            out = to_host(call(fns["finish"], data, states))
            for j in np.flatnonzero(stopped):
                lanes.out[held[j]] = lane(out, j)
            held[stopped] = -1
            if lanes.bar is not None:
                lanes.bar.update(int(stopped.sum()))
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
            states, data = lanes.put(lane(to_host((states, data)), keep))
            held = np.concatenate([held[busy], np.full(narrower - len(busy), -1)])
        states, seconds = timed(fns["advance"], data, states, settings, n)
        charge(held[held >= 0].tolist(), seconds)
        work += len(held) * int(n)


class _Resident(NamedTuple):
    """The carry of `resident_solver`'s loop: states, data: the C lanes' (leading C); held:
    (C,) int32 the problem in each lane, -1 idle; next: () the next problem to place; out: the
    admm.Solution buffer of all P problems; passes: () loop passes so far."""

    states: Any
    data: Any
    held: jax.Array
    next: jax.Array
    out: Any
    passes: jax.Array


@functools.lru_cache(maxsize=16)
def resident_solver(team, static: tuple, mesh, width: int):
    """jit: (data, UL0, UA0 of P problems, settings, n) -> (admm.Solution of the P problems,
    loop passes ()): the refill of `run_refill` inside one compiled program over `width` lanes
    (per device with a mesh: each device its share of the problems on width/K lanes, its own
    loop). Every problem is started first (vmapped over P); each pass advances the lanes n
    outer iterations, writes the solutions of the lanes that stopped into the output buffer
    and places the next started problems in the freed lanes."""
    start_one, advance_one, finish_one = _lane_pieces(team, static)
    K = 1 if mesh is None else mesh.devices.size

    def run(data, UL0, UA0, settings, n):
        P = UL0.shape[0]
        C = min(width // K, P)
        started = jax.vmap(start_one, in_axes=(0, 0, 0, None))(data, UL0, UA0, settings)
        finish = jax.vmap(finish_one)
        first = lambda tree: jax.tree.map(lambda a: a[:C], tree)

        def pick(take, rows, new, old):
            def leaf(a, b):
                m = take.reshape(take.shape + (1,) * (b.ndim - 1))
                return jnp.where(m, a[rows], b)

            return jax.tree.map(leaf, new, old)

        def body(c: _Resident) -> _Resident:
            states = jax.vmap(advance_one, in_axes=(0, 0, None, None))(
                c.data, c.states, settings, n
            )
            stopped = (c.held >= 0) & ~jax.vmap(admm.running)(states)
            done = finish(c.data, states)
            dest = jnp.where(stopped, c.held, P)  # P: past the buffer, dropped
            out = jax.tree.map(lambda o, s: o.at[dest].set(s, mode="drop"), c.out, done)
            free = stopped | (c.held < 0)
            src = c.next + jnp.cumsum(free, dtype=jnp.int32) - 1
            take = free & (src < P)
            rows = jnp.minimum(src, P - 1)
            states = pick(take, rows, started, states)
            lane_data = pick(take, rows, data, c.data)
            held = jnp.where(take, src, jnp.where(stopped, -1, c.held))
            nxt = c.next + jnp.sum(take, dtype=jnp.int32)
            return _Resident(states, lane_data, held, nxt, out, c.passes + 1)

        init = _Resident(
            first(started),
            first(data),
            jnp.arange(C, dtype=jnp.int32),
            jnp.int32(C),
            finish(data, started),
            jnp.int32(0),
        )
        c = lax.while_loop(lambda c: jnp.any(c.held >= 0), body, init)
        return c.out, c.passes[None]

    sharded = per_device(run, mesh, (True, True, True, False, False))
    return jax.jit(sharded)


def run_resident(lanes: Lanes) -> int:
    """All problems through C lanes in one compiled call (`resident_solver`), the problems
    padded to a multiple of the K devices. -> lane iterations computed (every problem's first
    outer iteration, then C·refill_every per pass of the slowest device's loop)."""
    K = lanes.num_devices
    total = -(-lanes.num // K) * K
    idx = list(range(lanes.num)) + [lanes.num - 1] * (total - lanes.num)
    t0 = time.perf_counter()
    data, UL, UA = lanes.put(stack([lanes.problem(i) for i in idx]))
    lanes.clock["build"] += time.perf_counter() - t0
    fn = resident_solver(
        lanes.team, tuple(sorted(lanes.static.items())), lanes.mesh, min(lanes.width, total)
    )
    before = lanes.clock["solve"]
    out, passes = to_host(
        lanes.call(fn, data, UL, UA, lanes.settings, np.int32(lanes.refill_every))
    )
    seconds = lanes.clock["solve"] - before
    for i in range(lanes.num):
        lanes.out[i] = lane(out, i)
        lanes.times[i] = seconds / lanes.num
    if lanes.bar is not None:
        lanes.bar.update(lanes.num)
    C = min(lanes.width, total)
    return total + C * lanes.refill_every * int(np.max(passes))


SCHEDULERS = {
    "chunks": run_chunks,
    "refill": run_refill,
    "resident": run_resident,
    "loop": run_loop,
}
