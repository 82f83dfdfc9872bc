"""Unit quaternions, scalar first (w, x, y, z), body to world.

All functions are written for one quaternion `q: (4,)`; batch them with `jax.vmap`.
"""

import jax.numpy as jnp


def multiply(p, q):
    """Hamilton product p ⊗ q. p, q: (4,) -> (4,)."""
    pw, pv = p[0], p[1:]
    qw, qv = q[0], q[1:]
    w = pw * qw - jnp.dot(pv, qv)
    v = pw * qv + qw * pv + jnp.cross(pv, qv)
    return jnp.concatenate([w[None], v])


def conjugate(q):
    """q⁻¹ for a unit quaternion. (4,) -> (4,)."""
    return q * jnp.array([1.0, -1.0, -1.0, -1.0], dtype=q.dtype)


def body_z_axis(q):
    """Third column of R(q/‖q‖): the body z axis in the world, for any nonzero q: (4,) -> (3,)."""
    w, x, y, z = q
    col = jnp.stack([2 * (x * z + w * y), 2 * (y * z - w * x), w * w - x * x - y * y + z * z])
    return col / jnp.dot(q, q)


def kinematics(q, omega):
    """q̇ = ½ q ⊗ [0; ω] with ω the body rate. q: (4,), omega: (3,) -> (4,)."""
    return 0.5 * multiply(q, jnp.concatenate([jnp.zeros((1,), q.dtype), omega]))


def attitude_error(q, q_ref):
    """Vector part of q_ref⁻¹ ⊗ q: (3,). Zero when q = q_ref; linear in q."""
    return multiply(conjugate(q_ref), q)[1:]
