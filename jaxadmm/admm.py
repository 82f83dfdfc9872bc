"""ADMM over the bodies of a team: the load and the b agents solve their own iLQR problems.

Augmented Lagrangian of the coupling constraints c (see `team.py`), one multiplier λ and
penalty μ per constraint and knot:  L_A = Σ_bodies J + Σ_k [λ_kᵀ c_k + ½ c_kᵀ diag(μ_k) c_k].
One outer iteration (order "load_first", R19 Algorithm 1):

1. the load minimises L_A over its own controls, the agents held at their latest trajectories;
2. all agents minimise L_A over their own controls against the new load: one `vmap`ped iLQR
   call (agents couple only through the load, so this equals solving them one after another);
3. λ ← clip(λ + μ∘c, ±λ_max); μ ← min(φμ, μ_max) (or residual balancing, see `Settings`).

Order "agents_first" (R19 Algorithm 2, "parallel") solves the agents against the previous load
first. Primal residual: max|c|. Dual residual (Boyd et al., in constraint space): the change of
the constraint values caused by the second block's update, μ∘(c(B1⁺, B2⁺) − c(B1⁺, B2)).
Stop when both are below their tolerances. Inner solves are warm-started and capped (inexact);
the first outer iteration may have a larger cap. The loop is one `lax.while_loop` with
preallocated histories.
"""

from __future__ import annotations

import dataclasses
import functools
from typing import Any, Callable, NamedTuple

import jax
import jax.numpy as jnp
from jax import lax

from jaxadmm import constraints as cons
from jaxadmm import ilqr, integrators
from jaxadmm import team as tm
from jaxadmm.body_problem import BodyData
from jaxadmm.status import Status


class Duals(NamedTuple):
    """Multipliers (or penalties) of the team's constraints.

    stage: (b, N-1, nc) coupling at stage knots, terminal: (b, 1) terminal distance,
    goal_load: (nxL,) or (0,), goal_agents: (b, nx) or (b, 0) local terminal goals.
    """

    stage: jax.Array
    terminal: jax.Array
    goal_load: jax.Array
    goal_agents: jax.Array


def constraint_values(team: tm.Team, data: tm.TeamData, XL, UL, XA, UA) -> Duals:
    """Every constraint value of the team in the Duals layout."""
    stage, terminal = tm.all_coupling(team, data, XL, UL, XA, UA)
    if team.terminal_goal:
        gl = XL[-1] - data.load.cost.x_ref[-1]
        ga = XA[:, -1] - data.agents.cost.x_ref[:, -1]
    else:
        gl = jnp.zeros((0,), XL.dtype)
        ga = jnp.zeros((team.num_agents, 0), XL.dtype)
    return Duals(stage, terminal, gl, ga)


def max_abs(d: Duals):
    return jnp.max(jnp.stack([jnp.max(jnp.abs(a), initial=0.0) for a in d]))


# --- subproblems --------------------------------------------------------------------------

class AgentData(NamedTuple):
    """One agent's subproblem. body: its BodyData; index: (); length: (); XL: (N, nxL),
    UL: (N-1, nuL) the load's latest trajectory; lam, mu: its slice of the Duals
    (stage (N-1, nc), terminal (1,), goal (nx,) or (0,))."""

    body: BodyData
    index: jax.Array
    length: jax.Array
    XL: jax.Array
    UL: jax.Array
    lam: tuple
    mu: tuple


@dataclasses.dataclass(frozen=True)
class AgentSubproblem:
    """min J_i + AL terms of agent i's coupling (and goal) constraints, the load fixed."""

    team: tm.Team

    def dynamics(self, d: AgentData, k, x, u):
        t = self.team
        w = tm.agent_exogenous(t, d.XL[k])
        return integrators.discrete_step(t.agent, t.integrator, d.body.params, x, u, w, d.body.dt)

    def stage_residual(self, d: AgentData, k, x, u):
        t = self.team
        c = tm.stage_coupling(t, d.length, d.index, x, u, d.XL[k], d.UL[k])
        return jnp.concatenate([t.agent_problem.stage_residual(d.body, k, x, u),
                                cons.eq_residual(c, d.lam[0][k], d.mu[0][k])])

    def terminal_residual(self, d: AgentData, x):
        t = self.team
        c = tm.terminal_coupling(t, d.length, x, d.XL[-1])
        goal = x - d.body.cost.x_ref[-1] if t.terminal_goal else jnp.zeros((0,), x.dtype)
        return jnp.concatenate([t.agent_problem.terminal_residual(d.body, x),
                                cons.eq_residual(c, d.lam[1], d.mu[1]),
                                cons.eq_residual(goal, d.lam[2], d.mu[2])])

    def objective_constant(self, d: AgentData):
        return sum(cons.residual_constant(l, m) for l, m in zip(d.lam, d.mu))


class LoadData(NamedTuple):
    """The load's subproblem. body: its BodyData; lengths: (b,); XA: (b, N, nx),
    UA: (b, N-1, nu) the agents' latest trajectories; lam, mu: Duals."""

    body: BodyData
    lengths: jax.Array
    XA: jax.Array
    UA: jax.Array
    lam: Duals
    mu: Duals


@dataclasses.dataclass(frozen=True)
class LoadSubproblem:
    """min J_L + AL terms of every coupling constraint (and its goal), the agents fixed."""

    team: tm.Team

    def dynamics(self, d: LoadData, k, x, u):
        t = self.team
        w = tm.load_exogenous(t, d.XA[:, k])
        return integrators.discrete_step(t.load, t.integrator, d.body.params, x, u, w, d.body.dt)

    def stage_residual(self, d: LoadData, k, x, u):
        t = self.team
        idx = jnp.arange(t.num_agents)
        c = jax.vmap(lambda i, ell, xa, ua: tm.stage_coupling(t, ell, i, xa, ua, x, u))(
            idx, d.lengths, d.XA[:, k], d.UA[:, k])
        al = cons.eq_residual(c, d.lam.stage[:, k], d.mu.stage[:, k])
        return jnp.concatenate([t.load_problem.stage_residual(d.body, k, x, u), al.reshape(-1)])

    def terminal_residual(self, d: LoadData, x):
        t = self.team
        c = jax.vmap(lambda ell, xa: tm.terminal_coupling(t, ell, xa, x))(d.lengths, d.XA[:, -1])
        goal = x - d.body.cost.x_ref[-1] if t.terminal_goal else jnp.zeros((0,), x.dtype)
        return jnp.concatenate([t.load_problem.terminal_residual(d.body, x),
                                cons.eq_residual(c, d.lam.terminal, d.mu.terminal).reshape(-1),
                                cons.eq_residual(goal, d.lam.goal_load, d.mu.goal_load)])

    def objective_constant(self, d: LoadData):
        lam, mu = d.lam, d.mu
        return (cons.residual_constant(lam.stage, mu.stage)
                + cons.residual_constant(lam.terminal, mu.terminal)
                + cons.residual_constant(lam.goal_load, mu.goal_load))


# --- the outer loop ------------------------------------------------------------------------

class Settings(NamedTuple):
    """Numbers of the ADMM solve (arrays; changing them does not recompile).

    dual_tolerance: stop needs dual ≤ dual_tolerance·max(1, max|λ|).
    inner_iterations / inner_first_iterations: iLQR caps per subproblem and outer iteration.
    Adaptive penalty (schedule "adaptive"): if primal > balance·dual·scale, μ ← μ·adapt_factor;
    if dual > balance·primal·scale, μ ← μ/adapt_factor; at most max_penalty_changes times.
    """

    constraint_tolerance: Any = 1e-4
    dual_tolerance: Any = 1e-3
    penalty_initial: Any = 1.0
    penalty_scaling: Any = 10.0
    penalty_max: Any = 1e8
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


class _State(NamedTuple):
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


def _agent_data(data: tm.TeamData, XL, UL, lam: Duals, mu: Duals) -> AgentData:
    b = data.cable_length.shape[0]
    return AgentData(data.agents, jnp.arange(b), data.cable_length,
                     jnp.broadcast_to(XL, (b,) + XL.shape), jnp.broadcast_to(UL, (b,) + UL.shape),
                     (lam.stage, lam.terminal, lam.goal_agents),
                     (mu.stage, mu.terminal, mu.goal_agents))


def solve_agents(team, data, XL, UL, lam, mu, UA, settings, cap, inner_max_iterations):
    """All agent subproblems as one vmapped iLQR call. -> ilqr.Solution with a leading b."""
    problem = AgentSubproblem(team)

    def one(d, x0, U0):
        return ilqr.solve(problem, d, x0, U0, settings.inner, inner_max_iterations, cap)

    return jax.vmap(one)(_agent_data(data, XL, UL, lam, mu), data.x0_agents, UA)


def solve_load(team, data, XA, UA, lam, mu, UL, settings, cap, inner_max_iterations):
    """The load subproblem. -> ilqr.Solution."""
    d = LoadData(data.load, data.cable_length, XA, UA, lam, mu)
    return ilqr.solve(LoadSubproblem(team), d, data.x0_load, UL, settings.inner,
                      inner_max_iterations, cap)


@functools.partial(jax.jit, static_argnames=("team", "order", "schedule", "max_outer_iterations",
                                             "inner_max_iterations", "store_iterates",
                                             "progress"))
def solve(team: tm.Team, data: tm.TeamData, UL0, UA0, settings: Settings = Settings(),
          order: str = "load_first", schedule: str = "geometric", max_outer_iterations: int = 30,
          inner_max_iterations: int = 100, store_iterates: bool = False,
          progress: bool = False) -> Solution:
    """ADMM from the initial controls UL0: (N-1, nuL), UA0: (b, N-1, nu)."""
    XL0, XA0 = tm.simulate(team, data, UL0, UA0)
    c0 = constraint_values(team, data, XL0, UL0, XA0, UA0)
    dtype = XL0.dtype
    lam0 = jax.tree.map(jnp.zeros_like, c0)
    mu0 = jax.tree.map(lambda a: jnp.full_like(a, settings.penalty_initial), c0)
    nan = jnp.full((max_outer_iterations,), jnp.nan, dtype)
    hist = History(nan, nan, nan, nan, nan, nan, jnp.zeros((max_outer_iterations,), jnp.int32))
    iterates = None
    if store_iterates:
        iterates = (jnp.zeros((max_outer_iterations,) + XL0.shape, dtype),
                    jnp.zeros((max_outer_iterations,) + XA0.shape, dtype))
    init = _State(XL0, UL0, XA0, UA0, lam0, mu0, max_abs(c0), jnp.asarray(jnp.inf, dtype),
                  jnp.int32(0), jnp.int32(0), jnp.int32(Status.RUNNING), hist, iterates)

    def cond(s):
        return (s.status == Status.RUNNING) & (s.outer < max_outer_iterations)

    def body(s: _State):
        cap = jnp.where(s.outer == 0, settings.inner_first_iterations, settings.inner_iterations)
        args = (settings, cap, inner_max_iterations)
        if order == "load_first":
            L = solve_load(team, data, s.XA, s.UA, s.lam, s.mu, s.UL, *args)
            A = solve_agents(team, data, L.X, L.U, s.lam, s.mu, s.UA, *args)
            c_half = constraint_values(team, data, L.X, L.U, s.XA, s.UA)
        else:
            A = solve_agents(team, data, s.XL, s.UL, s.lam, s.mu, s.UA, *args)
            L = solve_load(team, data, A.X, A.U, s.lam, s.mu, s.UL, *args)
            c_half = constraint_values(team, data, s.XL, s.UL, A.X, A.U)
        c = constraint_values(team, data, L.X, L.U, A.X, A.U)
        primal = max_abs(c)
        dual = max_abs(jax.tree.map(lambda m, a, h: m * (a - h), s.mu, c, c_half))
        lam = jax.tree.map(lambda l, m, v: cons.update_eq(l, m, v, settings.lambda_max),
                           s.lam, s.mu, c)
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
        mu = jax.tree.map(lambda m: jnp.minimum(m * factor, settings.penalty_max), s.mu)

        cost = tm.team_cost(team, data, L.X, L.U, A.X, A.U)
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
        keep = finite
        pick = lambda new, old: jax.tree.map(lambda a, b: jnp.where(keep, a, b), new, old)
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
        if store_iterates:
            its = (its[0].at[i].set(L.X), its[1].at[i].set(A.X))
        if progress:
            jax.debug.callback(_emit, i, primal, dual, cost, max_abs(s.mu), L.X, A.X)
        new = _State(L.X, L.U, A.X, A.U, lam, mu, primal, dual, changes, i + 1, status, history,
                     its)
        kept = pick((new.XL, new.UL, new.XA, new.UA, new.lam, new.mu),
                    (s.XL, s.UL, s.XA, s.UA, s.lam, s.mu))
        return new._replace(XL=kept[0], UL=kept[1], XA=kept[2], UA=kept[3], lam=kept[4],
                            mu=kept[5])

    s = lax.while_loop(cond, body, init)
    status = jnp.where(s.status == Status.RUNNING, Status.MAX_ITERATIONS, s.status)
    cost = tm.team_cost(team, data, s.XL, s.UL, s.XA, s.UA)
    length_err = jnp.max(tm.cable_length_error(team, data, s.XL, s.XA))
    return Solution(s.XL, s.UL, s.XA, s.UA, cost, s.primal, length_err, s.primal, s.dual,
                    status.astype(jnp.int32), s.outer, s.lam, s.mu, s.history, s.iterates)

