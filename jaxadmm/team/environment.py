"""Local constraints of each body: actuator bounds, floor and ceiling, cylinder obstacles,
taut cables and the horizontal separation of agents (RAL20).

Every constraint is an inequality h ≤ 0 (handled by the augmented Lagrangian, `constraints.py`):

- thrust bounds (quadrotor rotors):  u_min − u_j ≤ 0,  u_j − u_max ≤ 0          (2·n_act rows)
- floor / ceiling (the up axis z):   floor − z ≤ 0,  z − ceiling ≤ 0
- vertical cylinder (x, y, ρ):       ρ + c − ‖(p_x, p_y) − (x, y)‖ ≤ 0
- horizontal cylinder (x, z, ρ), its axis along y:  ρ + c − ‖(p_x, p_z) − (x, z)‖ ≤ 0
  with c = inflation_scale·(body radius) + inflation_margin, the body's clearance
- taut cables (tension model):       γ_min − γ ≤ 0 for every tension the body carries (the
  force model's taut rows are the pull rows of `model.direction_rows`)
- separation of agents i ≠ j:        s − ‖(p_i − p_j)_xy‖ ≤ 0

State rows are not imposed at the fixed initial knot (k = 0), which no control can change.
`Limits` (static) says which rows exist; `Environment` holds the numbers (arrays, so changing
an obstacle does not recompile). Separation couples agents: in ADMM agent i sees the other
agents' trajectories of the previous outer iteration (see `jaxadmm.team.admm`).
"""

from __future__ import annotations

import dataclasses
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from jaxadmm.core.arrays import host_array


@dataclasses.dataclass(frozen=True)
class Limits:
    """Which local constraints exist (static; the counts fix the row layout). tension: taut
    cables (the tension model's rows here, the force model's pull rows in `model.py`)."""

    thrust: bool = False
    floor: bool = False
    ceiling: bool = False
    vertical_cylinders: int = 0
    horizontal_cylinders: int = 0
    tension: bool = False
    separation: bool = False

    @property
    def any(self) -> bool:
        return self != Limits()


class Environment(NamedTuple):
    """thrust_min, thrust_max, floor, ceiling, separation: (); vertical: (nv, 3) rows (x, y, ρ);
    horizontal: (nh, 3) rows (x, z, ρ); agent_clearance, load_clearance: () the inflation c of
    each kind of body; tension_min: () γ_min of taut cables (N)."""

    thrust_min: jax.Array
    thrust_max: jax.Array
    floor: jax.Array
    ceiling: jax.Array
    separation: jax.Array
    vertical: jax.Array
    horizontal: jax.Array
    agent_clearance: jax.Array
    load_clearance: jax.Array
    tension_min: jax.Array


def environment(
    thrust_min=0.0,
    thrust_max=jnp.inf,
    floor=0.0,
    ceiling=jnp.inf,
    separation=0.0,
    vertical=(),
    horizontal=(),
    agent_clearance=0.0,
    load_clearance=0.0,
    tension_min=0.0,
    dtype=None,
) -> Environment:
    a = lambda v: host_array(v, dtype)
    rows = lambda v: host_array(np.reshape(v, (-1, 3)), dtype)
    return Environment(
        a(thrust_min),
        a(thrust_max),
        a(floor),
        a(ceiling),
        a(separation),
        rows(vertical),
        rows(horizontal),
        a(agent_clearance),
        a(load_clearance),
        a(tension_min),
    )


def _norm(v):
    """‖v‖ with a finite gradient at 0."""
    return jnp.sqrt(v @ v + 1e-18)


def position_rows(limits: Limits, env: Environment, p, clearance):
    """Floor, ceiling and obstacle rows of a body at position p: (d,). -> (n,)."""
    rows = []
    z = p[-1]
    if limits.floor:
        rows.append((env.floor - z)[None])
    if limits.ceiling:
        rows.append((z - env.ceiling)[None])
    if limits.vertical_cylinders:
        c = env.vertical
        rows.append(c[:, 2] + clearance - jax.vmap(_norm)(p[None, :2] - c[:, :2]))
    if limits.horizontal_cylinders:
        c = env.horizontal
        pxz = jnp.stack([p[0], p[-1]])
        rows.append(c[:, 2] + clearance - jax.vmap(_norm)(pxz[None] - c[:, :2]))
    if not rows:
        return jnp.zeros((0,), p.dtype)
    return jnp.concatenate(rows)


def _not_initial(k, h):
    """State rows are inactive (−1) at the fixed initial knot."""
    return jnp.where(k == 0, -jnp.ones_like(h), h)


def separation_rows(limits: Limits, env: Environment, i, p, others):
    """s − ‖(p − p_j)_xy‖ for every agent j (others: (b, d)); the row j = i is inactive. -> (b,)
    or (0,) without separation."""
    if not limits.separation:
        return jnp.zeros((0,), p.dtype)
    gap = jax.vmap(lambda q: _norm(p[:2] - q[:2]))(others)
    h = env.separation - gap
    return jnp.where(jnp.arange(others.shape[0]) == i, -env.separation - 1.0, h)


def agent_stage(limits: Limits, env: Environment, body, k, x, u, i, others):
    """Agent i's rows at stage knot k (others: (b, d) agent positions at k). -> (n_agent,)."""
    p = body.position(x)
    rows = [
        _not_initial(k, position_rows(limits, env, p, env.agent_clearance)),
        _not_initial(k, separation_rows(limits, env, i, p, others)),
    ]
    if limits.thrust and body.n_act:
        a = u[: body.n_act]
        rows += [env.thrust_min - a, a - env.thrust_max]
    if limits.tension and body.cable_model == "tension":
        rows.append(env.tension_min - u[body.n_act :])
    return jnp.concatenate(rows)


def agent_terminal(limits: Limits, env: Environment, body, x, i, others):
    """Agent i's rows at the last knot (others: (b, d)). -> (n_agent_N,)."""
    p = body.position(x)
    return jnp.concatenate(
        [
            position_rows(limits, env, p, env.agent_clearance),
            separation_rows(limits, env, i, p, others),
        ]
    )


def load_stage(limits: Limits, env: Environment, body, k, x, u):
    """The load's rows at stage knot k. -> (n_load,)."""
    rows = [_not_initial(k, position_rows(limits, env, body.position(x), env.load_clearance))]
    if limits.tension and body.cable_model == "tension":
        rows.append(env.tension_min - u)
    return jnp.concatenate(rows)


def load_terminal(limits: Limits, env: Environment, body, x):
    return position_rows(limits, env, body.position(x), env.load_clearance)
