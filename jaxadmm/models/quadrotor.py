"""Quadrotor: 13 states, 4 rotor thrusts plus a cable input.

State x = [r (3, world), q (4, unit, scalar first, body to world), v (3, world), ω (3, body)].
Body force F = [0, 0, Σu]; torque τ = [L(u2 − u4), L(u3 − u1), km(u1 − u2 + u3 − u4)];
ṙ = v, q̇ = ½ q ⊗ [0; ω], v̇ = g + (R(q) F + f_cable)/m, ω̇ = J⁻¹(τ − ω × Jω).
Inside a Runge-Kutta step q need not be unit: R is always the rotation of q/‖q‖ (the thrust
direction R(q)e₃ is computed from the homogeneous form divided by ‖q‖²), while q̇ stays linear
in q; the step renormalises q at its end.
"""

from __future__ import annotations

import dataclasses
from typing import NamedTuple

import jax
import jax.numpy as jnp

from jaxadmm.core import quaternion
from jaxadmm.core.arrays import host_array
from jaxadmm.models.base import Body


class QuadrotorParams(NamedTuple):
    """Physical parameters (array leaves, batchable).

    mass: (), inertia: (3,) diagonal of J, arm_length: (), km: () yaw torque per thrust,
    gravity: (3,), cable_mask: (1,).
    """

    mass: jax.Array
    inertia: jax.Array
    arm_length: jax.Array
    km: jax.Array
    gravity: jax.Array
    cable_mask: jax.Array


def quadrotor_params(
    mass=0.5,
    inertia=(0.0023, 0.0023, 0.004),
    arm_length=0.175,
    km=0.0245,
    gravity=(0.0, 0.0, -9.81),
    dtype=None,
) -> QuadrotorParams:
    """The R19 quadrotor by default (mass 0.5 kg)."""
    a = lambda v: host_array(v, dtype)
    return QuadrotorParams(a(mass), a(inertia), a(arm_length), a(km), a(gravity), a([1.0]))


@dataclasses.dataclass(frozen=True)
class Quadrotor(Body):
    """Quadrotor body; dim is always 3."""

    dim: int = 3

    @property
    def nx(self) -> int:
        return 13

    @property
    def n_act(self) -> int:
        return 4

    @property
    def velocity_start(self) -> int:
        return 7  # after r (3) and q (4)

    def velocity_mask(self):
        return jnp.arange(self.nx) >= self.velocity_start

    def derivative(self, params, x, u_act, f_ext):
        q, v, omega = x[3:7], x[7:10], x[10:13]
        u1, u2, u3, u4 = u_act
        L, km = params.arm_length, params.km
        torque = jnp.stack([L * (u2 - u4), L * (u3 - u1), km * (u1 - u2 + u3 - u4)])
        J = params.inertia
        thrust = (u1 + u2 + u3 + u4) * quaternion.body_z_axis(q)
        vdot = params.gravity + (thrust + f_ext) / params.mass
        omegadot = (torque - jnp.cross(omega, J * omega)) / J
        return jnp.concatenate([v, quaternion.kinematics(q, omega), vdot, omegadot])

    def normalize(self, x):
        q = x[3:7]
        return x.at[3:7].set(q / jnp.linalg.norm(q))
