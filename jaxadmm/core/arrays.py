"""Problem data made on the host: NumPy arrays handed to JAX as they are.

Building a problem's arrays with `jax.numpy` runs every operation eagerly on the device, and
XLA compiles each distinct one (even `jnp.asarray` of a NumPy array) on first use; doing the
arithmetic in NumPy and transferring the result with `jax.device_put` (`host_array`) costs no
compilation, which keeps a CLI run's start-up short.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np


def host_array(value, dtype=None):
    """`jnp.asarray(value, dtype)` by way of NumPy (a transfer, no XLA computation). dtype
    None: JAX's default for value."""
    if dtype is None:
        return jnp.asarray(value)
    return jax.device_put(np.asarray(value, dtype=np.dtype(dtype)))


def host_stack(arrays, dtype=None):
    """`jnp.stack(arrays)` by way of NumPy (dtype None: the arrays' own)."""
    stacked = np.stack([np.asarray(a) for a in arrays])
    return host_array(stacked, stacked.dtype if dtype is None else dtype)
