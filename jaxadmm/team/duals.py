"""The team's constraint values, multipliers and penalties in one layout (`Duals`), and
their updates: max violation, the multiplier step, the dual residual."""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp

from jaxadmm.core import constraints as cons
from jaxadmm.team import model as tm
from jaxadmm.team.copies import copy_rows, copy_width, model_controls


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


def constraint_values(team: tm.Team, data: tm.TeamData, XL, UL, XA, UA) -> Duals:
    """Every constraint value of the team in the Duals layout (controls with or without the
    copies; without them the copy rows are zero)."""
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
    out = {
        f: cons.update_eq(getattr(lam, f), getattr(mu, f), getattr(c, f), lambda_max)
        for f in EQUALITIES
    }
    out.update(
        {
            f: cons.update_ineq(getattr(lam, f), getattr(mu, f), getattr(c, f), lambda_max)
            for f in INEQUALITIES
        }
    )
    return Duals(**out)


def dual_residual(mu: Duals, c: Duals, c_half: Duals):
    """max |μ∘(c − c_half)| over the coupling (equality) constraints. -> ()."""
    return jnp.max(
        jnp.stack(
            [
                jnp.max(jnp.abs(getattr(mu, f) * (getattr(c, f) - getattr(c_half, f))), initial=0.0)
                for f in EQUALITIES
            ]
        )
    )
