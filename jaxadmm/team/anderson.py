"""Anderson acceleration (type II) of a fixed-point iteration x ↦ f(x), with a memory of m.

With the latest points x_j and their images f_j = f(x_j), j = k−m..k (newest last), residuals
g_j = f_j − x_j and differences Δg_j = g_{j+1} − g_j, Δf_j = f_{j+1} − f_j, the extrapolated
point is

    y = f_k − Σ_j γ_j Δf_j,   γ = argmin_γ ‖g_k − Σ_j γ_j Δg_j‖₂

(Walker and Ni 2011), solved here from the normal equations with a small Tikhonov term
(`REGULARIZATION` relative to their largest diagonal entry). Rows not yet filled take γ_j = 0;
with fewer than two points y = f_k. Only the arithmetic lives here; the caller decides when
to extrapolate and when to reject a point (`admm.py`'s safeguard).
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp

# the Tikhonov term of the normal equations relative to their largest diagonal entry: keeps
# γ bounded when the residual differences are (nearly) dependent
REGULARIZATION = 1e-10


class Memory(NamedTuple):
    """X: (m+1, n) the latest points, F: (m+1, n) their images (newest in the last row, rows
    before the filled ones zero), count: () int32 rows filled (≤ m+1)."""

    X: jax.Array
    F: jax.Array
    count: jax.Array


def init(memory: int, n: int, dtype) -> Memory:
    """An empty memory of `memory` (m ≥ 1, static) differences for points of n entries."""
    zeros = jnp.zeros((memory + 1, n), dtype)
    return Memory(zeros, zeros, jnp.int32(0))


def push(mem: Memory, x, fx) -> Memory:
    """The memory with the point x: (n,) and its image fx: (n,) appended (the oldest dropped
    when full)."""
    X = jnp.concatenate([mem.X[1:], x[None]])
    F = jnp.concatenate([mem.F[1:], fx[None]])
    return Memory(X, F, jnp.minimum(mem.count + 1, mem.X.shape[0]))


def clear(mem: Memory) -> Memory:
    """The memory emptied (same shapes)."""
    return Memory(jnp.zeros_like(mem.X), jnp.zeros_like(mem.F), jnp.int32(0))


def extrapolate(mem: Memory):
    """The extrapolated point y: (n,) of the module docstring from the filled rows (the
    newest image f_k when fewer than two are filled)."""
    G = mem.F - mem.X
    dG, dF = jnp.diff(G, axis=0), jnp.diff(mem.F, axis=0)  # (m, n)
    m = dG.shape[0]
    valid = jnp.arange(m) >= m - (mem.count - 1)  # the last count−1 differences
    dG = jnp.where(valid[:, None], dG, 0.0)
    dF = jnp.where(valid[:, None], dF, 0.0)
    A = dG @ dG.T
    eps = REGULARIZATION * jnp.max(jnp.diag(A)) + jnp.finfo(A.dtype).tiny
    A = A + jnp.diag(jnp.where(valid, eps, 1.0))
    gamma = jnp.linalg.solve(A, dG @ G[-1])
    return mem.F[-1] - dF.T @ gamma
