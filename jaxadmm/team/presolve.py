"""Presolves that give ADMM its first trajectories: the load solved alone with its agents
carried rigidly in formation (`LoadAlone`), or the same under the whole team's cost
(`TeamCarried`); quadrotor agents' controls optionally from tracking their carried
trajectories (`tracking_start`)."""

from __future__ import annotations

import dataclasses
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp

from jaxadmm.core import auglag, costs, ilqr, integrators
from jaxadmm.models import Quadrotor
from jaxadmm.models.body_problem import BodyData
from jaxadmm.team import environment as envm
from jaxadmm.team import model as tm


class CarriedAgents(NamedTuple):
    """body: the agents' BodyData (leading axis b); x0: (b, nx) their initial states."""

    body: BodyData
    x0: jax.Array


class LoadAloneData(NamedTuple):
    """body: the load's BodyData; offsets: (b, d) agent minus load positions of the formation;
    env: the Environment; agents: CarriedAgents (used by `carried_agents`)."""

    body: BodyData
    offsets: jax.Array
    env: Any
    agents: CarriedAgents | None = None


@dataclasses.dataclass(frozen=True)
class LoadAlone:
    """The load on its own, its agents carried rigidly in the formation (the cable directions
    constant): min J_L s.t. its goal and local constraints (an `auglag` problem). Its solution
    is a fast, physically sensible first trajectory for the whole team."""

    team: tm.Team

    def dynamics(self, d: LoadAloneData, k, x, u):
        t = self.team
        ends = x[None, : t.dim] + d.offsets
        w = ends.reshape(-1) if t.cable_model == "tension" else jnp.zeros((0,), x.dtype)
        return integrators.discrete_step(t.load, t.integrator, d.body.params, x, u, w, d.body.dt)

    def stage_residual(self, d: LoadAloneData, k, x, u):
        return self.team.load_problem.stage_residual(d.body, k, x, u)

    def terminal_residual(self, d: LoadAloneData, x):
        return self.team.load_problem.terminal_residual(d.body, x)

    def stage_eq(self, d, k, x, u):
        return jnp.zeros((0,), x.dtype)

    def stage_ineq(self, d: LoadAloneData, k, x, u):
        t = self.team
        if not t.limits.any:
            return jnp.zeros((0,), x.dtype)
        return envm.load_stage(t.limits, d.env, t.load, k, x, u)

    def terminal_eq(self, d: LoadAloneData, x):
        if not self.team.load_has_goal:
            return jnp.zeros((0,), x.dtype)
        return x - d.body.cost.x_ref[-1]

    def terminal_ineq(self, d: LoadAloneData, x):
        t = self.team
        if not t.limits.any:
            return jnp.zeros((0,), x.dtype)
        return envm.load_terminal(t.limits, d.env, t.load, x)


def carried_agents(team: tm.Team, d: LoadAloneData, x_load, u_load, level: bool = False):
    """The agents carried rigidly with the load at one knot: the states and controls that
    make every agent i move exactly with the load (x_load: (nxL,), u_load: (nuL,)).

    f_i: the force of cable i on the load (force model: u_load's columns; tension model:
    γ_i along the formation's cable direction); a_L = g_L + Σ_i mask_i f_i / m_L. Agent i is
    pulled by −f_i, so its actuators must supply F_i = m_i (a_L − g_i) + f_i. A double
    integrator's actuation is F_i; a quadrotor's four rotors carry |F_i|/4 each (its tilt is
    not modelled: attitude and body rates stay at x0), or with `level` the vertical part
    F_i,z/4, what its level rollout can use (the warm start handed to ADMM: thrust for the
    horizontal part would only lift a level quadrotor). -> xa: (b, nx), ua: (b, nu).
    """
    t, b, dim = team, team.num_agents, team.dim
    P = d.body.params
    if t.cable_model == "force":
        f = u_load.reshape(b, dim)
        cable = -f
    else:
        f = u_load[:, None] * d.offsets / jnp.linalg.norm(d.offsets, axis=1, keepdims=True)
        cable = u_load[:, None]
    acc = P.gravity + jnp.sum(P.cable_mask[:, None] * f, axis=0) / P.mass
    A = d.agents.body.params
    F = A.mass[:, None] * (acc[None] - A.gravity) + f
    if isinstance(t.agent, Quadrotor):
        if level:  # what a level rotor disc can carry: the vertical part
            thrust = F[:, 2]
        else:
            thrust = jnp.sqrt(jnp.sum(F**2, axis=1) + 1e-12)
        n = t.agent.n_act  # rotors, each carrying an equal share
        act = jnp.broadcast_to(thrust[:, None] / n, (b, n))
        v0 = t.agent.velocity_start
    else:
        act, v0 = F, dim
    xa = d.agents.x0.at[:, :dim].set(x_load[None, :dim] + d.offsets)
    xa = xa.at[:, v0 : v0 + dim].set(jnp.broadcast_to(x_load[None, dim : 2 * dim], (b, dim)))
    return xa, jnp.concatenate([act, cable], axis=1)


@dataclasses.dataclass(frozen=True)
class TeamCarried(LoadAlone):
    """`LoadAlone` with the whole team's cost: the load's residuals and every agent's at the
    states and controls that carry it rigidly with the load (`carried_agents`). Its solution
    is the best rigid-formation motion of the team (for double integrators an exact team
    trajectory), so ADMM starts where the agents' costs have already shaped the load's path."""

    def stage_residual(self, d: LoadAloneData, k, x, u):
        xa, ua = carried_agents(self.team, d, x, u)
        ra = jax.vmap(lambda body, xi, ui: self.team.agent_problem.stage_residual(body, k, xi, ui))(
            d.agents.body, xa, ua
        )
        return jnp.concatenate([super().stage_residual(d, k, x, u), ra.reshape(-1)])

    def terminal_residual(self, d: LoadAloneData, x):
        xa, _ = carried_agents(self.team, d, x, jnp.zeros((self.team.load.nu,), x.dtype))
        ra = jax.vmap(self.team.agent_problem.terminal_residual)(d.agents.body, xa)
        return jnp.concatenate([super().terminal_residual(d, x), ra.reshape(-1)])


PRESOLVES = ("none", "load", "team")
AGENT_STARTS = ("rollout", "tracking")

# the tracking start's weights (`tracking_start`): position, velocity, the rest of the state
# error (attitude, body rates); the rotors' thrusts and the cable inputs
TRACKING_POSITION_WEIGHT = 100.0
TRACKING_VELOCITY_WEIGHT = 100.0
TRACKING_STATE_WEIGHT = 1.0
TRACKING_ACTUATOR_WEIGHT = 1e-2
TRACKING_CABLE_WEIGHT = 1e4
TRACKING_ITERATIONS = 50


def tracking_start(
    team: tm.Team, agents: BodyData, XL, XA, UA, iterations: int = TRACKING_ITERATIONS
):
    """Dynamically consistent warm starts for quadrotor agents: each agent's controls from an
    iLQR solve (`ilqr.solve`, at most `iterations`, from UA) of the tracking problem

        min Σ_k dt·[½ e_kᵀ Q e_k + ½ (u_k − ū_k)ᵀ R (u_k − ū_k)] + ½ e_Nᵀ Q e_N,

    e_k the agent's state error against the carried trajectory XA (positions and velocities of
    the load plus the formation offsets, the initial attitude and rates), ū_k = UA's; Q
    weighs position, velocity and the rest of the error by the TRACKING_*_WEIGHT constants, R
    the rotors lightly and the cable inputs heavily (they stay the load's). The level thrust
    that `carried_agents` gives cannot make the horizontal force, so in its rollout the
    cables' pull drags the agents back while the load moves on; the tracking controls tilt
    the rotors and follow the load, so the agents' first subproblems start near the formation
    instead of metres from their cables' ends.
    The agents' exogenous inputs (the tension model's cable ends) are those of the load's
    trajectory XL: (N, nxL). XA: (b, N, nx), UA: (b, N-1, nu) -> (XA, UA) rolled out from
    XA[:, 0] (same shapes). Point masses: returned unchanged (their carried controls are
    exact)."""
    if not isinstance(team.agent, Quadrotor):
        return XA, UA
    problem = team.agent_problem
    ne = costs.error_dim(team.agent.nx, problem.quaternion_start)
    v = team.agent.velocity_start - (ne < team.agent.nx)  # velocity's place in the error
    q = jnp.full((ne,), TRACKING_STATE_WEIGHT, XA.dtype)
    q = q.at[: team.dim].set(TRACKING_POSITION_WEIGHT)
    q = q.at[v : v + team.dim].set(TRACKING_VELOCITY_WEIGHT)
    r = jnp.full((UA.shape[-1],), TRACKING_CABLE_WEIGHT, XA.dtype)
    r = r.at[: team.agent.n_act].set(TRACKING_ACTUATOR_WEIGHT)
    Q_sqrt, R_sqrt = jnp.diag(jnp.sqrt(q)), jnp.diag(jnp.sqrt(r))  # shared by every agent
    W = jax.vmap(lambda x: tm.agent_exogenous(team, x))(XL[:-1])  # (N-1, nw)

    def one(body: BodyData, X, U):
        c = body.cost._replace(
            Q_sqrt=Q_sqrt,
            Qf_sqrt=Q_sqrt,
            R_sqrt=R_sqrt,
            x_ref=X,
            u_ref=U,
            waypoint=None,
            waypoint_sqrt_weight=None,
        )
        body = body._replace(cost=c, W=W)
        sol = ilqr.solve(problem, body, X[0], U, ilqr.Settings(), iterations)
        return sol.X, sol.U

    return jax.vmap(one)(agents, XA, UA)


def presolve_load(
    team: tm.Team,
    data: tm.TeamData,
    UL0,
    UA0,
    max_outer_iterations: int = 10,
    cost: str = "load",
    agent_start: str = "rollout",
):
    """Initial trajectories for ADMM: the load solved alone (`LoadAlone`, cost "load") or with
    the carried agents' costs (`TeamCarried`, cost "team"), the agents placed around it in the
    formation (positions and velocities of the load plus their offsets), their cable inputs set
    to the load's (and, for "team", their actuation to `carried_agents`' with level=True).
    agent_start: "rollout" (those trajectories and controls as they are) or "tracking" (quadrotor
    agents' controls and trajectories from `tracking_start` of them).
    -> (XL, XA), UL, UA, status (the presolve's AL-iLQR `Status`: a start, used whatever it
    is, but reported)."""
    if agent_start not in AGENT_STARTS:
        raise ValueError(f"agent_start: must be one of {AGENT_STARTS}; got {agent_start!r}")
    offsets = data.x0_agents[:, : team.dim] - data.x0_load[None, : team.dim]
    problem = TeamCarried(team) if cost == "team" else LoadAlone(team)
    agents = CarriedAgents(data.agents, data.x0_agents)
    d = LoadAloneData(data.load, offsets, data.env, agents)
    pre = auglag.solve(
        problem,
        d,
        data.x0_load,
        UL0,
        auglag.Settings(constraint_tolerance=1e-6),
        max_outer_iterations,
        100,
    )
    XA, UA = jax.vmap(lambda x, u: carried_agents(team, d, x, u, level=True))(pre.X[:-1], pre.U)
    XAN, _ = carried_agents(team, d, pre.X[-1], pre.U[-1])
    XA = jnp.concatenate([jnp.transpose(XA, (1, 0, 2)), XAN[:, None]], axis=1)
    UA = jnp.transpose(UA, (1, 0, 2))
    if cost != "team":  # the agents' own actuation guess is kept
        UA = UA.at[:, :, : team.agent.n_act].set(UA0[:, :, : team.agent.n_act])
    if agent_start == "tracking":
        XA, UA = tracking_start(team, data.agents, pre.X, XA, UA)
    return (pre.X, XA), pre.U, UA, pre.status
