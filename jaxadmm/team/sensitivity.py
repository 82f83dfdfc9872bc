"""Sensitivity coordination of ADMM for the tension model without position copies.

In the tension model the load's dynamics take the agents' positions w_i,k as inputs. The ADMM
subproblems hold them fixed, so plain ADMM seeks a Nash point: no agent accounts for how its
motion changes the load's dynamics. Here agent i adds the missing first-order term and a
proximal term to its objective,

    g_iᵀ r_i + ½ s ‖r_i − r̄_i‖²,    g_i,k = ∂J_L / ∂w_i,k   (g: (b, N, d)),

where J_L is the load's augmented-Lagrangian objective (its cost and the AL terms of its rows)
along the rollout of its new controls with w as inputs (its rows keep the agents' previous
trajectories), r_i: (N, d) agent i's positions and r̄_i its previous ones. The load adds the
proximal term ½ s ‖r_L − r̄_L‖² only. Both enter iLQR as one more residual √s (r − r̄ + g/s)
per knot (`LinearProx`). The weight follows the largest penalty, s = s₀ μ_max / μ₀; the
linear term starts after `Settings.sensitivity_start` outer iterations, the proximal term
from the first. At a fixed point r = r̄ the proximal term vanishes and the agents'
stationarity includes the load's sensitivity.

Fallback (`admm.Guard`): the first-order term carries no curvature of the load's response, so
on some teams the iteration diverges once it starts. When, from the start on, the max
violation exceeds `Settings.sensitivity_fallback` times its lowest value so far, ADMM returns
to the iterate it had at the start and goes on without the coordination (plain ADMM, its own
penalty growth); the Solution records the outer iteration at which it did.
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp

from jaxadmm.core import ilqr, integrators
from jaxadmm.team import model as tm
from jaxadmm.team.subproblems import AgentSubproblem, LoadData, LoadSubproblem

COORDINATIONS = ("none", "sensitivity")


def check(team: tm.Team, coordination: str, order: str) -> None:
    """Raise ValueError unless `coordination` applies to this team and ADMM order."""
    if coordination not in COORDINATIONS:
        raise ValueError(f"coordination: must be one of {COORDINATIONS}; got {coordination!r}")
    if coordination == "sensitivity" and (
        team.cable_model != "tension" or team.position_copies or order != "load_first"
    ):
        raise ValueError(
            "coordination 'sensitivity' needs the tension model without position copies and "
            "the load-first order"
        )


def proximal_weight(s0, mu_max, penalty_initial):
    """s = s₀ μ_max / μ₀. -> ()."""
    return s0 * mu_max / penalty_initial


class LinearProx:
    """Mixin over a subproblem whose data is (its own data, G: (N, d) the linear term,
    R: (N, d) the previous positions, s: () the weight): the stage and terminal residuals gain
    √s (r − r̄ + g/s), whose squared half is gᵀr + ½ s ‖r − r̄‖² up to a constant."""

    def _prox(self, d, k, x):
        _, G, R, s = d
        root = jnp.sqrt(s)
        # √s (r − r̄) + g/√s, zero at s = 0 (the coordination switched off)
        linear = jnp.where(s > 0, G[k] / jnp.where(s > 0, root, 1.0), 0.0)
        return root * (x[: self.team.dim] - R[k]) + linear

    def dynamics(self, d, k, x, v):
        return super().dynamics(d[0], k, x, v)

    def stage_residual(self, d, k, x, v):
        return jnp.concatenate([super().stage_residual(d[0], k, x, v), self._prox(d, k, x)])

    def terminal_residual(self, d, x):
        return jnp.concatenate([super().terminal_residual(d[0], x), self._prox(d, -1, x)])

    def objective_constant(self, d):
        return super().objective_constant(d[0])


@dataclasses.dataclass(frozen=True)
class CoordinatedAgent(LinearProx, AgentSubproblem):
    """Agent i's subproblem plus gᵀr + ½ s ‖r − r̄‖² (data: AgentData, G, R, s)."""


@dataclasses.dataclass(frozen=True)
class ProximalLoad(LinearProx, LoadSubproblem):
    """The load's subproblem plus ½ s ‖r_L − r̄_L‖² (data: LoadData, 0, R, s)."""


class InputsInDynamics:
    """Mixin over a subproblem: data (its data, the other block's positions its dynamics
    take); the residuals are the subproblem's own, without the AL constant."""

    def stage_residual(self, d, k, x, v):
        return super().stage_residual(d[0], k, x, v)

    def terminal_residual(self, d, x):
        return super().terminal_residual(d[0], x)

    def objective_constant(self, d):
        return 0.0


@dataclasses.dataclass(frozen=True)
class LoadWithInputs(InputsInDynamics, LoadSubproblem):
    """The load's AL problem whose dynamics take the agents' positions W: (b, N, d) as inputs
    (its rows still see LoadData.XA), without the AL constant. data: (LoadData, W)."""

    def dynamics(self, d, k, x, v):
        t, (base, W) = self.team, d
        u = v[: t.load.nu]
        return integrators.discrete_step(
            t.load, t.integrator, base.body.params, x, u, W[:, k].reshape(-1), base.body.dt
        )


def load_objective(team: tm.Team, data: tm.TeamData, XA, UA, lam, mu, UL, W):
    """J_L(W): the load's AL objective (without its constant) along the rollout of its controls
    UL: (N-1, nuL) with the agents' positions W: (b, N, d) in its dynamics (rows against XA,
    UA). -> ()."""
    base = LoadData(data.load, data.cable_length, XA, UA, data.env, lam, mu)
    problem = LoadWithInputs(team)
    X = ilqr.rollout(problem, (base, W), data.x0_load, UL)
    return ilqr.objective(problem, (base, W), X, UL)


def load_sensitivity(team: tm.Team, data: tm.TeamData, XA, UA, lam, mu, UL):
    """g = ∂J_L/∂W at W = the agents' positions of XA: (b, N, nx) (`load_objective`).
    -> (b, N, d)."""
    J = lambda W: load_objective(team, data, XA, UA, lam, mu, UL, W)
    return jax.grad(J)(XA[:, :, : team.dim])
