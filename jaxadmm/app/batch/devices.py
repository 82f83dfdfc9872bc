"""Devices of a batch: which devices, how many lanes, and moving the lanes' arrays between
the host and the devices.

With K devices the lane count is rounded up to a multiple of K and the problem axis of every
input is sharded over a 1-D `Mesh(devices, ("problems",))` with
`NamedSharding(mesh, PartitionSpec("problems"))`; the settings are replicated. The solves run
per device (`per_device`, `jax.shard_map`): each device iterates its own lanes until they
stop, with no collective in the loop. Over several
hosts (after `jax.distributed.initialize`) the inputs are built with
`jax.make_array_from_callback` and the outputs gathered with
`multihost_utils.process_allgather`.
"""

from __future__ import annotations

import jax
import numpy as np

from jaxadmm.app.config import ConfigError

MESH_AXIS = "problems"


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


def pick_scheduler(scheduler: str, devices: list) -> str:
    """The scheduler that "auto" stands for on these devices: "loop" (single solves from
    host threads; no problem waits for another) on one CPU device of one process, where the
    lanes of a vmapped solve share the same cores and wait for the slowest lane; "chunks"
    (one vmapped program per chunk of lanes) on an accelerator or over several devices or
    processes. Any other name is returned as it is."""
    if scheduler != "auto":
        return scheduler
    one_cpu = len(devices) == 1 and devices[0].platform == "cpu" and jax.process_count() == 1
    return "loop" if one_cpu else "chunks"


def chunk_shape(num: int, chunk_size: int, num_devices: int) -> int:
    """Problems per compiled call: min(chunk_size, num) rounded up to a multiple of K."""
    c = min(int(chunk_size), int(num))
    return -(-c // num_devices) * num_devices


def stack(trees):
    """Host pytrees -> one host pytree with a new leading (problem) axis."""
    return jax.tree.map(lambda *a: np.stack([np.asarray(x) for x in a]), *trees)


def lane_mesh(devices):
    """The 1-D mesh ("problems",) over several devices (of one or several processes), or None
    for one device of one process."""
    if len(devices) == 1 and jax.process_count() == 1:
        return None
    return jax.sharding.Mesh(np.array(devices), (MESH_AXIS,))


def per_device(fn, mesh, sharded: tuple):
    """fn (a function over lanes, vmapped) run by each device on its own share of the lanes
    (`jax.shard_map`): nothing inside is a collective, so a device's loops stop when its own
    lanes stop, not when every device's do. sharded: per positional argument, whether it
    carries the problem axis (else it is replicated). mesh None: fn itself."""
    if mesh is None:
        return fn
    P = jax.sharding.PartitionSpec
    specs = tuple(P(MESH_AXIS) if s else P() for s in sharded)
    return jax.shard_map(fn, mesh=mesh, in_specs=specs, out_specs=P(MESH_AXIS), check_vma=False)


def placer(devices):
    """host pytree -> device pytree, the problem axis sharded over several devices (the
    settings stay Python numbers, as in `solve.solve`: replicated, weakly typed)."""
    mesh = lane_mesh(devices)
    if mesh is None:
        return lambda tree: jax.device_put(tree, devices[0])
    split = jax.sharding.NamedSharding(mesh, jax.sharding.PartitionSpec(MESH_AXIS))

    def leaf(a):
        a = np.asarray(a)
        return jax.make_array_from_callback(a.shape, split, lambda idx: a[idx])

    return lambda tree: jax.tree.map(leaf, tree)


def to_host(tree):
    """Device pytree -> NumPy pytree (gathered from every host when there are several)."""
    if jax.process_count() > 1:
        from jax.experimental import multihost_utils

        return multihost_utils.process_allgather(tree, tiled=True)
    return jax.tree.map(np.asarray, tree)


def lane(tree, j):
    """Row j (or the rows of index array j) of every leaf of tree."""
    return jax.tree.map(lambda a: a[j], tree)
