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

import functools
from collections.abc import Callable
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
from jax import lax

from jaxadmm.core import ilqr
from jaxadmm.core.status import Status
from jaxadmm.team import model as tm
from jaxadmm.team.copies import extend_controls, model_controls
from jaxadmm.team.duals import (
    Duals,
    constraint_values,
    dual_residual,
    max_abs,
    max_violation,
    update_multipliers,
)
from jaxadmm.team.presolve import PRESOLVES, presolve_load
from jaxadmm.team.subproblems import solve_agents, solve_load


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
) -> State:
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
        iterates = (
            jnp.zeros((max_outer_iterations,) + XL0.shape, dtype),
            jnp.zeros((max_outer_iterations,) + XA0.shape, dtype),
        )
    return State(
        XL0,
        UL0,
        XA0,
        UA0,
        lam0,
        mu0,
        max_violation(c0),
        jnp.asarray(jnp.inf, dtype),
        jnp.int32(0),
        jnp.int32(0),
        jnp.int32(Status.RUNNING),
        hist,
        iterates,
    )


def running(s: State):
    """Whether another outer iteration is due: status RUNNING and below the cap (the length
    of the histories). -> () bool."""
    return (s.status == Status.RUNNING) & (s.outer < s.history.cost.shape[0])


def step(
    team: tm.Team,
    data: tm.TeamData,
    s: State,
    settings: Settings = Settings(),
    order: str = "load_first",
    schedule: str = "geometric",
    inner_max_iterations: int = 100,
    progress: bool = False,
) -> State:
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
        factor = jnp.where(
            grow, settings.adapt_factor, jnp.where(shrink, 1.0 / settings.adapt_factor, 1.0)
        )
        changes = s.changes + (grow | shrink).astype(jnp.int32)
    held = s.outer + 1 < settings.penalty_hold
    factor = jnp.where(held, 1.0, factor)
    changes = jnp.where(held, s.changes, changes)
    mu = jax.tree.map(lambda m: jnp.minimum(m * factor, settings.penalty_max), s.mu)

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
    status = jnp.where(done, Status.CONVERGED, Status.RUNNING)
    status = jnp.where(finite, status, Status.NONFINITE).astype(jnp.int32)
    pick = lambda new, old: jax.tree.map(lambda a, b: jnp.where(finite, a, b), new, old)
    i = s.outer
    h = s.history
    length_err = jnp.max(tm.cable_length_error(team, data, L.X, A.X))
    history = History(
        h.max_violation.at[i].set(primal),
        h.cost.at[i].set(cost),
        h.penalty.at[i].set(max_abs(s.mu)),
        h.primal_residual.at[i].set(primal),
        h.dual_residual.at[i].set(dual),
        h.cable_length_error.at[i].set(length_err),
        h.inner_iterations.at[i].set(L.iterations + jnp.max(A.iterations)),
    )
    its = s.iterates
    if its is not None:
        its = (its[0].at[i].set(L.X), its[1].at[i].set(A.X))
    if progress:
        jax.debug.callback(_emit, i, primal, dual, cost, max_abs(s.mu), L.X, A.X)
    XL, UL, XA, UA, lam, mu = pick(
        (L.X, L.U, A.X, A.U, lam, mu), (s.XL, s.UL, s.XA, s.UA, s.lam, s.mu)
    )
    return State(XL, UL, XA, UA, lam, mu, primal, dual, changes, i + 1, status, history, its)


def finish(team: tm.Team, data: tm.TeamData, s: State) -> Solution:
    """The Solution of a state: status MAX_ITERATIONS if still RUNNING, model controls, cost."""
    status = jnp.where(s.status == Status.RUNNING, Status.MAX_ITERATIONS, s.status)
    UL, UA = model_controls(team, s.UL, s.UA)
    cost = tm.team_cost(team, data, s.XL, UL, s.XA, UA)
    length_err = jnp.max(tm.cable_length_error(team, data, s.XL, s.XA))
    return Solution(
        s.XL,
        UL,
        s.XA,
        UA,
        cost,
        s.primal,
        length_err,
        s.primal,
        s.dual,
        status.astype(jnp.int32),
        s.outer,
        s.lam,
        s.mu,
        s.history,
        s.iterates,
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
    progress: bool = False,
    X0=None,
    presolve: bool | str = False,
) -> Solution:
    """ADMM from the initial controls UL0: (N-1, nuL), UA0: (b, N-1, nu): `init`, then `step`
    in one `lax.while_loop` while `running`, then `finish` (X0, presolve: see `init`)."""
    s = init(team, data, UL0, UA0, settings, max_outer_iterations, store_iterates, X0, presolve)
    body = functools.partial(
        step,
        team,
        data,
        settings=settings,
        order=order,
        schedule=schedule,
        inner_max_iterations=inner_max_iterations,
        progress=progress,
    )
    return finish(team, data, lax.while_loop(running, body, s))
