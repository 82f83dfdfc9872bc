"""Receding-horizon windows of a team problem: the data, controls and multipliers of the knots
[start, start + K) of a problem of N knots, for warm-started replanning (`jaxadmm.app.mpc`).

A window that reaches past the problem's last knot repeats its last row (the goal and the
control reference held; waypoint weights 0 there), so a fixed horizon K slides past the end;
a shrinking horizon takes K = N − start. Shifting a plan by s knots is the window of the plan
at start = s with its own length: its rows s.. and the last row repeated (the warm start of
the next replan). Knot axes: x_ref, waypoint (N, ·) and u_ref, W (N-1, ·) of each body's data
(leading b for the agents); the stage rows of `duals.Duals` (b, N-1, ·) and the load's
(N-1, ·); the terminal and goal rows have none.
"""

from __future__ import annotations

import jax.numpy as jnp

from jaxadmm.team import model as tm
from jaxadmm.team.duals import Duals, Equalities, Inequalities


def rows(a, axis: int, start, count: int):
    """Rows start .. start+count−1 of a along axis, the last row repeated past the end.
    -> a with count rows on that axis."""
    idx = jnp.clip(start + jnp.arange(count), 0, a.shape[axis] - 1)
    return jnp.take(a, idx, axis=axis)


def _cost_window(cost, axis: int, start, K: int):
    N = cost.x_ref.shape[axis]
    wp, wsw = cost.waypoint, cost.waypoint_sqrt_weight
    if wp is not None:
        inside = (start + jnp.arange(K)) < N
        shape = (1,) * axis + (K,)
        wp = rows(wp, axis, start, K)
        wsw = jnp.where(inside.reshape(shape), rows(wsw, axis, start, K), 0.0)
    return cost._replace(
        x_ref=rows(cost.x_ref, axis, start, K),
        u_ref=rows(cost.u_ref, axis, start, K - 1),
        waypoint=wp,
        waypoint_sqrt_weight=wsw,
    )


def window(data: tm.TeamData, start, K: int, x0_load, x0_agents) -> tm.TeamData:
    """The problem over the knots [start, start + K) of `data` (N knots), from the states
    x0_load: (nxL,), x0_agents: (b, nx). K: static (it sets the shapes)."""
    load = data.load._replace(
        cost=_cost_window(data.load.cost, 0, start, K), W=rows(data.load.W, 0, start, K - 1)
    )
    agents = data.agents._replace(
        cost=_cost_window(data.agents.cost, 1, start, K), W=rows(data.agents.W, 1, start, K - 1)
    )
    return data._replace(
        load=load,
        agents=agents,
        x0_load=jnp.asarray(x0_load, data.x0_load.dtype),
        x0_agents=jnp.asarray(x0_agents, data.x0_agents.dtype),
    )


def shift_controls(UL, UA, s, K: int):
    """The warm start of a window of K knots s knots later: UL: (N-1, nuL), UA: (b, N-1, nu)
    -> (K-1, nuL), (b, K-1, nu) (rows s.., the last repeated)."""
    return rows(UL, 0, s, K - 1), rows(UA, 1, s, K - 1)


def shift_duals(d: Duals, s, K: int) -> Duals:
    """Multipliers or penalties of a plan, s knots later over K knots (stage rows shifted, the
    last repeated; terminal and goal rows kept)."""
    e, h = d.eq, d.ineq
    stage = lambda a: rows(a, 1, s, K - 1)
    return Duals(
        Equalities(
            stage(e.stage), e.terminal, e.goal_load, e.goal_agents, stage(e.copies), stage(e.align)
        ),
        Inequalities(
            stage(h.agents), h.agents_N, rows(h.load, 0, s, K - 1), h.load_N, stage(h.pull)
        ),
    )


def shift_states(XL, XA, s, K: int):
    """States of a plan s knots later over K knots: XL: (N, nxL), XA: (b, N, nx) ->
    (K, nxL), (b, K, nx)."""
    return rows(XL, 0, s, K), rows(XA, 1, s, K)
