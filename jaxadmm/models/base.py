"""The interface every body model implements.

A body is a static, hashable description (a frozen dataclass, usable as a `jit` static
argument) plus a parameter pytree of arrays (mass, inertia, gravity, ...), so that bodies with
different physical parameters batch together under `vmap` without recompiling.

Each body's control is `u = [actuation (n_act); cable input (n_cable)]`. The cable input is
turned into an external force `f_ext: (d,)` at the start of each time step (zero-order hold):

- force model: the cable input *is* the force vector (per cable),
- tension model: the cable input is a tension γ and the force acts along the cable, whose
  direction comes from the other end's position `w` (exogenous for this body).
"""

from __future__ import annotations

import dataclasses

import jax.numpy as jnp

CABLE_MODELS = ("force", "tension")


@dataclasses.dataclass(frozen=True)
class Body:
    """Static structure shared by all body models.

    Attributes:
      dim: spatial dimension d (2 or 3); in 2-D "up" is the second axis.
      num_cables: cables attached to this body (1 for an agent, b for the load).
      cable_model: "force" or "tension".
    """

    dim: int
    num_cables: int = 1
    cable_model: str = "force"

    def __post_init__(self):
        if self.cable_model not in CABLE_MODELS:
            raise ValueError(f"cable_model must be one of {CABLE_MODELS}, got {self.cable_model!r}")

    # --- sizes -----------------------------------------------------------------------------
    @property
    def nx(self) -> int:
        """State width."""
        raise NotImplementedError

    @property
    def n_act(self) -> int:
        """Actuation width (the control entries before the cable input)."""
        raise NotImplementedError

    @property
    def velocity_start(self) -> int:
        """Index of the first velocity-like state (the linear velocity, then any rates)."""
        raise NotImplementedError

    @property
    def n_cable(self) -> int:
        """Width of the cable part of the control."""
        per_cable = self.dim if self.cable_model == "force" else 1
        return per_cable * self.num_cables

    @property
    def nu(self) -> int:
        return self.n_act + self.n_cable

    @property
    def nw(self) -> int:
        """Width of the exogenous input: other cable ends' positions (tension model only)."""
        return self.dim * self.num_cables if self.cable_model == "tension" else 0

    # --- to be provided by each model --------------------------------------------------------
    def position(self, x):
        """World position r: (d,) of state x: (nx,)."""
        return x[: self.dim]

    def velocity_mask(self):
        """Boolean (nx,): the velocity-like states semi-implicit Euler updates first."""
        raise NotImplementedError

    def derivative(self, params, x, u_act, f_ext):
        """ẋ = f(x, u_act, f_ext). x: (nx,), u_act: (n_act,), f_ext: (d,) -> (nx,)."""
        raise NotImplementedError

    def normalize(self, x):
        """Project x back onto the state manifold (renormalise a quaternion)."""
        return x

    # --- shared ------------------------------------------------------------------------------
    def cable_force(self, params, x, u, w):
        """Total cable force on this body f_ext: (d,).

        u: (nu,) control (its last n_cable entries are the cable input).
        w: (nw,) positions of the other cable ends (tension model), unused by the force model.
        params.cable_mask: (num_cables,) 1 for a cable that acts, 0 for one ignored.
        """
        d = self.dim
        cable = u[self.n_act :]
        mask = params.cable_mask
        if self.cable_model == "force":
            forces = cable.reshape(self.num_cables, d)
        else:
            ends = w.reshape(self.num_cables, d)
            delta = ends - self.position(x)[None, :]
            direction = delta / jnp.linalg.norm(delta, axis=-1, keepdims=True)
            forces = cable[:, None] * direction
        return jnp.sum(mask[:, None] * forces, axis=0)

    def continuous(self, params, x, u, w):
        """Continuous dynamics with the cable force evaluated at (x, u, w). -> (nx,)."""
        return self.derivative(params, x, u[: self.n_act], self.cable_force(params, x, u, w))
