"""The team's constraint values, multipliers and penalties in one layout (`Duals`: an
equality sub-tree and an inequality sub-tree), and their updates: max violation, the
multiplier step, the dual residual, each a `jax.tree.map` over the sub-trees."""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp

from jaxadmm.core import constraints as cons
from jaxadmm.team import model as tm
from jaxadmm.team.copies import copy_rows, copy_width, model_controls


class Equalities(NamedTuple):
    """The team's equality constraints c = 0 (values, multipliers or penalties).

    stage: (b, N-1, nc) coupling of each agent with the load at the stage knots (the last
    column: the cable distance); terminal: (b, 1) terminal distance; goal_load: (nxL,) or (0,)
    and goal_agents: (b, nx) or (b, 0) the terminal goals; copies: (b, N-1, 2w) the position
    copies of the tension model (`copies.py`; w = 0 without them); align: (b, N-1, na) the
    cable-alignment rows of the force model with cable_direction "along"
    (`model.direction_rows`; na = 3 in 3-D, 1 in 2-D, 0 otherwise).
    """

    stage: jax.Array
    terminal: jax.Array
    goal_load: jax.Array
    goal_agents: jax.Array
    copies: jax.Array
    align: jax.Array


class Inequalities(NamedTuple):
    """The inequality constraints h ≤ 0: the bodies' local ones (`environment.py`; width 0
    without limits) and the cables' pull.

    agents: (b, N-1, na) at the stage knots, agents_N: (b, naN) at the last knot;
    load: (N-1, nl), load_N: (nlN,); pull: (b, N-1, 1) −f_L,i·e_i ≤ 0 of the force model with
    cable_direction "along" (`model.direction_rows`; width 0 otherwise), a coupling row.
    """

    agents: jax.Array
    agents_N: jax.Array
    load: jax.Array
    load_N: jax.Array
    pull: jax.Array


class Duals(NamedTuple):
    """Values, multipliers or penalties of every constraint of the team: eq: `Equalities`,
    ineq: `Inequalities`."""

    eq: Equalities
    ineq: Inequalities


class AgentDuals(NamedTuple):
    """Agent i's slice of a `Duals` (its rows of the constraints its subproblem carries).

    stage: (N-1, nc), terminal: (1,), goal: (nx,) or (0,), copies: (N-1, 2w),
    ineq: (N-1, na), ineq_N: (naN,). With a leading axis b for every agent at once.
    """

    stage: jax.Array
    terminal: jax.Array
    goal: jax.Array
    copies: jax.Array
    ineq: jax.Array
    ineq_N: jax.Array
    align: jax.Array
    pull: jax.Array


def agent_duals(d: Duals) -> AgentDuals:
    """Every agent's slice of d (leading axis b; index it, or `vmap` over it)."""
    e, h = d.eq, d.ineq
    return AgentDuals(
        e.stage, e.terminal, e.goal_agents, e.copies, h.agents, h.agents_N, e.align, h.pull
    )


def constraint_values(team: tm.Team, data: tm.TeamData, XL, UL, XA, UA) -> Duals:
    """Every constraint value of the team in the Duals layout (controls with or without the
    copies; without them the copy rows are empty)."""
    if copy_width(team) and UA.shape[-1] > team.agent.nu:
        copies = jax.vmap(
            lambda i, X, U: jax.vmap(lambda x, u, xl, ul: copy_rows(team, i, x, u, xl, ul))(
                X[:-1], U, XL[:-1], UL
            )
        )(jnp.arange(team.num_agents), XA, UA)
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
    align, pull = tm.all_direction_rows(team, XL, UL, XA, tm.tension_min(data.env))
    return Duals(
        Equalities(stage, terminal, gl, ga, copies, align), Inequalities(ha, haN, hl, hlN, pull)
    )


def _largest(scalars):
    """The largest of a pytree of () values. -> ()."""
    return jnp.max(jnp.stack(jax.tree.leaves(scalars)))


def _peak(a):
    """max of one leaf, 0 for an empty leaf. -> ()."""
    return jnp.max(a, initial=0.0)


def max_abs(d: Duals):
    """max |d| over every entry. -> ()."""
    return _largest(jax.tree.map(lambda a: _peak(jnp.abs(a)), d))


def max_violation(c: Duals):
    """max |c| over the equalities and max(h, 0) over the inequalities. -> ()."""
    eq = jax.tree.map(cons.violation_eq, c.eq)
    ineq = jax.tree.map(cons.violation_ineq, c.ineq)
    return _largest((eq, ineq))


def update_multipliers(lam: Duals, mu: Duals, c: Duals, lambda_max) -> Duals:
    """λ ← clip(λ + μc, ±λ_max) (equalities), clip(λ + μh, 0, λ_max) (inequalities)."""
    eq = jax.tree.map(lambda l, m, v: cons.update_eq(l, m, v, lambda_max), lam.eq, mu.eq, c.eq)
    ineq = jax.tree.map(
        lambda l, m, v: cons.update_ineq(l, m, v, lambda_max), lam.ineq, mu.ineq, c.ineq
    )
    return Duals(eq, ineq)


def coupling_rows(d: Duals) -> tuple:
    """The equality rows that couple an agent with the load, the ones ADMM splits (stage,
    terminal, copies, align), without the bodies' own goal rows. -> tuple of leaves."""
    e = d.eq
    return (e.stage, e.terminal, e.copies, e.align)


def coupling_penalty(mu: Duals):
    """max μ over the coupling equality rows (`coupling_rows`): the penalty the split runs at,
    whatever the bodies' own goal rows carry. -> ()."""
    return _largest(tuple(_peak(jnp.abs(m)) for m in coupling_rows(mu)))


def dual_residual(mu: Duals, c: Duals, c_half: Duals):
    """max |μ∘(c − c_half)| over the coupling equality rows (`coupling_rows`). -> ()."""
    return _largest(
        jax.tree.map(
            lambda m, a, b: _peak(jnp.abs(m * (a - b))),
            coupling_rows(mu),
            coupling_rows(c),
            coupling_rows(c_half),
        )
    )


def dual_scale(lam: Duals):
    """The scale of the dual stop test, max(1, max |λ|) over the coupling rows (the goal and
    inequality rows' multipliers, which can be far larger, would make the test vacuous). ->
    ()."""
    return jnp.maximum(1.0, _largest(jax.tree.map(lambda a: _peak(jnp.abs(a)), coupling_rows(lam))))
