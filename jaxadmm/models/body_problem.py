"""One body's trajectory problem: its discrete dynamics and quadratic cost.

`BodyProblem` (static) + `BodyData` (arrays) implement the problem protocol of
`jaxadmm.core.ilqr`. Agents and the load of a team are BodyProblems whose residuals are
extended with coupling-constraint penalties (`jaxadmm.team.subproblems`).
"""

from __future__ import annotations

import dataclasses
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp

from jaxadmm.core import costs, integrators
from jaxadmm.models import Body, Quadrotor


class BodyData(NamedTuple):
    """params: the body's physical parameters, cost: `costs.QuadraticCost`, dt: (),
    W: (N-1, nw) exogenous inputs (other cable ends' positions in the tension model)."""

    params: Any
    cost: costs.QuadraticCost
    dt: jax.Array
    W: jax.Array


@dataclasses.dataclass(frozen=True)
class BodyProblem:
    """body: the model; integrator: name; attitude_error: quaternion error in the cost."""

    body: Body
    integrator: str = "rk3"
    attitude_error: bool = False

    @property
    def quaternion_start(self):
        return 3 if (self.attitude_error and isinstance(self.body, Quadrotor)) else None

    def dynamics(self, data: BodyData, k, x, u):
        return integrators.discrete_step(
            self.body, self.integrator, data.params, x, u, data.W[k], data.dt
        )

    def stage_residual(self, data: BodyData, k, x, u):
        return costs.stage_residual(data.cost, k, x, u, data.dt, self.quaternion_start)

    def terminal_residual(self, data: BodyData, x):
        return costs.terminal_residual(data.cost, x, self.quaternion_start)

    def cost(self, data: BodyData, X, U):
        """The body's own cost J of X: (N, nx), U: (N-1, nu)."""
        return costs.trajectory_cost(data.cost, X, U, data.dt, self.quaternion_start)


def body_data(problem: BodyProblem, params, cost, dt, N: int, W=None) -> BodyData:
    """BodyData with zero exogenous inputs unless W: (N-1, nw) is given."""
    dtype = cost.x_ref.dtype
    if W is None:
        W = jnp.zeros((N - 1, problem.body.nw), dtype)
    return BodyData(params, cost, jnp.asarray(dt, dtype), jnp.asarray(W, dtype))
