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

from jaxadmm import costs, integrators, trim
from jaxadmm import environment as envm
from jaxadmm.body_problem import BodyData, BodyProblem
from jaxadmm.models import (Body, PointMass, Quadrotor, default_gravity, double_integrator,
                            point_mass_params, quadrotor_params)
from jaxadmm.models import load as load_body


@dataclasses.dataclass(frozen=True)
class Team:
    """agent: the agent model (one for all b agents), num_agents: b, integrator: name,
    attitude_error: quaternion error in agent costs, terminal_goal: x_N = goal constraints
    for every body, load_goal: x_N = goal for the load only, limits: the local constraints
    of `environment.py`, position_copies: ADMM gives each body copies of the other cable
    ends' positions (tension model, see `admm.py`)."""

    agent: Body
    num_agents: int
    integrator: str = "rk3"
    attitude_error: bool = False
    terminal_goal: bool = False
    load_goal: bool = False
    limits: envm.Limits = envm.Limits()
    position_copies: bool = False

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
    agent_cable = u_agent[team.agent.n_act:]
    if team.cable_model == "force":
        newton = load_cable + agent_cable
    else:
        newton = agent_cable - load_cable
    return jnp.concatenate([newton, distance_constraint(team, length, x_agent, x_load)[None]])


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
    """Stage (b, N-1, nc) and terminal (b, 1) coupling constraint values."""
    idx = jnp.arange(team.num_agents)

    def agent(i, length, X, U):
        stage = jax.vmap(lambda x, u, xl, ul: stage_coupling(team, length, i, x, u, xl, ul))(
            X[:-1], U, XL[:-1], UL)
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
        k, X[:-1], U, PT[:-1])
    return stage, envm.agent_terminal(lim, env, body, X[-1], i, PT[-1])


def all_agent_local(team: Team, data: TeamData, XA, UA):
    """Every agent's local rows. -> (b, N-1, na), (b, naN)."""
    P = XA[:, :, : team.dim]
    return jax.vmap(lambda i, X, U: agent_local(team, data.env, i, X, U, P))(
        jnp.arange(team.num_agents), XA, UA)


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
        xl_n = integrators.discrete_step(lp.body, team.integrator, data.load.params, xl, UL[k], wl,
                                         data.load.dt)
        xa_n = jax.vmap(lambda p, x, u, dt: integrators.discrete_step(
            ap.body, team.integrator, p, x, u, wa, dt))(data.agents.params, xa, UA[:, k],
                                                          data.agents.dt)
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
    dirs = offsets / np.linalg.norm(offsets, axis=1, keepdims=True)      # (b, d)
    weight = -load_mass * np.asarray(gravity)                           # (d,) support needed
    tensions = np.linalg.pinv(dirs.T) @ weight                           # (b,)
    return tensions[:, None] * dirs, tensions


class Guess(NamedTuple):
    """Initial controls: UL: (N-1, nuL), UA: (b, N-1, nu)."""

    UL: jax.Array
    UA: jax.Array


def limits_from_config(config) -> envm.Limits:
    lim, ob = config.limits, config.obstacles
    return envm.Limits(
        thrust=lim["thrust_min"] is not None or lim["thrust_max"] is not None,
        floor=lim["floor"] is not None, ceiling=lim["ceiling"] is not None,
        vertical_cylinders=len(ob["vertical"] or []),
        horizontal_cylinders=len(ob["horizontal"] or []),
        tension=lim["taut_cables"], separation=lim["separation"] is not None)


def environment_from_config(config, dtype) -> envm.Environment:
    lim, ob = config.limits, config.obstacles
    val = lambda v, default: default if v is None else v
    return envm.environment(
        thrust_min=val(lim["thrust_min"], -np.inf), thrust_max=val(lim["thrust_max"], np.inf),
        floor=val(lim["floor"], -np.inf), ceiling=val(lim["ceiling"], np.inf),
        separation=val(lim["separation"], 0.0),
        vertical=np.array(ob["vertical"] or np.zeros((0, 3))),
        horizontal=np.array(ob["horizontal"] or np.zeros((0, 3))),
        agent_clearance=config.clearance("agent"), load_clearance=config.clearance("load"),
        dtype=dtype)


def _waypoints(config, N):
    """(load (N, d), agents (b, N, d), weight (N,)) or None."""
    wp = config.waypoint
    if wp["knot"] is None:
        return None
    k = wp["knot"] - 1
    weight = np.zeros(N)
    weight[k] = wp["weight"]
    load = np.zeros((N, len(wp["load"])))
    load[k] = wp["load"]
    agents = np.zeros((len(wp["agents"]), N, 3))
    agents[:, k] = wp["agents"]
    return load, agents, weight


def from_config(config):
    """Team, TeamData and the initial guess of a validated `config.Config`."""
    p, fm, lo, ag, so = config.problem, config.formation, config.load, config.agent, config.solver
    dtype = jnp.float64 if p["dtype"] == "float64" else jnp.float32
    d, b, N = p["dim"], p["num_agents"], p["knots"]
    dt = config.dt
    if p["agent"] == "quadrotor":
        agent = Quadrotor(cable_model=p["cable_model"])
    else:
        agent = double_integrator(d, p["cable_model"])
    team = Team(agent, b, p["integrator"], p["attitude_error"], p["terminal_goal"],
                p["load_terminal_goal"], limits_from_config(config),
                so["position_copies"] and p["cable_model"] == "tension")
    gravity = np.array(default_gravity(d))

    # geometry
    offsets = formation_offsets(d, b, fm["radius"], fm["height"], fm["azimuth_offset"])
    load_start = np.zeros(d) if fm["load_start"] is None else np.array(fm["load_start"])
    load_goal = load_start + np.eye(d)[0] * 10.0 if fm["load_goal"] is None \
        else np.array(fm["load_goal"])
    if fm["cable_length"] is None:
        lengths = np.linalg.norm(offsets, axis=1)
    else:
        lengths = np.broadcast_to(np.array(fm["cable_length"], float), (b,)).copy()

    # parameters (report_compat: R19's code had no load gravity in the quadrotor case and
    # ignored the third cable's force on the load in the 3-D double-integrator case)
    compat = p["report_compat"]
    load_gravity = np.zeros(d) if (compat and p["agent"] == "quadrotor") else gravity
    mask = np.ones(b)
    if compat and p["agent"] == "double_integrator" and d == 3 and b >= 3:
        mask[2] = 0.0
    load_params = point_mass_params(d, lo["mass"], b, tuple(load_gravity), tuple(mask), dtype)
    masses = np.broadcast_to(np.array(ag["mass"], float), (b,))
    if p["agent"] == "quadrotor":
        plist = [quadrotor_params(m, ag["inertia"], ag["arm_length"], ag["km"], tuple(gravity),
                                  dtype) for m in masses]
    else:
        plist = [point_mass_params(d, m, 1, tuple(gravity), None, dtype) for m in masses]
    agent_params = jax.tree.map(lambda *a: jnp.stack(a), *plist)

    # hover trim (controls and quadrotor attitudes holding every body still)
    hover = None
    if p["hover_reference"] or so["initial_guess"] == "trim":
        hover = trim.hover_trim(team, agent_params, load_params, offsets, masses, lo["mass"],
                                gravity)
    attitudes = hover.attitudes if (hover is not None and p["hover_reference"]) \
        else np.tile([1.0, 0, 0, 0], (b, 1))

    # states
    x0L = np.concatenate([load_start, np.zeros(d)])
    xgL = np.concatenate([load_goal, np.zeros(d)])

    def agent_state(pos, q):
        if p["agent"] == "quadrotor":
            return np.concatenate([pos, q, np.zeros(6)])
        return np.concatenate([pos, np.zeros(d)])

    x0A = np.stack([agent_state(load_start + o, q) for o, q in zip(offsets, attitudes)])
    xgA = np.stack([agent_state(load_goal + o, q) for o, q in zip(offsets, attitudes)])

    # costs (control references: zero, or the hover trim)
    qs = team.agent_problem.quaternion_start
    nuL, nu = team.load.nu, agent.nu
    uL_ref = np.zeros(nuL) if not p["hover_reference"] else hover.UL
    uA_ref = np.zeros((b, nu)) if not p["hover_reference"] else hover.UA
    wps = _waypoints(config, N)
    wl = {} if wps is None else dict(waypoint=wps[0], waypoint_weight=wps[2])
    load_cost = costs.quadratic_cost(lo["Q"], lo["R"], lo["Qf"], np.tile(xgL, (N, 1)),
                                     np.tile(uL_ref, (N - 1, 1)), None, dtype, **wl)
    agent_costs = [costs.quadratic_cost(
        ag["Q"], ag["R"], ag["Qf"], np.tile(xg, (N, 1)), np.tile(uA_ref[i], (N - 1, 1)), qs,
        dtype, **({} if wps is None else dict(waypoint=wps[1][i], waypoint_weight=wps[2])))
        for i, xg in enumerate(xgA)]
    agent_cost = jax.tree.map(lambda *a: jnp.stack(a), *agent_costs)

    dt_arr = jnp.asarray(dt, dtype)
    data = TeamData(
        load=BodyData(load_params, load_cost, dt_arr, jnp.zeros((N - 1, team.load.nw), dtype)),
        agents=BodyData(agent_params, agent_cost, jnp.full((b,), dt, dtype),
                        jnp.zeros((b, N - 1, agent.nw), dtype)),
        cable_length=jnp.asarray(lengths, dtype),
        x0_load=jnp.asarray(x0L, dtype), x0_agents=jnp.asarray(x0A, dtype),
        env=environment_from_config(config, dtype),
    )
    if so["initial_guess"] == "trim":
        guess = Guess(np.tile(hover.UL, (N - 1, 1)),
                      np.repeat(hover.UA[:, None], N - 1, axis=1))
    else:
        guess = initial_guess(team, offsets, masses, lo["mass"], gravity, load_gravity, N,
                              so["initial_guess"], so["initial_control"], so["seed"])
    return team, data, Guess(jnp.asarray(guess.UL, dtype), jnp.asarray(guess.UA, dtype))


def initial_guess(team: Team, offsets, agent_masses, load_mass, gravity, load_gravity, N, kind,
                  value=0.0, seed=0) -> Guess:
    """Initial controls (NumPy).

    static: the cables hold the load still (minimum-norm tensions along the cables); each agent
      carries its weight plus the vertical part of its cable's pull, so every body hovers and
      only the horizontal Newton's-third-law mismatch is violated at the start.
    hover: agents carry their own weight only, cable inputs zero (R19's quadrotor guess).
    constant: every control equals `value` (R19 2-D guess: 5). uniform: U[0, 1), seeded.
    """
    b, d = team.num_agents, team.dim
    agent, nuL = team.agent, team.load.nu
    if kind == "constant":
        return Guess(np.full((N - 1, nuL), value), np.full((b, N - 1, agent.nu), value))
    if kind == "uniform":
        rng = np.random.default_rng(seed)
        return Guess(rng.uniform(size=(N - 1, nuL)), rng.uniform(size=(b, N - 1, agent.nu)))
    up = np.eye(d)[-1]
    g = np.linalg.norm(gravity)
    if kind == "static":
        forces, tensions = static_cable_forces(offsets, load_mass, load_gravity
                                               if np.any(load_gravity) else gravity)
        if not np.any(load_gravity):
            forces, tensions = forces * 0.0, tensions * 0.0
    else:
        forces, tensions = np.zeros((b, d)), np.zeros(b)
    UA = np.zeros((b, N - 1, agent.nu))
    UL = np.zeros((N - 1, nuL))
    for i in range(b):
        pull_down = max(forces[i] @ up, 0.0)            # vertical pull of cable i on agent i
        lift = agent_masses[i] * g + pull_down
        if isinstance(agent, Quadrotor):
            UA[i, :, :4] = lift / 4
        else:
            UA[i, :, :d] = lift * up
        if team.cable_model == "force":
            UA[i, :, agent.n_act:] = -(forces[i] @ up) * up
            UL[:, i * d:(i + 1) * d] = forces[i]
        else:
            UA[i, :, agent.n_act] = tensions[i]
            UL[:, i] = tensions[i]
    return Guess(UL, UA)
