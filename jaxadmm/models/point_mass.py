"""Point masses: the double-integrator agent and the cable-suspended load.

State x = [p (d); ṗ (d)], p̈ = (u_act + f_cable)/m + g. The double integrator has d actuation
inputs and one cable; the load has no actuation and one cable per agent (b cables).
In 2-D, gravity acts along the second axis.
"""

from __future__ import annotations

import dataclasses
from typing import NamedTuple

import jax
import jax.numpy as jnp

from jaxadmm.core.arrays import host_array
from jaxadmm.models.base import Body


class PointMassParams(NamedTuple):
    """mass: (), gravity: (d,), cable_mask: (num_cables,) 1 = the cable's force acts."""

    mass: jax.Array
    gravity: jax.Array
    cable_mask: jax.Array


def default_gravity(dim: int, g: float = 9.81):
    """[0, -g] in 2-D, [0, 0, -g] in 3-D."""
    return tuple([0.0] * (dim - 1) + [-g])


def point_mass_params(
    dim: int, mass=1.0, num_cables: int = 1, gravity=None, cable_mask=None, dtype=None
) -> PointMassParams:
    gravity = default_gravity(dim) if gravity is None else gravity
    cable_mask = [1.0] * num_cables if cable_mask is None else cable_mask
    a = lambda v: host_array(v, dtype)
    return PointMassParams(a(mass), a(gravity), a(cable_mask))


@dataclasses.dataclass(frozen=True)
class PointMass(Body):
    """A point mass with `actuated` inputs (d for a double integrator, none for the load)."""

    actuated: bool = True

    @property
    def nx(self) -> int:
        return 2 * self.dim

    @property
    def n_act(self) -> int:
        return self.dim if self.actuated else 0

    @property
    def velocity_start(self) -> int:
        return self.dim

    def velocity_mask(self):
        return jnp.arange(2 * self.dim) >= self.velocity_start

    def derivative(self, params, x, u_act, f_ext):
        d = self.dim
        force = f_ext + (u_act if self.actuated else 0.0)
        return jnp.concatenate([x[d:], params.gravity + force / params.mass])


def double_integrator(dim: int, cable_model: str = "force") -> PointMass:
    """Agent: d actuation forces plus one cable."""
    return PointMass(dim=dim, num_cables=1, cable_model=cable_model, actuated=True)


def load(dim: int, num_cables: int, cable_model: str = "force") -> PointMass:
    """Point-mass load hanging from `num_cables` cables, no actuation."""
    return PointMass(dim=dim, num_cables=num_cables, cable_model=cable_model, actuated=False)
