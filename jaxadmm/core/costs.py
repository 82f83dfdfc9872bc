"""Quadratic costs in least-squares form.

A body's cost over a trajectory X: (N, nx), U: (N-1, nu) is

    J = Σ_{k=0}^{N-2} dt·[½ e_kᵀ Q e_k + ½ (u_k − ū_k)ᵀ R (u_k − ū_k)] + ½ e_Nᵀ Q_f e_N,

with e_k the state error against the reference x̄_k: x_k − x̄_k, or, with the attitude-error
option, the quaternion block replaced by the vector part of q̄⁻¹ ⊗ q (so e has nx − 1 entries).
It is stored as matrix square roots (SᵀS = Q) so the cost is ½‖r‖² of a residual r that is
linear in (x, u): its Gauss-Newton Hessian JᵀJ is exact for these costs, and constraint
penalties (see `constraints.py`) add residuals of the same form.

Optional waypoint terms (RAL20's mid-horizon "fan"): ½ w_k ‖x_k[:p] − x̂_k‖² at every knot k
(not scaled by dt; w_k = 0 at knots without a waypoint), p the waypoint width (a position).
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from jaxadmm.core import quaternion
from jaxadmm.core.arrays import host_array


class QuadraticCost(NamedTuple):
    """Q_sqrt: (ne, ne), R_sqrt: (nu, nu), Qf_sqrt: (ne, ne), x_ref: (N, nx), u_ref: (N-1, nu);
    waypoint: (N, p) and waypoint_sqrt_weight: (N,) √w_k, or None (no waypoint terms)."""

    Q_sqrt: jax.Array
    R_sqrt: jax.Array
    Qf_sqrt: jax.Array
    x_ref: jax.Array
    u_ref: jax.Array
    waypoint: jax.Array | None = None
    waypoint_sqrt_weight: jax.Array | None = None


def weight_matrix(w, n: int, dtype=None):
    """A weight given as a scalar (× identity), a diagonal (n,) or a full matrix (n, n).
    -> (n, n) NumPy array (problem data is built on the host, without dispatching XLA ops)."""
    w = np.asarray(w, dtype=None if dtype is None else np.dtype(dtype))
    if w.ndim == 0:
        return w * np.eye(n, dtype=w.dtype)
    if w.ndim == 1:
        if w.shape[0] != n:
            raise ValueError(f"weight diagonal has {w.shape[0]} entries, expected {n}")
        return np.diag(w)
    if w.shape != (n, n):
        raise ValueError(f"weight matrix has shape {w.shape}, expected {(n, n)}")
    return w


def matrix_sqrt(W):
    """S with SᵀS = W for a symmetric positive semidefinite W: (n, n) (NumPy)."""
    W = np.asarray(W)
    with np.errstate(over="ignore", invalid="ignore"):  # a non-finite weight stays non-finite
        lam, V = np.linalg.eigh(0.5 * (W + W.T))
    return (np.sqrt(np.clip(lam, 0.0, None))[:, None] * V.T).astype(W.dtype)


def error_dim(nx: int, quaternion_start: int | None) -> int:
    """Width of the state error e."""
    return nx - 1 if quaternion_start is not None else nx


def quadratic_cost(
    Q,
    R,
    Qf,
    x_ref,
    u_ref,
    quaternion_start: int | None = None,
    dtype=None,
    waypoint=None,
    waypoint_weight=None,
):
    """Build a QuadraticCost; Q, R, Qf as in `weight_matrix`, x_ref: (N, nx), u_ref: (N-1, nu).

    quaternion_start: index of the quaternion in x for the attitude-error option, else None
    (then the quaternion, if any, is compared component-wise like any other state).
    waypoint: (N, p), waypoint_weight: (N,) w_k ≥ 0, both or neither.
    """
    x_ref = host_array(x_ref, dtype)
    u_ref = host_array(u_ref, dtype)
    ne = error_dim(x_ref.shape[-1], quaternion_start)
    nu = u_ref.shape[-1]
    sqrt = lambda W, n: host_array(matrix_sqrt(weight_matrix(W, n, x_ref.dtype)), x_ref.dtype)
    return QuadraticCost(
        Q_sqrt=sqrt(Q, ne),
        R_sqrt=sqrt(R, nu),
        Qf_sqrt=sqrt(Qf, ne),
        x_ref=x_ref,
        u_ref=u_ref,
        waypoint=None if waypoint is None else host_array(waypoint, x_ref.dtype),
        waypoint_sqrt_weight=None
        if waypoint is None
        else host_array(
            np.sqrt(np.asarray(waypoint_weight, dtype=np.dtype(x_ref.dtype))), x_ref.dtype
        ),
    )


def state_error(x, x_ref, quaternion_start: int | None = None):
    """e(x) = x − x̄, or with the attitude error the quaternion block → vec(q̄⁻¹ ⊗ q). -> (ne,)."""
    if quaternion_start is None:
        return x - x_ref
    i = quaternion_start
    att = quaternion.attitude_error(x[i : i + 4], x_ref[i : i + 4])
    return jnp.concatenate([x[:i] - x_ref[:i], att, x[i + 4 :] - x_ref[i + 4 :]])


def stage_residual(cost: QuadraticCost, k, x, u, dt, quaternion_start: int | None = None):
    """r_k with ½‖r_k‖² = dt·[½ eᵀQe + ½ ΔuᵀRΔu]. -> (ne + nu,)."""
    e = state_error(x, cost.x_ref[k], quaternion_start)
    s = jnp.sqrt(dt)
    return jnp.concatenate(
        [
            s * (cost.Q_sqrt @ e),
            s * (cost.R_sqrt @ (u - cost.u_ref[k])),
            waypoint_residual(cost, k, x),
        ]
    )


def waypoint_residual(cost: QuadraticCost, k, x):
    """√w_k (x[:p] − x̂_k), or (0,) without waypoints."""
    if cost.waypoint is None:
        return jnp.zeros((0,), x.dtype)
    p = cost.waypoint.shape[-1]
    return cost.waypoint_sqrt_weight[k] * (x[:p] - cost.waypoint[k])


def terminal_residual(cost: QuadraticCost, x, quaternion_start: int | None = None):
    """r_N with ½‖r_N‖² = ½ e_Nᵀ Q_f e_N (+ a waypoint term at the last knot). -> (ne,)."""
    e = cost.Qf_sqrt @ state_error(x, cost.x_ref[-1], quaternion_start)
    return jnp.concatenate([e, waypoint_residual(cost, -1, x)])


def trajectory_cost(cost: QuadraticCost, X, U, dt, quaternion_start: int | None = None):
    """J of X: (N, nx), U: (N-1, nu) -> ()."""
    k = jnp.arange(U.shape[0])
    r = jax.vmap(lambda k, x, u: stage_residual(cost, k, x, u, dt, quaternion_start))(k, X[:-1], U)
    rN = terminal_residual(cost, X[-1], quaternion_start)
    return 0.5 * jnp.sum(r**2) + 0.5 * jnp.sum(rN**2)
