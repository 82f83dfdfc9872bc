"""Hover trim of a team: the controls (and quadrotor attitudes) that hold every body still.

Unknowns θ, per agent i: its actuation u_i (4 rotor thrusts, or d forces), for a quadrotor a
tilt (a, b) with q = normalise([1, a/2, b/2, 0]) (no yaw), and its cable's tension γ_i (in the
force model the cable inputs are the vectors along the cable, γ_i toward the load on the agent
and −γ_i toward it on the load, so a trimmed cable only pulls). Residual: every body's
acceleration at rest in the formation, from the bodies' own `continuous` dynamics,

    r(θ) = [v̇_L; v̇_1; ω̇_1; …; v̇_b; ω̇_b] = 0.

The static estimate (minimum-norm tensions along the cables hold the load; each agent lifts its
weight plus its cable's vertical pull, level) starts a Gauss-Newton solve with minimum-norm
steps (the system is underdetermined for b > 3: the smallest change of the estimate is taken).
"""

from __future__ import annotations

import functools
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from jaxadmm.models import Quadrotor


class Trim(NamedTuple):
    """UA: (b, nu) agent controls, UL: (nuL,) load control, attitudes: (b, 4) quaternions
    (identity for point masses), residual: () max |acceleration| at the trim, iterations: (),
    tensions: (b,) each cable's pull γ_i (negative: the trim needs a push)."""

    UA: np.ndarray
    UL: np.ndarray
    attitudes: np.ndarray
    residual: float
    iterations: int
    tensions: np.ndarray | None = None


def tilt_quaternion(tilt):
    """q = normalise([1, a/2, b/2, 0]) for tilt = (a, b): a smooth yaw-free attitude. -> (4,)."""
    q = jnp.stack([jnp.ones_like(tilt[0]), 0.5 * tilt[0], 0.5 * tilt[1], jnp.zeros_like(tilt[0])])
    return q / jnp.linalg.norm(q)


def _layout(team):
    agent = team.agent
    quad = isinstance(agent, Quadrotor)
    return quad, agent.n_act, 2 if quad else 0


def _unpack(team, theta):
    quad, n_act, n_tilt = _layout(team)
    rows = theta.reshape(team.num_agents, n_act + n_tilt + 1)
    return rows[:, :n_act], rows[:, n_act : n_act + n_tilt], rows[:, n_act + n_tilt]


def cable_inputs(team, tensions, positions, load_position):
    """The agents' (b, 1 or d) and the load's (b or b·d,) cable inputs of tensions γ: (b,)."""
    if team.cable_model == "tension":
        return tensions[:, None], tensions
    to_load = load_position[None] - positions
    on_agent = tensions[:, None] * to_load / jnp.linalg.norm(to_load, axis=1, keepdims=True)
    return on_agent, -on_agent.reshape(-1)


def _residual(team, agent_params, load_params, positions, load_position, theta):
    """Accelerations of every body at rest. -> (d + b·(d or 6),)."""
    d, b = team.dim, team.num_agents
    quad = isinstance(team.agent, Quadrotor)
    act, tilt, tensions = _unpack(team, theta)
    cable_agent, UL = cable_inputs(team, tensions, positions, load_position)
    UA = jnp.concatenate([act, cable_agent], axis=1)
    zeros = jnp.zeros(d, theta.dtype)

    def agent_state(p, t):
        if quad:
            rest = team.agent.nx - team.agent.velocity_start  # v and ω at rest
            return jnp.concatenate([p, tilt_quaternion(t), jnp.zeros(rest, theta.dtype)])
        return jnp.concatenate([p, zeros])

    XA = jax.vmap(agent_state)(positions, tilt if quad else jnp.zeros((b, 0)))
    xl = jnp.concatenate([load_position, zeros])
    w_agent = load_position if team.cable_model == "tension" else jnp.zeros((0,), theta.dtype)
    w_load = (
        positions.reshape(-1) if team.cable_model == "tension" else jnp.zeros((0,), theta.dtype)
    )
    fa = jax.vmap(lambda p, x, u: team.agent.continuous(p, x, u, w_agent))(agent_params, XA, UA)
    fl = team.load.continuous(load_params, xl, UL, w_load)
    acc = fa[:, team.agent.velocity_start :]
    return jnp.concatenate([fl[d:], acc.reshape(-1)])


# compiled once per team structure (the arrays are arguments, so new numbers do not recompile)
_residual_jit = jax.jit(_residual, static_argnums=0)
_jacobian_jit = jax.jit(jax.jacfwd(_residual, argnums=5), static_argnums=0)


def static_estimate(team, agent_masses, load_mass, offsets, gravity):
    """θ of the static estimate (level agents, minimum-norm tensions). -> (b·(n_act+n_tilt+1),)."""
    quad, n_act, n_tilt = _layout(team)
    d, b = team.dim, team.num_agents
    dirs = offsets / np.linalg.norm(offsets, axis=1, keepdims=True)
    weight = -load_mass * np.asarray(gravity)
    tensions = np.linalg.pinv(dirs.T) @ weight
    g = np.linalg.norm(gravity)
    up = np.eye(d)[-1]
    rows = []
    for i in range(b):
        lift = agent_masses[i] * g + tensions[i] * (dirs[i] @ up)
        n = team.agent.n_act
        act = np.full(n, lift / n) if quad else lift * up
        rows.append(np.concatenate([act, np.zeros(n_tilt), [tensions[i]]]))
    return np.concatenate(rows)


def _in_float64(fn):
    """Run fn with 64-bit floats on, whatever the caller's precision."""

    @functools.wraps(fn)
    def wrapped(*args, **kwargs):
        with jax.enable_x64(True):
            return fn(*args, **kwargs)

    return wrapped


@_in_float64
def hover_trim(
    team,
    agent_params,
    load_params,
    offsets,
    agent_masses,
    load_mass,
    gravity,
    tolerance=1e-12,
    max_iterations=50,
) -> Trim:
    """Solve r(θ) = 0 from the static estimate (float64 whatever the caller's precision,
    NumPy in, NumPy out).

    agent_params: stacked agent parameters (b leading); offsets: (b, d) agent minus load
    positions (the load at the origin).
    """
    f64 = lambda t: jax.tree.map(lambda a: jnp.asarray(a, jnp.float64), t)
    ap, lp = f64(agent_params), f64(load_params)
    positions = jnp.asarray(offsets, jnp.float64)
    origin = jnp.zeros(team.dim, jnp.float64)
    fn = lambda th: _residual_jit(team, ap, lp, positions, origin, th)
    jac = lambda th: _jacobian_jit(team, ap, lp, positions, origin, th)
    theta = static_estimate(team, agent_masses, load_mass, np.asarray(offsets), gravity)
    it = 0
    r = np.asarray(fn(jnp.asarray(theta)))
    while np.max(np.abs(r)) > tolerance and it < max_iterations:
        step = np.linalg.lstsq(np.asarray(jac(jnp.asarray(theta))), -r, rcond=None)[0]
        theta = theta + step
        r = np.asarray(fn(jnp.asarray(theta)))
        it += 1
    act, tilt, tensions = _unpack(team, jnp.asarray(theta))
    cable_agent, UL = cable_inputs(team, tensions, positions, origin)
    UA = np.concatenate([np.asarray(act), np.asarray(cable_agent)], axis=1)
    UL, tilt = np.asarray(UL), np.asarray(tilt)
    if isinstance(team.agent, Quadrotor):
        att = np.asarray(jax.vmap(tilt_quaternion)(jnp.asarray(tilt)))
    else:
        att = np.tile([1.0, 0.0, 0.0, 0.0], (team.num_agents, 1))
    return Trim(UA, UL, att, float(np.max(np.abs(r))), it, np.asarray(tensions))
