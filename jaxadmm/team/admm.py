"""ADMM over the bodies of a team: the load and the b agents solve their own iLQR problems.

Augmented Lagrangian of the coupling constraints c (see `model.py`), one multiplier λ and
penalty μ per constraint and knot:  L_A = Σ_bodies J + Σ_k [λ_kᵀ c_k + ½ c_kᵀ diag(μ_k) c_k].
One outer iteration (order "load_first", R19 Algorithm 1):

1. the load minimises L_A over its own controls, the agents held at their latest trajectories;
2. all agents minimise L_A over their own controls against the new load: one `vmap`ped iLQR
   call (agents couple only through the load, so this equals solving them one after another);
3. λ ← clip(λ + μ∘c, ±λ_max); μ ← min(φμ, μ_max) (or residual balancing, see `Settings`).

Penalties. The bodies are stiffly coupled (rigid cable lengths, equal and opposite forces),
and a large μ makes each block cling to the other's last iterate: ADMM then becomes primal
feasible in a few iterations and creeps toward stationarity, its inner solves stalled. With
small penalties the multipliers move the bodies to the optimum quickly, but feasibility is
slow. Hence `penalty_hold`: outer iterations at small initial penalties (the Newton rows, the
stiffest coupling, smaller still: `newton_penalty_ratio`), then the geometric growth to
feasibility from multipliers that are already close. The first knot's coupling rows (the
Newton, alignment and pull rows between the fixed initial states, linear in the two blocks'
controls alone) carry the split's slowest mode: from the second outer iteration on, their
penalties are `first_knot_penalty_ratio` times the second knot's (`first_knot_profile`; the
first outer iteration, the long warm-up solve from the initial guess, keeps them uniform).

Order "agents_first" (R19 Algorithm 2, "parallel") solves the agents against the previous load
first. Primal residual: max|c|. Dual residual (Boyd et al., in constraint space): the change of
the constraint values caused by the second block's update, μ∘(c(B1⁺, B2⁺) − c(B1⁺, B2)).
A second-block inner solve that stops as converged has declined a last step within its own
tolerance; the block takes it where it does not raise the subproblem's objective
(`ilqr.take_declined_step`, one rollout), so that B2⁺ is its subproblem's minimiser to second
order and a block that stopped without moving does not read as a zero dual residual. Stop
when both are below their tolerances. Inner solves are warm-started and capped (inexact); the
first outer iteration may have a larger cap. The outer loop is `core.loop`'s (one
`lax.while_loop`, preallocated histories, the status, non-finite iterations), over the pieces
`init` -> `step` (while `running`) -> `finish`, which callers may also drive one outer
iteration at a time (the refill scheduler of `jaxadmm.app.batch.schedulers`). Progress:
`solve(..., progress=fn)` calls fn on the host after every outer iteration (a host callback
compiled in only then).

Local constraints of each body (`environment.py`: thrust, floor, ceiling, obstacles, taut
cables, separation against the other agents' previous trajectories) are inequality terms of
the same augmented Lagrangian, in that body's subproblem only. For the tension model,
`team.position_copies` adds position copies (`copies.py`); without them, coordination
"sensitivity" gives the agents the load's sensitivity to their positions (`sensitivity.py`).
`presolve="load"` starts from the load solved alone, `presolve="team"` from the best
rigid-formation motion of the whole team (`presolve_load`).

Acceleration (`init`'s anderson_memory > 0, coordination "none"): the outer iteration is a
fixed-point map x ↦ f(x) of x = (the second block's trajectories, λ); from outer iteration
anderson_start on, the next one starts from the Anderson extrapolation of the latest points
(`anderson.py`), kept only while the outer iterations from extrapolated points do not do worse
than the plain iterates before them (`_accelerated`). Stops are judged at the outer
iterations' own results, never at an extrapolated point.
"""

from __future__ import annotations

import functools
from collections.abc import Callable
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
from jax.flatten_util import ravel_pytree

from jaxadmm.core import ilqr, loop
from jaxadmm.core.status import Status, counts
from jaxadmm.team import anderson
from jaxadmm.team import model as tm
from jaxadmm.team import sensitivity as sens
from jaxadmm.team.copies import extend_controls, model_controls
from jaxadmm.team.duals import (
    Duals,
    constraint_values,
    coupling_penalty,
    dual_residual,
    dual_scale,
    max_violation,
    update_multipliers,
)
from jaxadmm.team.presolve import AGENT_STARTS, PRESOLVES, presolve_load
from jaxadmm.team.subproblems import solve_agents, solve_load


class Settings(NamedTuple):
    """Numbers of the ADMM solve (arrays; changing them does not recompile). The defaults are
    the application's (`jaxadmm.app.config`'s solver section): small penalties held for 50
    outer iterations, the Newton rows at 0.03 of the others (the application resolves this
    ratio by cable model: `Config.newton_ratio`), then ×1.1 per iteration to 1000.

    dual_tolerance: stop needs dual ≤ dual_tolerance·max(1, max|λ|) (the coupling rows'
    multipliers, `duals.dual_scale`).
    inner_iterations / inner_first_iterations: iLQR caps per subproblem and outer iteration.
    newton_penalty_ratio: the initial penalty of the Newton rows (force or tension equality of
    each cable) is penalty_initial·ratio.
    distance_penalty_ratio: the initial penalty of the cable-distance rows (the stage rows'
    last column and the terminal distance) is penalty_initial·ratio.
    goal_penalty_ratio: the initial penalty of the bodies' terminal goal rows (x_N = x_goal,
    `terminal_goal` or `load_goal`) is penalty_initial·ratio; every other row starts at
    penalty_initial.
    first_knot_penalty_ratio: from the second outer iteration on, the first knot's coupling
    rows (stage, alignment, pull) have this times the second knot's penalty
    (`first_knot_profile`).
    penalty_hold: the penalties stay at their initial values for this many outer iterations
    before the schedule changes them (see the module docstring).
    Adaptive penalty (schedule "adaptive"): if primal > balance·dual·scale, μ ← μ·adapt_factor;
    if dual > balance·primal·scale, μ ← μ/adapt_factor; at most max_penalty_changes times.
    Sensitivity coordination (`sensitivity.py`; only with coordination "sensitivity"): the
    initial penalty sensitivity_penalty_initial instead of penalty_initial (`initial_penalty`),
    the proximal weight s₀ = sensitivity_weight, the load's sensitivity in the agents'
    objectives from outer iteration sensitivity_start on, the geometric growth
    sensitivity_penalty_scaling instead of penalty_scaling; back to the iterate of the start
    and plain ADMM when the max violation exceeds sensitivity_fallback times its lowest value
    (`Guard`).
    """

    constraint_tolerance: Any = 1e-4
    dual_tolerance: Any = 1e-3
    penalty_initial: Any = 1e-2
    penalty_scaling: Any = 1.1
    penalty_max: Any = 1000.0
    newton_penalty_ratio: Any = 0.03
    distance_penalty_ratio: Any = 1.0
    goal_penalty_ratio: Any = 1.0
    first_knot_penalty_ratio: Any = 1.0
    penalty_hold: Any = 50
    lambda_max: Any = 1e8
    inner: ilqr.Settings = ilqr.Settings(cost_tolerance=1e-6)
    inner_iterations: Any = 100
    inner_first_iterations: Any = 100
    balance: Any = 10.0
    adapt_factor: Any = 2.0
    max_penalty_changes: Any = 20
    sensitivity_penalty_initial: Any = 3e-3
    sensitivity_weight: Any = 0.3
    sensitivity_start: Any = 40
    sensitivity_penalty_scaling: Any = 1.05
    sensitivity_fallback: Any = 100.0
    anderson_start: Any = 20
    anderson_guard: Any = 1.5


class History(NamedTuple):
    """Per outer iteration (max_outer_iterations,), NaN past the end (inner_iterations: int32,
    zero past the end): max_violation (= primal_residual), cost, penalty (the largest μ of
    the coupling rows the iteration used, `duals.coupling_penalty`), primal_residual,
    dual_residual, cable_length_error (metres), inner_iterations (the load's plus the slowest
    agent's iLQR passes), inner_statuses:
    (len(Status),) int32 how many of the 1 + b subproblem solves ended with each `Status`."""

    max_violation: jax.Array
    cost: jax.Array
    penalty: jax.Array
    primal_residual: jax.Array
    dual_residual: jax.Array
    cable_length_error: jax.Array
    inner_iterations: jax.Array
    inner_statuses: jax.Array


class Solution(NamedTuple):
    """XL: (N, nxL), UL: (N-1, nuL), XA: (b, N, nx), UA: (b, N-1, nu), cost: (),
    max_violation: () (distance in squared form), cable_length_error: () metres,
    primal_residual, dual_residual: () of the last outer iteration, status: (),
    outer_iterations: (), lam, mu: final Duals, history: History, iterates: (XL (K, N, nxL),
    XA (K, b, N, nx)) per outer iteration when stored (zero past the end), else None,
    presolve_status: () the presolve's `Status` (CONVERGED without one), dual_scale: () the
    scale of the dual stop test at the returned multipliers (`duals.dual_scale`), fallback: ()
    int32 the outer iteration at which the sensitivity coordination fell back to plain ADMM
    (−1: it did not, or no coordination; `Guard`)."""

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
    presolve_status: jax.Array
    dual_scale: jax.Array
    fallback: jax.Array


class Guard(NamedTuple):
    """The fallback of coordination "sensitivity" (`sensitivity.py`): saved: (XL, UL, XA, UA,
    lam, mu, primal, dual) the iterate at the start of outer iteration sensitivity_start (the
    first with the load's sensitivity), lowest: () the lowest max violation after an outer
    iteration so far, at: () int32 the outer iteration that fell back (−1: none yet)."""

    saved: tuple
    lowest: jax.Array
    at: jax.Array


class Accel(NamedTuple):
    """The safeguarded Anderson acceleration of the outer iteration (`_accelerated`):
    memory: `anderson.Memory` of the points x = (the second block's trajectories, λ)
    flattened, fallback: (XL, UL, XA, UA, lam, primal, dual) the plain iterate to go back to
    when an extrapolated point is rejected, residual: () ‖f(x) − x‖₂ of the point before the
    current one, extrapolated: () bool whether the current iterate is an extrapolated point,
    cap: () int32 the outer iteration cap (the last outer iteration never extrapolates)."""

    memory: anderson.Memory
    fallback: tuple
    residual: jax.Array
    extrapolated: jax.Array
    cap: jax.Array


class Iterate(NamedTuple):
    """The ADMM iterate: the trajectories XL: (N, nxL), UL: (N-1, nuL(+b·w)), XA: (b, N, nx),
    UA: (b, N-1, nu(+w)) (ADMM controls, copies included), the Duals lam and mu, primal,
    dual: () the residuals after the latest outer iteration (before the first: max violation
    of the initial trajectories, ∞), changes: () int32 adaptive penalty changes so far,
    presolve_status: () int32 the presolve's `Status` (CONVERGED without a presolve), guard:
    `Guard` with coordination "sensitivity", else None; accel: `Accel` with Anderson
    acceleration (`init`'s anderson_memory), else None."""

    XL: jax.Array
    UL: jax.Array
    XA: jax.Array
    UA: jax.Array
    lam: Duals
    mu: Duals
    primal: jax.Array
    dual: jax.Array
    changes: jax.Array
    presolve_status: jax.Array
    guard: Any = None
    accel: Any = None


class Trace(NamedTuple):
    """What the loop records per outer iteration: history: History; iterates: (XL, XA) buffers
    (K, N, nxL), (K, b, N, nx) when stored, else None."""

    history: History
    iterates: Any


class State(loop.Loop):
    """The ADMM loop between outer iterations (`init`, `step`, `finish`): state: `Iterate`,
    history: `Trace`, iteration: () outer iterations done (also `outer`), status: () RUNNING
    until a stop."""

    __slots__ = ()

    @property
    def outer(self):
        """Outer iterations done. -> () int32."""
        return self.iteration


def initial_penalty(settings: Settings, coordination: str = "none"):
    """μ₀ of every row but the Newton and distance rows (those get μ₀ times their ratios):
    penalty_initial, or sensitivity_penalty_initial under coordination "sensitivity"
    (static). -> ()."""
    if coordination == "sensitivity":
        return settings.sensitivity_penalty_initial
    return settings.penalty_initial


def initial_penalties(settings: Settings, c, coordination: str = "none"):
    """μ₀ of every row, shaped like the constraint values c (`Duals`): `initial_penalty`, the
    Newton rows (the stage rows but the last column) times newton_penalty_ratio, the distance
    rows (the stage rows' last column, the terminal distance) times distance_penalty_ratio,
    the terminal goal rows (goal_load, goal_agents) times goal_penalty_ratio."""
    mu0 = jax.tree.map(lambda a: jnp.full_like(a, initial_penalty(settings, coordination)), c)
    stage = mu0.eq.stage
    stage = stage.at[..., :-1].set(stage[..., :-1] * settings.newton_penalty_ratio)
    stage = stage.at[..., -1].set(stage[..., -1] * settings.distance_penalty_ratio)
    terminal = mu0.eq.terminal * settings.distance_penalty_ratio
    goal_load = mu0.eq.goal_load * settings.goal_penalty_ratio
    goal_agents = mu0.eq.goal_agents * settings.goal_penalty_ratio
    return mu0._replace(
        eq=mu0.eq._replace(
            stage=stage, terminal=terminal, goal_load=goal_load, goal_agents=goal_agents
        )
    )


def first_knot_profile(mu, settings: Settings):
    """mu (`Duals`) with the first stage knot (axis 1) of the coupling rows stage (b, N-1, nc),
    align (b, N-1, na) and pull (b, N-1, 1) set to first_knot_penalty_ratio times the second
    knot's (unchanged with a single stage knot)."""

    def at0(a):
        if a.shape[1] < 2:
            return a
        return a.at[:, :1].set(a[:, 1:2] * settings.first_knot_penalty_ratio)

    e, h = mu.eq, mu.ineq
    return mu._replace(
        eq=e._replace(stage=at0(e.stage), align=at0(e.align)), ineq=h._replace(pull=at0(h.pull))
    )


def init(
    team: tm.Team,
    data: tm.TeamData,
    UL0,
    UA0,
    settings: Settings = Settings(),
    max_outer_iterations: int = 30,
    store_iterates: bool = False,
    X0=None,
    presolve: bool | str = False,
    duals=None,
    coordination: str = "none",
    anderson_memory: int = 0,
    agent_start: str = "rollout",
) -> State:
    """The state before the first outer iteration, from the initial controls UL0: (N-1, nuL),
    UA0: (b, N-1, nu).

    X0: None (the first subproblems see the joint rollout of the initial controls) or
    (XL0: (N, nxL), XA0: (b, N, nx)) initial trajectories seen instead; the initial controls
    remain the subproblems' warm starts.
    presolve: "none" (or False), "load" (or True: start from `presolve_load`, the load solved
    alone, the agents in formation around it) or "team" (the same with the carried agents'
    costs, `TeamCarried`). agent_start (static): the agents' start after a presolve,
    "rollout" or "tracking" (`presolve_load`'s). max_outer_iterations (static) sizes the
    histories.
    duals: None (multipliers 0, the initial penalties of `settings`) or (lam, mu): `Duals` to
    start from (a warm start: `receding.shift_duals` of an earlier plan's).
    coordination (static): that of `step` ("sensitivity" carries its `Guard`).
    anderson_memory (static): 0 (plain ADMM) or m ≥ 1, the memory of the Anderson
    acceleration (`Accel`; coordination "none" only). The order the state is stepped with
    must stay that of the first `step` (it fixes which block's trajectories are accelerated).
    """
    if anderson_memory and coordination != "none":
        raise ValueError(f"anderson_memory: needs coordination 'none', got {coordination!r}")
    if anderson_memory < 0:
        raise ValueError(f"anderson_memory: must be >= 0, got {anderson_memory}")
    presolve = {False: "none", True: "load"}.get(presolve, presolve)
    if presolve not in PRESOLVES:
        raise ValueError(f"presolve: must be one of {PRESOLVES}; got {presolve!r}")
    if agent_start not in AGENT_STARTS:
        raise ValueError(f"agent_start: must be one of {AGENT_STARTS}; got {agent_start!r}")
    presolve_status = jnp.int32(Status.CONVERGED)  # no presolve: nothing failed
    if presolve != "none":
        X0, UL0, UA0, presolve_status = presolve_load(
            team, data, UL0, UA0, cost=presolve, agent_start=agent_start
        )
    XL0, XA0 = tm.simulate(team, data, UL0, UA0) if X0 is None else X0
    UL0, UA0 = extend_controls(team, UL0, UA0, XL0, XA0)
    c0 = constraint_values(team, data, XL0, UL0, XA0, UA0)
    dtype = XL0.dtype
    lam0 = jax.tree.map(jnp.zeros_like, c0)
    mu0 = initial_penalties(settings, c0, coordination)
    if duals is not None:
        lam0, mu0 = (jax.tree.map(lambda a, b: jnp.asarray(a, b.dtype), d, c0) for d in duals)
    scalar = jax.ShapeDtypeStruct((), dtype)
    history = loop.buffers(
        History(
            *[scalar] * 6,
            jax.ShapeDtypeStruct((), jnp.int32),
            jax.ShapeDtypeStruct((len(Status),), jnp.int32),
        ),
        max_outer_iterations,
    )
    iterates = None
    if store_iterates:
        iterates = loop.buffers((XL0, XA0), max_outer_iterations, fill=0.0)
    primal0, dual0 = max_violation(c0), jnp.asarray(jnp.inf, dtype)
    guard = None
    if coordination == "sensitivity":
        saved = (XL0, UL0, XA0, UA0, lam0, mu0, primal0, dual0)
        guard = Guard(saved, jnp.asarray(jnp.inf, dtype), jnp.int32(-1))
    state = Iterate(
        XL0,
        UL0,
        XA0,
        UA0,
        lam0,
        mu0,
        primal0,
        dual0,
        jnp.int32(0),
        jnp.asarray(presolve_status, jnp.int32),
        guard,
    )
    if anderson_memory:
        # the memory fits either order's point (`_point` pads the smaller one with zeros)
        n = max(_point("load_first", state, 0)[0].size, _point("agents_first", state, 0)[0].size)
        accel = Accel(
            anderson.init(anderson_memory, n, dtype),
            _fields(state),
            jnp.asarray(jnp.inf, dtype),
            jnp.asarray(False),
            jnp.int32(max_outer_iterations),
        )
        state = state._replace(accel=accel)
    return State(*loop.init(state, Trace(history, iterates)))


def running(s: State):
    """Whether another outer iteration is due: status RUNNING and below the cap (the length
    of the histories). -> () bool."""
    return loop.running(s)


def _coordinated(team, data, settings, args, mesh, s, i):
    """The load's and the agents' solves of one load-first outer iteration with the
    sensitivity terms (`sensitivity.py`). -> (L, A) ilqr.Solutions."""
    n, b = team.dim, team.num_agents
    off = s.guard.at >= 0  # fallen back: plain ADMM's subproblems (both terms zero)
    w = sens.proximal_weight(
        settings.sensitivity_weight, coupling_penalty(s.mu), settings.sensitivity_penalty_initial
    )
    w = jnp.where(off, 0.0, w)
    zero = jnp.zeros_like(s.XL[:, :n])
    L = solve_load(
        team,
        data,
        s.XA,
        s.UA,
        s.lam,
        s.mu,
        s.UL,
        *args,
        problem=sens.ProximalLoad(team),
        extra=(zero, s.XL[:, :n], w),
    )
    G = sens.load_sensitivity(team, data, s.XA, s.UA, s.lam, s.mu, L.U)
    G = G * ((i >= settings.sensitivity_start) & ~off).astype(G.dtype)
    extra = (G, s.XA[:, :, :n], jnp.full((b,), w))
    A = solve_agents(
        team,
        data,
        L.X,
        L.U,
        s.XA,
        s.lam,
        s.mu,
        s.UA,
        *args,
        mesh=mesh,
        problem=sens.CoordinatedAgent(team),
        extra=extra,
        declined_step=True,
    )
    return L, A


def _outer(
    team,
    data,
    settings,
    order,
    schedule,
    inner_max_iterations,
    progress,
    store,
    mesh,
    coordination,
    s,
    i,
):
    """One outer iteration from the iterate s (i: outer iterations done) -> `loop.Step`."""
    cap = jnp.where(i == 0, settings.inner_first_iterations, settings.inner_iterations)
    args = (settings, cap, inner_max_iterations)
    # the second block's converged inner solves take the step they declined (declined_step):
    # a block that stopped without moving would read as a zero dual residual
    if coordination == "sensitivity":
        L, A = _coordinated(team, data, settings, args, mesh, s, i)
        c_half = constraint_values(team, data, L.X, L.U, s.XA, s.UA)
    elif order == "load_first":
        L = solve_load(team, data, s.XA, s.UA, s.lam, s.mu, s.UL, *args)
        A = solve_agents(
            team, data, L.X, L.U, s.XA, s.lam, s.mu, s.UA, *args, mesh=mesh, declined_step=True
        )
        c_half = constraint_values(team, data, L.X, L.U, s.XA, s.UA)
    else:
        A = solve_agents(team, data, s.XL, s.UL, s.XA, s.lam, s.mu, s.UA, *args, mesh=mesh)
        L = solve_load(team, data, A.X, A.U, s.lam, s.mu, s.UL, *args, declined_step=True)
        c_half = constraint_values(team, data, s.XL, s.UL, A.X, A.U)
    c = constraint_values(team, data, L.X, L.U, A.X, A.U)
    primal = max_violation(c)
    dual = dual_residual(s.mu, c, c_half)
    lam = update_multipliers(s.lam, s.mu, c, settings.lambda_max)
    lam_scale = dual_scale(lam)
    if schedule == "geometric":
        factor = settings.penalty_scaling
        if coordination == "sensitivity":
            coordinated = s.guard.at < 0
            factor = jnp.where(coordinated, settings.sensitivity_penalty_scaling, factor)
        changes = s.changes
    else:
        allowed = s.changes < settings.max_penalty_changes
        grow = allowed & (primal > settings.balance * dual / lam_scale)
        shrink = allowed & ~grow & (dual / lam_scale > settings.balance * primal)
        factor = jnp.where(
            grow, settings.adapt_factor, jnp.where(shrink, 1.0 / settings.adapt_factor, 1.0)
        )
        changes = s.changes + (grow | shrink).astype(jnp.int32)
    held = i + 1 < settings.penalty_hold
    factor = jnp.where(held, 1.0, factor)
    changes = jnp.where(held, s.changes, changes)
    mu = jax.tree.map(lambda m: jnp.minimum(m * factor, settings.penalty_max), s.mu)
    mu = first_knot_profile(mu, settings)

    ul, ua = model_controls(team, L.U, A.U)
    cost = tm.team_cost(team, data, L.X, ul, A.X, ua)
    # a subproblem whose line search failed did not move: its zero dual residual is no
    # evidence of convergence
    inner_failed = (L.status == Status.LINE_SEARCH_FAILED) | jnp.any(
        A.status == Status.LINE_SEARCH_FAILED
    )
    inner_nonfinite = (L.status == Status.NONFINITE) | jnp.any(A.status == Status.NONFINITE)
    finite = jnp.isfinite(cost) & jnp.isfinite(primal) & jnp.isfinite(dual) & ~inner_nonfinite
    done = (
        (primal <= settings.constraint_tolerance)
        & (dual <= settings.dual_tolerance * lam_scale)
        & ~inner_failed
    )
    penalty = coupling_penalty(s.mu)
    record = Trace(
        History(
            primal,
            cost,
            penalty,
            primal,
            dual,
            jnp.max(tm.cable_length_error(team, data, L.X, A.X)),
            L.iterations + jnp.max(A.iterations),
            counts(jnp.append(A.status, L.status)),
        ),
        (L.X, A.X) if store else None,
    )
    if progress:
        jax.debug.callback(progress, i, primal, dual, cost, penalty, L.X, A.X)
    new = Iterate(L.X, L.U, A.X, A.U, lam, mu, primal, dual, changes, s.presolve_status, s.guard)
    if s.accel is not None:
        new, finite = _accelerated(order, settings, s, new, done, finite, i)
    if coordination == "sensitivity":
        new, fell_back = _guarded(settings, s, new, i)
        done = done & ~fell_back
    return loop.Step(new, record, converged=done, finite=finite)


def _pick(c, a, b):
    """The pytree a where c, else b (leaf by leaf)."""
    return jax.tree.map(lambda u, v: jnp.where(c, u, v), a, b)


def _guarded(settings, s, new, i):
    """The fallback of coordination "sensitivity" (`Guard`) after one outer iteration from s
    to new (i: outer iterations done before it). -> (the iterate to go on from, () bool
    whether it fell back in this iteration)."""
    g = s.guard
    fields = lambda x: (x.XL, x.UL, x.XA, x.UA, x.lam, x.mu, x.primal, x.dual)
    saved = _pick(i == settings.sensitivity_start, fields(s), g.saved)
    fell_back = (
        (i >= settings.sensitivity_start)
        & (g.at < 0)
        & (new.primal > settings.sensitivity_fallback * g.lowest)
    )
    XL, UL, XA, UA, lam, mu, primal, dual = _pick(fell_back, saved, fields(new))
    guard = Guard(saved, jnp.minimum(g.lowest, new.primal), jnp.where(fell_back, i, g.at))
    new = new._replace(
        XL=XL, UL=UL, XA=XA, UA=UA, lam=lam, mu=mu, primal=primal, dual=dual, guard=guard
    )
    return new, fell_back


def _fields(it: Iterate) -> tuple:
    """The parts of an iterate an outer iteration produces: (XL, UL, XA, UA, lam, primal,
    dual)."""
    return (it.XL, it.UL, it.XA, it.UA, it.lam, it.primal, it.dual)


def _point(order: str, it: Iterate, n: int):
    """The point of the fixed-point map x ↦ f(x) that one outer iteration of `order` is:
    the second block's trajectories and the multipliers, (XA, UA, λ) for "load_first",
    (XL, UL, λ) for "agents_first", flattened and zero-padded to n entries (n = 0: not
    padded). -> (x: (max(n, size),), unravel: x -> (X, U, λ))."""
    X, U = (it.XA, it.UA) if order == "load_first" else (it.XL, it.UL)
    x, unravel = ravel_pytree((X, U, it.lam))
    size = x.size
    return jnp.pad(x, (0, max(n - size, 0))), lambda v: unravel(v[:size])


def _accelerated(order, settings, s: Iterate, new: Iterate, done, finite, i):
    """Safeguarded Anderson acceleration of the outer iteration x_k ↦ f(x_k) that went from
    s to new (i: outer iterations done before it). The point x_k and its image join the
    memory, and the next outer iteration starts from the extrapolated point y
    (`anderson.extrapolate`; the inequality multipliers clipped to [0, λ_max], the equality
    ones to ±λ_max) from outer iteration anderson_start on, unless the stop test passed, this
    is the last outer iteration, or y is not finite. If s itself was extrapolated and its
    outer iteration ended non-finite, or with a fixed-point residual or max violation above
    anderson_guard times those of the plain iterate before it (`Accel.fallback`), the point
    is rejected: the memory is cleared and the next outer iteration starts from that plain
    iterate. Stop tests and the history are those of the outer iterations themselves, so a
    stop is always at an iterate the subproblems produced. -> (new, finite)."""
    acc = s.accel
    n = acc.memory.X.shape[1]
    x, unravel = _point(order, s, n)
    fx, _ = _point(order, new, n)
    residual = jnp.linalg.norm(fx - x)
    guard = settings.anderson_guard
    worse = ~finite | ~(residual <= guard * acc.residual) | ~(new.primal <= guard * s.primal)
    reject = acc.extrapolated & ~done & worse
    pushed = anderson.push(acc.memory, x, fx)
    y = anderson.extrapolate(pushed)
    X, U, lam = unravel(y)
    lam = Duals(
        jax.tree.map(lambda a: jnp.clip(a, -settings.lambda_max, settings.lambda_max), lam.eq),
        jax.tree.map(lambda a: jnp.clip(a, 0.0, settings.lambda_max), lam.ineq),
    )
    go = (
        (i + 1 >= settings.anderson_start)
        & (i + 1 < acc.cap)
        & ~done
        & finite
        & ~reject
        & (pushed.count >= 2)
        & jnp.all(jnp.isfinite(y))
    )
    if order == "load_first":
        extrapolated = new._replace(XA=X, UA=U, lam=lam)
    else:
        extrapolated = new._replace(XL=X, UL=U, lam=lam)
    XL, UL, XA, UA, lam, primal, dual = _pick(
        reject, acc.fallback, _fields(_pick(go, extrapolated, new))
    )
    memory = _pick(reject, anderson.clear(acc.memory), _pick(finite, pushed, acc.memory))
    accel = Accel(
        memory,
        _pick(go, _fields(new), acc.fallback),
        jnp.where(reject, acc.residual, residual),
        go,
        acc.cap,
    )
    new = new._replace(XL=XL, UL=UL, XA=XA, UA=UA, lam=lam, primal=primal, dual=dual, accel=accel)
    return new, finite | reject


def _check_progress(progress):
    if progress and not callable(progress):
        raise TypeError(f"progress: a callable or None, got {progress!r}")


def step(
    team: tm.Team,
    data: tm.TeamData,
    s: State,
    settings: Settings = Settings(),
    order: str = "load_first",
    schedule: str = "geometric",
    inner_max_iterations: int = 100,
    progress: Callable | None = None,
    agent_mesh=None,
    coordination: str = "none",
) -> State:
    """One outer iteration (the module docstring): both blocks, multipliers, penalties,
    residuals, stop test, history. A non-finite iteration keeps the previous iterate, records
    its own values and sets status NONFINITE. Callers stop when `running(s)` is false.

    progress: None, or fn(iteration, max_violation, dual_residual, cost, penalty, XL, XA)
    called on the host (NumPy arguments) after the iteration, whatever its outcome.
    agent_mesh: None, or a 1-D Mesh ("agents",) over which the agents' subproblems are
    spread (`subproblems.solve_agents`).
    coordination: "none" (ADMM's subproblems) or "sensitivity" (the tension model without
    copies, order "load_first": `sensitivity.py`).
    """
    _check_progress(progress)
    sens.check(team, coordination, order)
    if (coordination == "sensitivity") != (s.state.guard is not None):
        raise ValueError(f"step: coordination {coordination!r} needs a state from `init` with it")
    store = s.history.iterates is not None
    body = functools.partial(
        _outer,
        team,
        data,
        settings,
        order,
        schedule,
        inner_max_iterations,
        progress,
        store,
        agent_mesh,
        coordination,
    )
    return loop.advance(body, s)


def finish(team: tm.Team, data: tm.TeamData, s: State) -> Solution:
    """The Solution of a state: status MAX_ITERATIONS if still RUNNING, model controls, cost
    and residuals of the iterate kept (after a non-finite iteration the last finite one; the
    initial ones before the first)."""
    s = loop.finish(s)
    x, h = s.state, s.history.history
    UL, UA = model_controls(team, x.UL, x.UA)
    cost = tm.team_cost(team, data, x.XL, UL, x.XA, UA)
    length_err = jnp.max(tm.cable_length_error(team, data, x.XL, x.XA))
    # the residuals of the iterate returned: after a non-finite iteration the last finite one
    # (its trajectories, multipliers and residuals; the history keeps the non-finite row)
    primal, dual = x.primal, x.dual
    return Solution(
        x.XL,
        UL,
        x.XA,
        UA,
        cost,
        primal,
        length_err,
        primal,
        dual,
        s.status,
        s.iteration,
        x.lam,
        x.mu,
        h,
        s.history.iterates,
        x.presolve_status,
        dual_scale(x.lam),
        jnp.int32(-1) if x.guard is None else x.guard.at,
    )


@functools.partial(
    jax.jit,
    static_argnames=(
        "team",
        "order",
        "schedule",
        "max_outer_iterations",
        "inner_max_iterations",
        "store_iterates",
        "progress",
        "presolve",
        "agent_mesh",
        "coordination",
        "anderson_memory",
        "agent_start",
    ),
)
def solve(
    team: tm.Team,
    data: tm.TeamData,
    UL0,
    UA0,
    settings: Settings = Settings(),
    order: str = "load_first",
    schedule: str = "geometric",
    max_outer_iterations: int = 30,
    inner_max_iterations: int = 100,
    store_iterates: bool = False,
    progress: Callable | None = None,
    X0=None,
    presolve: bool | str = False,
    agent_mesh=None,
    duals=None,
    coordination: str = "none",
    anderson_memory: int = 0,
    agent_start: str = "rollout",
) -> Solution:
    """ADMM from the initial controls UL0: (N-1, nuL), UA0: (b, N-1, nu): `init`, then `step`
    in one `lax.while_loop` while `running`, then `finish` (X0, presolve, agent_start: see
    `init`).

    progress (static; hashable, compared by identity for a function): None, or the host
    callback of `step`, compiled in only when given. agent_mesh, coordination (static): see
    `step`. duals, anderson_memory (static): see `init`.
    """
    _check_progress(progress)
    sens.check(team, coordination, order)
    s = init(
        team,
        data,
        UL0,
        UA0,
        settings,
        max_outer_iterations,
        store_iterates,
        X0,
        presolve,
        duals,
        coordination,
        anderson_memory,
        agent_start,
    )
    body = functools.partial(
        step,
        team,
        data,
        settings=settings,
        order=order,
        schedule=schedule,
        inner_max_iterations=inner_max_iterations,
        progress=progress,
        agent_mesh=agent_mesh,
        coordination=coordination,
    )
    return finish(team, data, jax.lax.while_loop(running, body, s))
