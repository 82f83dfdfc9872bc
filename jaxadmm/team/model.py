"""A team: b agents (quadrotors or double integrators) carrying one point-mass load by cables.

Static structure `Team` (hashable) + arrays `TeamData`. Bodies couple only through the cables.
Agent i's coupling constraints with the load, at knots k = 0..N-2 (stage) and N-1 (terminal):

- force model (R19 formulation (12)):  f_load,i + f_agent,i = 0  (d),  ‖r_i − r_L‖² − ℓ_i² = 0
- tension model (RAL20):               γ_agent,i − γ_load,i = 0  (1),  ‖r_i − r_L‖² − ℓ_i² = 0
terminal: ‖r_i − r_L‖² − ℓ_i² = 0. With `terminal_goal`, every body instead has the local
terminal constraint x_N = x_goal (the R19 2-D experiment; the goals satisfy the distances).

Shapes: load X_L: (N, nxL), U_L: (N-1, nuL); agents X_A: (b, N, nx), U_A: (b, N-1, nu).
"""

from __future__ import annotations

import dataclasses
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from jaxadmm.core import integrators
from jaxadmm.models import (
    Body,
    PointMass,
)
from jaxadmm.models import load as load_body
from jaxadmm.models.body_problem import BodyData, BodyProblem
from jaxadmm.team import environment as envm


@dataclasses.dataclass(frozen=True)
class Team:
    """agent: the agent model (one for all b agents), num_agents: b, integrator: name,
    attitude_error: quaternion error in agent costs, terminal_goal: x_N = goal constraints
    for every body, load_goal: x_N = goal for the load only, limits: the local constraints
    of `environment.py`, position_copies: ADMM gives each body copies of the other cable
    ends' positions (tension model, see `jaxadmm.team.copies`), cable_direction: "along"
    (the force model's cable forces pull along the cables, `direction_rows`) or "free"
    (R19's relaxation: free force vectors)."""

    agent: Body
    num_agents: int
    integrator: str = "rk3"
    attitude_error: bool = False
    terminal_goal: bool = False
    load_goal: bool = False
    limits: envm.Limits = envm.Limits()
    position_copies: bool = False
    cable_direction: str = "free"

    @property
    def along(self) -> bool:
        """Force model with the cable-direction rows (`direction_rows`: alignment = 0,
        pull ≥ 0)."""
        return self.cable_model == "force" and self.cable_direction == "along"

    @property
    def align_dim(self) -> int:
        """Alignment equality rows per agent and stage knot (3 in 3-D, 1 in 2-D, 0 without
        the direction rows)."""
        if not self.along:
            return 0
        return 3 if self.dim == 3 else 1

    @property
    def pull_dim(self) -> int:
        """Pull rows per agent and stage knot (1 with the direction rows and taut cables)."""
        return 1 if self.along and self.limits.tension else 0

    @property
    def load_has_goal(self) -> bool:
        return self.terminal_goal or self.load_goal

    @property
    def dim(self) -> int:
        return self.agent.dim

    @property
    def cable_model(self) -> str:
        return self.agent.cable_model

    @property
    def load(self) -> PointMass:
        return load_body(self.dim, self.num_agents, self.cable_model)

    @property
    def agent_problem(self) -> BodyProblem:
        return BodyProblem(self.agent, self.integrator, self.attitude_error)

    @property
    def load_problem(self) -> BodyProblem:
        return BodyProblem(self.load, self.integrator, False)

    @property
    def stage_coupling_dim(self) -> int:
        """Coupling constraints per agent and stage knot."""
        return (self.dim if self.cable_model == "force" else 1) + 1

    @property
    def terminal_local_dim_agent(self) -> int:
        return self.agent.nx if self.terminal_goal else 0

    @property
    def terminal_local_dim_load(self) -> int:
        return self.load.nx if self.load_has_goal else 0


class TeamData(NamedTuple):
    """Arrays of a team problem.

    load: BodyData of the load; agents: BodyData with a leading agent axis b;
    cable_length: (b,); x0_load: (nxL,); x0_agents: (b, nx) initial states;
    env: `environment.Environment` (the numbers of team.limits).
    The goals are the last rows of the cost references (cost.x_ref[-1]).
    """

    load: BodyData
    agents: BodyData
    cable_length: jax.Array
    x0_load: jax.Array
    x0_agents: jax.Array
    env: envm.Environment | None = None


# --- coupling -----------------------------------------------------------------------------


def cable_slice(team: Team, i):
    """Columns of the load's control that carry cable i: (start, width)."""
    w = team.dim if team.cable_model == "force" else 1
    return i * w, w


def stage_coupling(team: Team, length, i, x_agent, u_agent, x_load, u_load):
    """Coupling constraints of agent i at a stage knot. -> (stage_coupling_dim,)."""
    start, width = cable_slice(team, i)
    load_cable = jax.lax.dynamic_slice_in_dim(u_load, start, width)
    agent_cable = u_agent[team.agent.n_act :]
    if team.cable_model == "force":
        newton = load_cable + agent_cable
    else:
        newton = agent_cable - load_cable
    return jnp.concatenate([newton, distance_constraint(team, length, x_agent, x_load)[None]])


def tension_min(env):
    """γ_min of the taut-cable rows: env.tension_min, 0 without an Environment. -> ()."""
    return 0.0 if env is None else env.tension_min


def direction_rows(team: Team, i, x_agent, x_load, u_load, least=0.0):
    """Cable-direction rows of agent i at a stage knot (force model with cable_direction
    "along"): a cable pulls along itself, so the force f = f_L,i of cable i on the load (the
    load's columns of cable i) is γ e with γ ≥ γ_min and e = d/‖d‖, d = r_i − r_L.

    alignment (equality): f × e (3-D: 3 rows, of rank 2; 2-D: the scalar f_x e_y − f_y e_x);
    pull (inequality, with taut cables): γ_min − f·e ≤ 0 (least: γ_min). Unit e (not d/ℓ)
    keeps a row from being met by shortening the cable. The agent's force is −f by the Newton
    rows. -> (align_dim,), (pull_dim,).
    """
    z = jnp.zeros((0,), x_agent.dtype)
    if not team.along:
        return z, z
    start, width = cable_slice(team, i)
    f = jax.lax.dynamic_slice_in_dim(u_load, start, width)
    d = x_agent[: team.dim] - x_load[: team.dim]
    e = d / jnp.sqrt(d @ d + 1e-12)
    if team.dim == 3:
        align = jnp.cross(f, e)
    else:
        align = (f[0] * e[1] - f[1] * e[0])[None]
    pull = (least - f @ e)[None] if team.pull_dim else z
    return align, pull


def all_direction_rows(team: Team, XL, UL, XA, least=0.0):
    """Every agent's direction rows over XL: (N, nxL), UL: (N-1, nuL) (model controls),
    XA: (b, N, nx); least: γ_min. -> (b, N-1, align_dim), (b, N-1, pull_dim)."""
    idx = jnp.arange(team.num_agents)

    def agent(i, X):
        return jax.vmap(lambda x, xl, ul: direction_rows(team, i, x, xl, ul, least))(
            X[:-1], XL[:-1], UL
        )

    return jax.vmap(agent)(idx, XA)


def distance_constraint(team: Team, length, x_agent, x_load):
    """‖r_i − r_L‖² − ℓ² (m², the form R19 reports). -> ()."""
    delta = x_agent[: team.dim] - x_load[: team.dim]
    return delta @ delta - length**2


def terminal_coupling(team: Team, length, x_agent, x_load):
    """-> (1,), or (0,) with terminal goals (the goals already fix both ends; keeping both
    would make the terminal multipliers non-unique)."""
    if team.terminal_goal:
        return jnp.zeros((0,), x_agent.dtype)
    return distance_constraint(team, length, x_agent, x_load)[None]


def all_coupling(team: Team, data: TeamData, XL, UL, XA, UA):
    """Stage (b, N-1, nc) and terminal (b, 1) coupling constraint values. The distance at the
    initial knot is 0: the given initial states fix it, no control can change it (a measured
    state off the cable length, in closed loop, would otherwise be a violation forever)."""
    idx = jnp.arange(team.num_agents)

    def agent(i, length, X, U):
        stage = jax.vmap(lambda x, u, xl, ul: stage_coupling(team, length, i, x, u, xl, ul))(
            X[:-1], U, XL[:-1], UL
        )
        stage = stage.at[0, -1].set(0.0)
        return stage, terminal_coupling(team, length, X[-1], XL[-1])

    return jax.vmap(agent)(idx, data.cable_length, XA, UA)


def agent_local(team: Team, env, i, X, U, P):
    """Agent i's local constraint rows (h ≤ 0) over its trajectory X: (N, nx), U: (N-1, nu);
    P: (b, N, d) every agent's positions (separation). -> (N-1, na), (naN,)."""
    k = jnp.arange(U.shape[0])
    PT = jnp.swapaxes(P, 0, 1)
    lim, body = team.limits, team.agent
    if not lim.any:
        return jnp.zeros((U.shape[0], 0), X.dtype), jnp.zeros((0,), X.dtype)
    stage = jax.vmap(lambda k, x, u, o: envm.agent_stage(lim, env, body, k, x, u, i, o))(
        k, X[:-1], U, PT[:-1]
    )
    return stage, envm.agent_terminal(lim, env, body, X[-1], i, PT[-1])


def all_agent_local(team: Team, data: TeamData, XA, UA):
    """Every agent's local rows. -> (b, N-1, na), (b, naN)."""
    P = XA[:, :, : team.dim]
    return jax.vmap(lambda i, X, U: agent_local(team, data.env, i, X, U, P))(
        jnp.arange(team.num_agents), XA, UA
    )


def load_local(team: Team, env, XL, UL):
    """The load's local constraint rows. -> (N-1, nl), (nlN,)."""
    k = jnp.arange(UL.shape[0])
    lim, body = team.limits, team.load
    if not lim.any:
        return jnp.zeros((UL.shape[0], 0), XL.dtype), jnp.zeros((0,), XL.dtype)
    stage = jax.vmap(lambda k, x, u: envm.load_stage(lim, env, body, k, x, u))(k, XL[:-1], UL)
    return stage, envm.load_terminal(lim, env, body, XL[-1])


def cable_length_error(team: Team, data: TeamData, XL, XA):
    """| ‖r_i − r_L‖ − ℓ_i | in metres at every knot. -> (b, N)."""
    dist = jnp.linalg.norm(XA[:, :, : team.dim] - XL[None, :, : team.dim], axis=-1)
    return jnp.abs(dist - data.cable_length[:, None])


def agent_exogenous(team: Team, x_load):
    """w of an agent's dynamics at one knot: the load position (tension model) or empty."""
    if team.cable_model == "tension":
        return x_load[: team.dim]
    return jnp.zeros((0,), x_load.dtype)


def load_exogenous(team: Team, x_agents):
    """w of the load's dynamics at one knot from x_agents: (b, nx): (b·d,) positions or empty."""
    if team.cable_model == "tension":
        return x_agents[:, : team.dim].reshape(-1)
    return jnp.zeros((0,), x_agents.dtype)


def simulate(team: Team, data: TeamData, UL, UA):
    """Joint rollout of all bodies from the initial states (cable directions from knot k).

    -> XL: (N, nxL), XA: (b, N, nx).
    """
    lp, ap = team.load_problem, team.agent_problem

    def step(carry, k):
        xl, xa = carry
        wl, wa = load_exogenous(team, xa), agent_exogenous(team, xl)
        xl_n = integrators.discrete_step(
            lp.body, team.integrator, data.load.params, xl, UL[k], wl, data.load.dt
        )
        xa_n = jax.vmap(
            lambda p, x, u, dt: integrators.discrete_step(ap.body, team.integrator, p, x, u, wa, dt)
        )(data.agents.params, xa, UA[:, k], data.agents.dt)
        return (xl_n, xa_n), (xl_n, xa_n)

    _, (XLs, XAs) = jax.lax.scan(step, (data.x0_load, data.x0_agents), jnp.arange(UL.shape[0]))
    XL = jnp.concatenate([data.x0_load[None], XLs])
    XA = jnp.concatenate([data.x0_agents[:, None], jnp.transpose(XAs, (1, 0, 2))], axis=1)
    return XL, XA


def team_cost(team: Team, data: TeamData, XL, UL, XA, UA):
    """Σ over bodies of each body's own cost. -> ()."""
    lc = team.load_problem.cost(data.load, XL, UL)
    ac = jax.vmap(lambda d, X, U: team.agent_problem.cost(d, X, U))(data.agents, XA, UA)
    return lc + jnp.sum(ac)


# --- building a team from a formation ------------------------------------------------------


def formation_offsets(dim: int, num_agents: int, radius, height, azimuth_offset=0.0):
    """Agent positions relative to the load: (b, d).

    3-D: a circle of the given radius at the given height, azimuths 2πi/b + offset.
    2-D: horizontal offset radius·cos(2πi/b + offset), then height (the second axis is up).
    """
    az = 2 * np.pi * np.arange(num_agents) / num_agents + azimuth_offset
    if dim == 3:
        return np.stack([radius * np.cos(az), radius * np.sin(az), np.full(num_agents, height)], 1)
    return np.stack([radius * np.cos(az), np.full(num_agents, height)], 1)


def static_cable_forces(offsets, load_mass, gravity):
    """Minimum-norm cable tensions holding the load still, as force vectors ON the load.

    offsets: (b, d) agent minus load positions; -> (b, d) forces along each cable.
    """
    dirs = offsets / np.linalg.norm(offsets, axis=1, keepdims=True)  # (b, d)
    weight = -load_mass * np.asarray(gravity)  # (d,) support needed
    tensions = np.linalg.pinv(dirs.T) @ weight  # (b,)
    return tensions[:, None] * dirs, tensions
