"""ADMM over the bodies of a team: the load and the b agents solve their own iLQR problems.

Augmented Lagrangian of the coupling constraints c (see `team.py`), one multiplier λ and
penalty μ per constraint and knot:  L_A = Σ_bodies J + Σ_k [λ_kᵀ c_k + ½ c_kᵀ diag(μ_k) c_k].
One outer iteration (order "load_first", R19 Algorithm 1):

1. the load minimises L_A over its own controls, the agents held at their latest trajectories;
2. all agents minimise L_A over their own controls against the new load: one `vmap`ped iLQR
   call (agents couple only through the load, so this equals solving them one after another);
3. λ ← clip(λ + μ∘c, ±λ_max); μ ← min(φμ, μ_max) (or residual balancing, see `Settings`).

Penalties. The bodies are stiffly coupled (rigid cable lengths, equal and opposite forces),
and a large μ makes each block cling to the other's last iterate: ADMM then becomes primal
feasible in a few iterations and creeps toward stationarity for thousands (on R19 C, at
μ = 100 it stopped at +5 % over the joint optimum with its inner solves stalled; at a constant
μ = 1 it was still +5 % after 3000 iterations). With small penalties the multipliers move the
bodies to the optimum quickly, but feasibility is slow. Hence `penalty_hold`: outer iterations
at small initial penalties (the Newton rows smaller still, `newton_penalty_ratio`: on C a
penalty on them above 1e-3 was what slowed the team most), then the geometric growth to
feasibility from multipliers that are already close.

Order "agents_first" (R19 Algorithm 2, "parallel") solves the agents against the previous load
first. Primal residual: max|c|. Dual residual (Boyd et al., in constraint space): the change of
the constraint values caused by the second block's update, μ∘(c(B1⁺, B2⁺) − c(B1⁺, B2)).
Stop when both are below their tolerances. Inner solves are warm-started and capped (inexact);
the first outer iteration may have a larger cap. The loop is one `lax.while_loop` with
preallocated histories, over the pieces `init` -> `step` (while `running`) -> `finish`, which
`batch.py`'s refill scheduler also calls one outer iteration at a time.

Local constraints of each body (`environment.py`: thrust, floor, ceiling, obstacles, taut
cables, separation against the other agents' previous trajectories) are inequality terms of
the same augmented Lagrangian, in that body's subproblem only. For the tension model,
`team.position_copies` adds position copies (below). `presolve="load"` starts from the load
solved alone, `presolve="team"` from the best rigid-formation motion of the whole team
(`presolve_load`).
"""

from __future__ import annotations

import dataclasses
import functools
from typing import Any, Callable, NamedTuple

import jax
import jax.numpy as jnp
from jax import lax

from jaxadmm import constraints as cons
from jaxadmm import environment as envm
from jaxadmm import auglag, ilqr, integrators
from jaxadmm import team as tm
from jaxadmm.body_problem import BodyData
from jaxadmm.models import Quadrotor
from jaxadmm.status import Status


class Duals(NamedTuple):
    """Multipliers (or penalties, or values) of the team's constraints.

    Equalities: stage: (b, N-1, nc) coupling at stage knots, terminal: (b, 1) terminal
    distance, goal_load: (nxL,) or (0,), goal_agents: (b, nx) or (b, 0) terminal goals,
    copies: (b, N-1, 2d) or (b, N-1, 0) the position copies of the tension model (below).
    Inequalities h ≤ 0 (`environment.py`): agents_ineq: (b, N-1, na), agents_ineq_N: (b, naN),
    load_ineq: (N-1, nl), load_ineq_N: (nlN,) (width 0 without limits).
    """

    stage: jax.Array
    terminal: jax.Array
    goal_load: jax.Array
    goal_agents: jax.Array
    copies: jax.Array
    agents_ineq: jax.Array
    agents_ineq_N: jax.Array
    load_ineq: jax.Array
    load_ineq_N: jax.Array


EQUALITIES = ("stage", "terminal", "goal_load", "goal_agents", "copies")
INEQUALITIES = ("agents_ineq", "agents_ineq_N", "load_ineq", "load_ineq_N")


# --- position copies (tension model) -------------------------------------------------------
# In the tension model a body's dynamics depend on the other cable end's position. Solving
# each body with the others' positions as fixed inputs would find a Nash point of the bodies,
# not an optimum of the team: no body would account for how its motion changes the others'
# dynamics. So with team.position_copies each body gets copies of the positions its dynamics
# need as extra controls, w_A,i ≈ r_L (agent i) and w_L,i ≈ r_i (load), and the copies are
# coupling constraints with their own multipliers: w_A,i,k − r_L,k = 0, w_L,i,k − r_i,k = 0.
# At an ADMM fixed point these hold and the multipliers carry the missing cross-sensitivities.

def copy_width(team: tm.Team) -> int:
    """Copy entries appended to each agent's control (d with team.position_copies in the
    tension model, else 0)."""
    return team.dim if (team.cable_model == "tension" and team.position_copies) else 0


def extend_controls(team: tm.Team, UL, UA, XL, XA):
    """Model controls -> ADMM controls with the copies set to the current positions.
    -> UL_ext: (N-1, nuL + b·w), UA_ext: (b, N-1, nu + w)."""
    if not copy_width(team):
        return UL, UA
    d, n = team.dim, UL.shape[0]
    copies_load = jnp.transpose(XA[:, :n, :d], (1, 0, 2)).reshape(n, -1)
    copies_agents = jnp.broadcast_to(XL[None, :n, :d], (team.num_agents, n, d))
    return (jnp.concatenate([UL, copies_load], 1), jnp.concatenate([UA, copies_agents], 2))


def model_controls(team: tm.Team, UL, UA):
    """ADMM controls -> the bodies' own controls (copies dropped)."""
    return UL[..., : team.load.nu], UA[..., : team.agent.nu]


def copy_rows(team: tm.Team, i, x_agent, u_agent, x_load, u_load):
    """[w_A,i − r_L; w_L,i − r_i] of agent i at one stage knot (extended controls). -> (2w,)."""
    w = copy_width(team)
    if not w:
        return jnp.zeros((0,), x_agent.dtype)
    nuL, nu, d = team.load.nu, team.agent.nu, team.dim
    w_load = jax.lax.dynamic_slice_in_dim(u_load, nuL + i * d, d)
    return jnp.concatenate([u_agent[nu:] - x_load[:d], w_load - x_agent[:d]])


def constraint_values(team: tm.Team, data: tm.TeamData, XL, UL, XA, UA) -> Duals:
    """Every constraint value of the team in the Duals layout (controls with or without the
    copies; without them the copy rows are zero)."""
    if copy_width(team) and UA.shape[-1] > team.agent.nu:
        copies = jax.vmap(lambda i, X, U: jax.vmap(
            lambda x, u, xl, ul: copy_rows(team, i, x, u, xl, ul))(X[:-1], U, XL[:-1], UL))(
            jnp.arange(team.num_agents), XA, UA)
    else:
        copies = jnp.zeros(UA.shape[:2] + (0,), XL.dtype)
    UL, UA = model_controls(team, UL, UA)
    stage, terminal = tm.all_coupling(team, data, XL, UL, XA, UA)
    gl = XL[-1] - data.load.cost.x_ref[-1] if team.load_has_goal else jnp.zeros((0,), XL.dtype)
    if team.terminal_goal:
        ga = XA[:, -1] - data.agents.cost.x_ref[:, -1]
    else:
        ga = jnp.zeros((team.num_agents, 0), XL.dtype)
    ha, haN = tm.all_agent_local(team, data, XA, UA)
    hl, hlN = tm.load_local(team, data.env, XL, UL)
    return Duals(stage, terminal, gl, ga, copies, ha, haN, hl, hlN)


def max_abs(d: Duals):
    return jnp.max(jnp.stack([jnp.max(jnp.abs(a), initial=0.0) for a in d]))


def max_violation(c: Duals):
    """max |c| over the equalities and max(h, 0) over the inequalities. -> ()."""
    eq = [cons.violation_eq(getattr(c, f)) for f in EQUALITIES]
    ineq = [cons.violation_ineq(getattr(c, f)) for f in INEQUALITIES]
    return jnp.max(jnp.stack(eq + ineq))


def update_multipliers(lam: Duals, mu: Duals, c: Duals, lambda_max) -> Duals:
    """λ ← clip(λ + μc, ±λ_max) (equalities), clip(λ + μh, 0, λ_max) (inequalities)."""
    out = {f: cons.update_eq(getattr(lam, f), getattr(mu, f), getattr(c, f), lambda_max)
           for f in EQUALITIES}
    out.update({f: cons.update_ineq(getattr(lam, f), getattr(mu, f), getattr(c, f), lambda_max)
                for f in INEQUALITIES})
    return Duals(**out)


def dual_residual(mu: Duals, c: Duals, c_half: Duals):
    """max |μ∘(c − c_half)| over the coupling (equality) constraints. -> ()."""
    return jnp.max(jnp.stack([jnp.max(jnp.abs(getattr(mu, f) * (getattr(c, f) -
                                                                  getattr(c_half, f))),
                                      initial=0.0) for f in EQUALITIES]))


# --- subproblems --------------------------------------------------------------------------

class AgentData(NamedTuple):
    """One agent's subproblem. body: its BodyData; index: (); length: (); XL: (N, nxL),
    UL: (N-1, nuL) the load's latest trajectory; others: (b, N, d) every agent's positions of
    the previous outer iteration (separation); env: the Environment; lam, mu: its slice of
    the Duals (stage (N-1, nc), terminal (1,), goal (nx,) or (0,), ineq (N-1, na),
    ineq_N (naN,), copies (N-1, 2w)). Controls are the ADMM controls (with copies)."""

    body: BodyData
    index: jax.Array
    length: jax.Array
    XL: jax.Array
    UL: jax.Array
    others: jax.Array
    env: Any
    lam: tuple
    mu: tuple


@dataclasses.dataclass(frozen=True)
class AgentSubproblem:
    """min J_i + AL terms of agent i's coupling (and goal) constraints, the load fixed."""

    team: tm.Team

    def dynamics(self, d: AgentData, k, x, v):
        t = self.team
        # w: the load position, the agent's own copy of it or the load's latest trajectory
        u = v[: t.agent.nu]
        w = v[t.agent.nu:] if copy_width(t) else tm.agent_exogenous(t, d.XL[k])
        return integrators.discrete_step(t.agent, t.integrator, d.body.params, x, u, w, d.body.dt)

    def stage_residual(self, d: AgentData, k, x, v):
        t = self.team
        u = v[: t.agent.nu]
        c = tm.stage_coupling(t, d.length, d.index, x, u, d.XL[k], d.UL[k, : t.load.nu])
        parts = [t.agent_problem.stage_residual(d.body, k, x, u),
                 cons.eq_residual(c, d.lam[0][k], d.mu[0][k])]
        if copy_width(t):
            cp = copy_rows(t, d.index, x, v, d.XL[k], d.UL[k])
            parts.append(cons.eq_residual(cp, d.lam[5][k], d.mu[5][k]))
        if t.limits.any:
            h = envm.agent_stage(t.limits, d.env, t.agent, k, x, u, d.index, d.others[:, k])
            parts.append(cons.ineq_residual(h, d.lam[3][k], d.mu[3][k]))
        return jnp.concatenate(parts)

    def terminal_residual(self, d: AgentData, x):
        t = self.team
        c = tm.terminal_coupling(t, d.length, x, d.XL[-1])
        goal = x - d.body.cost.x_ref[-1] if t.terminal_goal else jnp.zeros((0,), x.dtype)
        parts = [t.agent_problem.terminal_residual(d.body, x),
                 cons.eq_residual(c, d.lam[1], d.mu[1]),
                 cons.eq_residual(goal, d.lam[2], d.mu[2])]
        if t.limits.any:
            h = envm.agent_terminal(t.limits, d.env, t.agent, x, d.index, d.others[:, -1])
            parts.append(cons.ineq_residual(h, d.lam[4], d.mu[4]))
        return jnp.concatenate(parts)

    def objective_constant(self, d: AgentData):
        return sum(cons.residual_constant(l, m) for l, m in zip(d.lam, d.mu))


class LoadData(NamedTuple):
    """The load's subproblem. body: its BodyData; lengths: (b,); XA: (b, N, nx),
    UA: (b, N-1, nu) the agents' latest trajectories; env: the Environment; lam, mu: Duals."""

    body: BodyData
    lengths: jax.Array
    XA: jax.Array
    UA: jax.Array
    env: Any
    lam: Duals
    mu: Duals


@dataclasses.dataclass(frozen=True)
class LoadSubproblem:
    """min J_L + AL terms of every coupling constraint (and its goal), the agents fixed."""

    team: tm.Team

    def dynamics(self, d: LoadData, k, x, v):
        t = self.team
        # w: the agents' positions, the load's copies of them or their latest trajectories
        u = v[: t.load.nu]
        w = v[t.load.nu:] if copy_width(t) else tm.load_exogenous(t, d.XA[:, k])
        return integrators.discrete_step(t.load, t.integrator, d.body.params, x, u, w, d.body.dt)

    def stage_residual(self, d: LoadData, k, x, v):
        t = self.team
        u = v[: t.load.nu]
        idx = jnp.arange(t.num_agents)
        c = jax.vmap(lambda i, ell, xa, ua: tm.stage_coupling(t, ell, i, xa, ua, x, u))(
            idx, d.lengths, d.XA[:, k], d.UA[:, k, : t.agent.nu])
        al = cons.eq_residual(c, d.lam.stage[:, k], d.mu.stage[:, k])
        parts = [t.load_problem.stage_residual(d.body, k, x, u), al.reshape(-1)]
        if copy_width(t):
            cp = jax.vmap(lambda i, xa, ua: copy_rows(t, i, xa, ua, x, v))(
                idx, d.XA[:, k], d.UA[:, k])
            parts.append(cons.eq_residual(cp, d.lam.copies[:, k], d.mu.copies[:, k]).reshape(-1))
        if t.limits.any:
            h = envm.load_stage(t.limits, d.env, t.load, k, x, u)
            parts.append(cons.ineq_residual(h, d.lam.load_ineq[k], d.mu.load_ineq[k]))
        return jnp.concatenate(parts)

    def terminal_residual(self, d: LoadData, x):
        t = self.team
        c = jax.vmap(lambda ell, xa: tm.terminal_coupling(t, ell, xa, x))(d.lengths, d.XA[:, -1])
        goal = x - d.body.cost.x_ref[-1] if t.load_has_goal else jnp.zeros((0,), x.dtype)
        parts = [t.load_problem.terminal_residual(d.body, x),
                 cons.eq_residual(c, d.lam.terminal, d.mu.terminal).reshape(-1),
                 cons.eq_residual(goal, d.lam.goal_load, d.mu.goal_load)]
        if t.limits.any:
            h = envm.load_terminal(t.limits, d.env, t.load, x)
            parts.append(cons.ineq_residual(h, d.lam.load_ineq_N, d.mu.load_ineq_N))
        return jnp.concatenate(parts)

    def objective_constant(self, d: LoadData):
        lam, mu = d.lam, d.mu
        return sum(cons.residual_constant(getattr(lam, f), getattr(mu, f))
                   for f in ("stage", "terminal", "goal_load", "copies", "load_ineq",
                             "load_ineq_N"))


# --- presolves: the load alone (RAL20), or the team carried rigidly ----------------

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
        act = jnp.broadcast_to(thrust[:, None] / 4, (b, 4))
        v0 = 7
    else:
        act, v0 = F, dim
    xa = d.agents.x0.at[:, :dim].set(x_load[None, :dim] + d.offsets)
    xa = xa.at[:, v0:v0 + dim].set(jnp.broadcast_to(x_load[None, dim:2 * dim], (b, dim)))
    return xa, jnp.concatenate([act, cable], axis=1)


@dataclasses.dataclass(frozen=True)
class TeamCarried(LoadAlone):
    """`LoadAlone` with the whole team's cost: the load's residuals and every agent's at the
    states and controls that carry it rigidly with the load (`carried_agents`). Its solution
    is the best rigid-formation motion of the team (for double integrators an exact team
    trajectory), so ADMM starts where the agents' costs have already shaped the load's path."""

    def stage_residual(self, d: LoadAloneData, k, x, u):
        xa, ua = carried_agents(self.team, d, x, u)
        ra = jax.vmap(lambda body, xi, ui: self.team.agent_problem.stage_residual(
            body, k, xi, ui))(d.agents.body, xa, ua)
        return jnp.concatenate([super().stage_residual(d, k, x, u), ra.reshape(-1)])

    def terminal_residual(self, d: LoadAloneData, x):
        xa, _ = carried_agents(self.team, d, x, jnp.zeros((self.team.load.nu,), x.dtype))
        ra = jax.vmap(self.team.agent_problem.terminal_residual)(d.agents.body, xa)
        return jnp.concatenate([super().terminal_residual(d, x), ra.reshape(-1)])


PRESOLVES = ("none", "load", "team")


def presolve_load(team: tm.Team, data: tm.TeamData, UL0, UA0, max_outer_iterations: int = 10,
                  cost: str = "load"):
    """Initial trajectories for ADMM: the load solved alone (`LoadAlone`, cost "load") or with
    the carried agents' costs (`TeamCarried`, cost "team"), the agents placed around it in the
    formation (positions and velocities of the load plus their offsets), their cable inputs set
    to the load's (and, for "team", their actuation to `carried_agents`' with level=True).
    -> (XL, XA), UL, UA."""
    offsets = data.x0_agents[:, : team.dim] - data.x0_load[None, : team.dim]
    problem = TeamCarried(team) if cost == "team" else LoadAlone(team)
    agents = CarriedAgents(data.agents, data.x0_agents)
    d = LoadAloneData(data.load, offsets, data.env, agents)
    pre = auglag.solve(problem, d, data.x0_load, UL0, auglag.Settings(constraint_tolerance=1e-6),
                       max_outer_iterations, 100)
    XA, UA = jax.vmap(lambda x, u: carried_agents(team, d, x, u, level=True))(
        pre.X[:-1], pre.U)
    XAN, _ = carried_agents(team, d, pre.X[-1], pre.U[-1])
    XA = jnp.concatenate([jnp.transpose(XA, (1, 0, 2)), XAN[:, None]], axis=1)
    UA = jnp.transpose(UA, (1, 0, 2))
    if cost != "team":  # the agents' own actuation guess is kept
        UA = UA.at[:, :, : team.agent.n_act].set(UA0[:, :, : team.agent.n_act])
    return (pre.X, XA), pre.U, UA


# --- the outer loop ------------------------------------------------------------------------

class Settings(NamedTuple):
    """Numbers of the ADMM solve (arrays; changing them does not recompile).

    dual_tolerance: stop needs dual ≤ dual_tolerance·max(1, max|λ|).
    inner_iterations / inner_first_iterations: iLQR caps per subproblem and outer iteration.
    newton_penalty_ratio: the initial penalty of the Newton rows (force or tension equality of
    each cable) is penalty_initial·ratio; every other row starts at penalty_initial.
    penalty_hold: the penalties stay at their initial values for this many outer iterations
    before the schedule changes them (see the module docstring).
    Adaptive penalty (schedule "adaptive"): if primal > balance·dual·scale, μ ← μ·adapt_factor;
    if dual > balance·primal·scale, μ ← μ/adapt_factor; at most max_penalty_changes times.
    """

    constraint_tolerance: Any = 1e-4
    dual_tolerance: Any = 1e-3
    penalty_initial: Any = 1.0
    penalty_scaling: Any = 10.0
    penalty_max: Any = 1e8
    newton_penalty_ratio: Any = 1.0
    penalty_hold: Any = 0
    lambda_max: Any = 1e8
    inner: ilqr.Settings = ilqr.Settings(cost_tolerance=1e-4)
    inner_iterations: Any = 100
    inner_first_iterations: Any = 100
    balance: Any = 10.0
    adapt_factor: Any = 2.0
    max_penalty_changes: Any = 20


class History(NamedTuple):
    """Per outer iteration (max_outer_iterations,), NaN past the end."""

    max_violation: jax.Array
    cost: jax.Array
    penalty: jax.Array
    primal_residual: jax.Array
    dual_residual: jax.Array
    cable_length_error: jax.Array
    inner_iterations: jax.Array


class Solution(NamedTuple):
    """XL: (N, nxL), UL: (N-1, nuL), XA: (b, N, nx), UA: (b, N-1, nu), cost: (),
    max_violation: () (distance in squared form), cable_length_error: () metres,
    primal_residual, dual_residual: (), status: (), outer_iterations: (),
    lam, mu: final Duals, history: History, iterates: (XL, XA) per outer iteration when stored."""

    XL: jax.Array
    UL: jax.Array
    XA: jax.Array
    UA: jax.Array
    cost: jax.Array
    max_violation: jax.Array
    cable_length_error: jax.Array
    primal_residual: jax.Array
    dual_residual: jax.Array
    status: jax.Array
    outer_iterations: jax.Array
    lam: Duals
    mu: Duals
    history: History
    iterates: Any


class State(NamedTuple):
    """The ADMM iterate between outer iterations (`init`, `step`, `finish`): the trajectories
    XL: (N, nxL), UL, XA: (b, N, nx), UA (ADMM controls, copies included), the Duals lam and
    mu, the last primal and dual residuals, penalty changes, outer iterations done, status
    (RUNNING until a stop), the preallocated History and the stored iterates (or None)."""

    XL: jax.Array
    UL: jax.Array
    XA: jax.Array
    UA: jax.Array
    lam: Duals
    mu: Duals
    primal: jax.Array
    dual: jax.Array
    changes: jax.Array
    outer: jax.Array
    status: jax.Array
    history: History
    iterates: Any


_progress_hook: Callable | None = None


def set_progress_hook(fn: Callable | None):
    """Register fn(iteration, max_violation, dual_residual, cost, penalty, XL, XA) (NumPy
    arguments), called after every outer iteration of solves run with progress=True."""
    global _progress_hook
    _progress_hook = fn


def _emit(*args):
    if _progress_hook is not None:
        _progress_hook(*args)


def _agent_data(team: tm.Team, data: tm.TeamData, XL, UL, XA, lam: Duals,
                mu: Duals) -> AgentData:
    """Every agent's subproblem data (leading axis b; the env and others shared)."""
    b = data.cable_length.shape[0]
    fields = ("stage", "terminal", "goal_agents", "agents_ineq", "agents_ineq_N", "copies")
    bcast = lambda a: jnp.broadcast_to(a, (b,) + a.shape)
    return AgentData(data.agents, jnp.arange(b), data.cable_length, bcast(XL), bcast(UL),
                     bcast(XA[:, :, : team.dim]), jax.tree.map(bcast, data.env),
                     tuple(getattr(lam, f) for f in fields),
                     tuple(getattr(mu, f) for f in fields))


def solve_agents(team, data, XL, UL, XA, lam, mu, UA, settings, cap, inner_max_iterations):
    """All agent subproblems as one vmapped iLQR call (XA: the agents' previous trajectories,
    seen by the separation constraints). -> ilqr.Solution with a leading b."""
    problem = AgentSubproblem(team)

    def one(d, x0, U0):
        return ilqr.solve(problem, d, x0, U0, settings.inner, inner_max_iterations, cap)

    return jax.vmap(one)(_agent_data(team, data, XL, UL, XA, lam, mu), data.x0_agents, UA)


def solve_load(team, data, XA, UA, lam, mu, UL, settings, cap, inner_max_iterations):
    """The load subproblem. -> ilqr.Solution."""
    d = LoadData(data.load, data.cable_length, XA, UA, data.env, lam, mu)
    return ilqr.solve(LoadSubproblem(team), d, data.x0_load, UL, settings.inner,
                      inner_max_iterations, cap)


def init(team: tm.Team, data: tm.TeamData, UL0, UA0, settings: Settings = Settings(),
         max_outer_iterations: int = 30, store_iterates: bool = False, X0=None,
         presolve: bool | str = False) -> State:
    """The state before the first outer iteration, from the initial controls UL0: (N-1, nuL),
    UA0: (b, N-1, nu).

    X0: None (the first subproblems see the joint rollout of the initial controls) or
    (XL0: (N, nxL), XA0: (b, N, nx)) initial trajectories seen instead; the initial controls
    remain the subproblems' warm starts.
    presolve: "none" (or False), "load" (or True: start from `presolve_load`, the load solved
    alone, the agents in formation around it) or "team" (the same with the carried agents'
    costs, `TeamCarried`). max_outer_iterations (static) sizes the histories.
    """
    presolve = {False: "none", True: "load"}.get(presolve, presolve)
    if presolve not in PRESOLVES:
        raise ValueError(f"presolve: must be one of {PRESOLVES}; got {presolve!r}")
    if presolve != "none":
        X0, UL0, UA0 = presolve_load(team, data, UL0, UA0, cost=presolve)
    XL0, XA0 = tm.simulate(team, data, UL0, UA0) if X0 is None else X0
    UL0, UA0 = extend_controls(team, UL0, UA0, XL0, XA0)
    c0 = constraint_values(team, data, XL0, UL0, XA0, UA0)
    dtype = XL0.dtype
    lam0 = jax.tree.map(jnp.zeros_like, c0)
    mu0 = jax.tree.map(lambda a: jnp.full_like(a, settings.penalty_initial), c0)
    newton = mu0.stage[..., :-1] * settings.newton_penalty_ratio  # the last column: distance
    mu0 = mu0._replace(stage=mu0.stage.at[..., :-1].set(newton))
    nan = jnp.full((max_outer_iterations,), jnp.nan, dtype)
    hist = History(nan, nan, nan, nan, nan, nan, jnp.zeros((max_outer_iterations,), jnp.int32))
    iterates = None
    if store_iterates:
        iterates = (jnp.zeros((max_outer_iterations,) + XL0.shape, dtype),
                    jnp.zeros((max_outer_iterations,) + XA0.shape, dtype))
    return State(XL0, UL0, XA0, UA0, lam0, mu0, max_violation(c0), jnp.asarray(jnp.inf, dtype),
                 jnp.int32(0), jnp.int32(0), jnp.int32(Status.RUNNING), hist, iterates)


def running(s: State):
    """Whether another outer iteration is due: status RUNNING and below the cap (the length
    of the histories). -> () bool."""
    return (s.status == Status.RUNNING) & (s.outer < s.history.cost.shape[0])


def step(team: tm.Team, data: tm.TeamData, s: State, settings: Settings = Settings(),
         order: str = "load_first", schedule: str = "geometric", inner_max_iterations: int = 100,
         progress: bool = False) -> State:
    """One outer iteration (the module docstring): both blocks, multipliers, penalties,
    residuals, stop test, history. A non-finite iteration keeps the previous trajectories
    and multipliers and sets status NONFINITE. Callers stop when `running(s)` is false."""
    cap = jnp.where(s.outer == 0, settings.inner_first_iterations, settings.inner_iterations)
    args = (settings, cap, inner_max_iterations)
    if order == "load_first":
        L = solve_load(team, data, s.XA, s.UA, s.lam, s.mu, s.UL, *args)
        A = solve_agents(team, data, L.X, L.U, s.XA, s.lam, s.mu, s.UA, *args)
        c_half = constraint_values(team, data, L.X, L.U, s.XA, s.UA)
    else:
        A = solve_agents(team, data, s.XL, s.UL, s.XA, s.lam, s.mu, s.UA, *args)
        L = solve_load(team, data, A.X, A.U, s.lam, s.mu, s.UL, *args)
        c_half = constraint_values(team, data, s.XL, s.UL, A.X, A.U)
    c = constraint_values(team, data, L.X, L.U, A.X, A.U)
    primal = max_violation(c)
    dual = dual_residual(s.mu, c, c_half)
    lam = update_multipliers(s.lam, s.mu, c, settings.lambda_max)
    lam_scale = jnp.maximum(1.0, max_abs(lam))
    if schedule == "geometric":
        factor = settings.penalty_scaling
        changes = s.changes
    else:
        allowed = s.changes < settings.max_penalty_changes
        grow = allowed & (primal > settings.balance * dual / lam_scale)
        shrink = allowed & ~grow & (dual / lam_scale > settings.balance * primal)
        factor = jnp.where(grow, settings.adapt_factor,
                           jnp.where(shrink, 1.0 / settings.adapt_factor, 1.0))
        changes = s.changes + (grow | shrink).astype(jnp.int32)
    held = s.outer + 1 < settings.penalty_hold
    factor = jnp.where(held, 1.0, factor)
    changes = jnp.where(held, s.changes, changes)
    mu = jax.tree.map(lambda m: jnp.minimum(m * factor, settings.penalty_max), s.mu)

    ul, ua = model_controls(team, L.U, A.U)
    cost = tm.team_cost(team, data, L.X, ul, A.X, ua)
    # a subproblem whose line search failed did not move: its zero dual residual is no
    # evidence of convergence
    inner_failed = (L.status == Status.LINE_SEARCH_FAILED) | \
        jnp.any(A.status == Status.LINE_SEARCH_FAILED)
    inner_nonfinite = (L.status == Status.NONFINITE) | jnp.any(A.status == Status.NONFINITE)
    finite = jnp.isfinite(cost) & jnp.isfinite(primal) & jnp.isfinite(dual) & \
        ~inner_nonfinite
    done = (primal <= settings.constraint_tolerance) & \
        (dual <= settings.dual_tolerance * lam_scale) & ~inner_failed
    status = jnp.where(done, Status.CONVERGED, Status.RUNNING)
    status = jnp.where(finite, status, Status.NONFINITE).astype(jnp.int32)
    pick = lambda new, old: jax.tree.map(lambda a, b: jnp.where(finite, a, b), new, old)
    i = s.outer
    h = s.history
    length_err = jnp.max(tm.cable_length_error(team, data, L.X, A.X))
    history = History(
        h.max_violation.at[i].set(primal), h.cost.at[i].set(cost),
        h.penalty.at[i].set(max_abs(s.mu)), h.primal_residual.at[i].set(primal),
        h.dual_residual.at[i].set(dual), h.cable_length_error.at[i].set(length_err),
        h.inner_iterations.at[i].set(L.iterations + jnp.max(A.iterations)),
    )
    its = s.iterates
    if its is not None:
        its = (its[0].at[i].set(L.X), its[1].at[i].set(A.X))
    if progress:
        jax.debug.callback(_emit, i, primal, dual, cost, max_abs(s.mu), L.X, A.X)
    XL, UL, XA, UA, lam, mu = pick((L.X, L.U, A.X, A.U, lam, mu),
                                   (s.XL, s.UL, s.XA, s.UA, s.lam, s.mu))
    return State(XL, UL, XA, UA, lam, mu, primal, dual, changes, i + 1, status, history, its)


def finish(team: tm.Team, data: tm.TeamData, s: State) -> Solution:
    """The Solution of a state: status MAX_ITERATIONS if still RUNNING, model controls, cost."""
    status = jnp.where(s.status == Status.RUNNING, Status.MAX_ITERATIONS, s.status)
    UL, UA = model_controls(team, s.UL, s.UA)
    cost = tm.team_cost(team, data, s.XL, UL, s.XA, UA)
    length_err = jnp.max(tm.cable_length_error(team, data, s.XL, s.XA))
    return Solution(s.XL, UL, s.XA, UA, cost, s.primal, length_err, s.primal, s.dual,
                    status.astype(jnp.int32), s.outer, s.lam, s.mu, s.history, s.iterates)


@functools.partial(jax.jit, static_argnames=("team", "order", "schedule", "max_outer_iterations",
                                             "inner_max_iterations", "store_iterates",
                                             "progress", "presolve"))
def solve(team: tm.Team, data: tm.TeamData, UL0, UA0, settings: Settings = Settings(),
          order: str = "load_first", schedule: str = "geometric", max_outer_iterations: int = 30,
          inner_max_iterations: int = 100, store_iterates: bool = False,
          progress: bool = False, X0=None, presolve: bool | str = False) -> Solution:
    """ADMM from the initial controls UL0: (N-1, nuL), UA0: (b, N-1, nu): `init`, then `step`
    in one `lax.while_loop` while `running`, then `finish` (X0, presolve: see `init`)."""
    s = init(team, data, UL0, UA0, settings, max_outer_iterations, store_iterates, X0, presolve)
    body = functools.partial(step, team, data, settings=settings, order=order,
                             schedule=schedule, inner_max_iterations=inner_max_iterations,
                             progress=progress)
    return finish(team, data, lax.while_loop(running, body, s))
