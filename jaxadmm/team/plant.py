"""The flown team: a simulation of the bodies apart from the planner's discrete model, for
closed-loop control (`jaxadmm.app.mpc`).

Two plants, both integrating each body's continuous dynamics (`Body.derivative`) over a
knot interval in `substeps` steps of `integrator`, the actuation held (zero-order hold),
with an external force `wind` on every body (the load's: wind_L: (d,), the agents': (b, d)):

- "rigid": the cables are rigid links of length ℓ_i that can only pull. The agents apply
  their actuation only; the cable tensions γ_i ≥ 0 are whatever keeps the taut cables at
  their lengths. With d_i = r_i − r_L, e_i = d_i/‖d_i‖ and φ_i = ½(‖d_i‖² − ℓ_i²), the
  accelerations are a_i = a_i⁰ − γ_i e_i/m_i and a_L = a_L⁰ + Σ_j γ_j e_j/m_L (a⁰: without
  the cables), and the tensions solve φ̈_i = −2ω φ̇_i − ω² φ_i (Baumgarte's stabilisation
  of the length, rate ω) for the taut cables:
      A γ = ‖ḋ_i‖² + d_i·(a_i⁰ − a_L⁰) + 2ω φ̇_i + ω² φ_i,
      A_ij = d_i·e_i/m_i δ_ij + d_i·e_j/m_L.
  A cable is taut when φ_i ≥ −slack·ℓ_i² and its tension is positive (an active set: a
  cable whose tension comes out negative goes slack and the rest are solved again).
  The planned cable inputs are not applied: the cables' forces are the plant's own.
- "model": every body driven by its whole planned control, the cable inputs included, as
  the planner's model does (`integrators.discrete_step`); with the planner's integrator and
  one substep it is that model exactly (the reference of the closed loop's tests).

Both models' translational accelerations take an external force as f/m (`Body.derivative`
of the point mass and the quadrotor), which the rigid plant's tension solve relies on.
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp

from jaxadmm.core import integrators
from jaxadmm.team import model as tm

PLANTS = ("rigid", "model")
SLACK = 1e-3  # a cable counts as taut from φ ≥ −SLACK·ℓ² on (about ℓ·SLACK shorter)


class PlantData(NamedTuple):
    """The flown team's numbers: load_params, agent_params (leading b): the bodies' physical
    parameters (a mass error already applied); cable_length: (b,) m; dt: () the knot
    interval in seconds (one call of `fly`); rate: () Baumgarte's ω in 1/s."""

    load_params: object
    agent_params: object
    cable_length: jax.Array
    dt: jax.Array
    rate: jax.Array


def _tensions(team: tm.Team, pd: PlantData, xl, xa, a_l0, a_a0):
    """Tensions γ: (b,) of the rigid cables at the state (xl: (nxL,), xa: (b, nx)) given the
    accelerations without cables a_l0: (d,), a_a0: (b, d) (module docstring)."""
    d, vs = team.dim, team.agent.velocity_start
    vl = team.load.velocity_start
    D = xa[:, :d] - xl[None, :d]
    Ddot = xa[:, vs : vs + d] - xl[None, vl : vl + d]
    dist = jnp.sqrt(jnp.sum(D * D, axis=-1))
    E = D / dist[:, None]
    phi = 0.5 * (dist**2 - pd.cable_length**2)
    phid = jnp.sum(D * Ddot, axis=-1)
    m_a, m_l = pd.agent_params.mass, pd.load_params.mass
    A = jnp.diag(jnp.sum(D * E, axis=-1) / m_a) + (D @ E.T) / m_l
    w = pd.rate
    rhs = (
        jnp.sum(Ddot * Ddot, axis=-1)
        + jnp.sum(D * (a_a0 - a_l0[None]), axis=-1)
        + 2 * w * phid
        + w**2 * phi
    )
    taut = phi >= -SLACK * pd.cable_length**2
    b = team.num_agents

    def solve(active, _):
        both = active[:, None] & active[None, :]
        Am = jnp.where(both, A, 0.0) + jnp.diag(jnp.where(active, 0.0, 1.0))
        g = jnp.linalg.solve(Am, jnp.where(active, rhs, 0.0))
        return active & (g > 0), jnp.where(active, g, 0.0)

    _, gs = jax.lax.scan(solve, taut, None, length=b)
    return jnp.maximum(gs[-1], 0.0), E


def _planned_tensions(team: tm.Team, xl, ul, xa):
    """The planned cable tensions: (b,) the load's cable inputs (tension model), or their
    components along the cables (force model)."""
    cable = ul[team.load.n_act :]
    if team.cable_model == "tension":
        return cable
    D = xa[:, : team.dim] - xl[None, : team.dim]
    E = D / jnp.linalg.norm(D, axis=-1, keepdims=True)
    return jnp.sum(cable.reshape(team.num_agents, team.dim) * E, axis=-1)


def _body_field(body, params, u_act, force):
    return lambda z: body.derivative(params, z, u_act, force)


def _rigid_pull(team: tm.Team, pd: PlantData, xl, xa, ua_act, wind_l, wind_a):
    """The rigid cables' pulls on the load at (xl, xa): (b, d) γ_i e_i (the agents get −γ_i
    e_i), and the tensions γ: (b,), given the actuation ua_act: (b, n_act) and the winds."""
    load, agent, d = team.load, team.agent, team.dim
    vl, va = load.velocity_start, agent.velocity_start
    no_act = jnp.zeros((load.n_act,), xl.dtype)
    fl0 = load.derivative(pd.load_params, xl, no_act, wind_l)
    fa0 = jax.vmap(agent.derivative)(pd.agent_params, xa, ua_act, wind_a)
    gamma, E = _tensions(team, pd, xl, xa, fl0[vl : vl + d], fa0[:, va : va + d])
    return gamma[:, None] * E, gamma


def rigid_field(team: tm.Team, pd: PlantData, ua_act, wind_l, wind_a):
    """The rigid plant's vector field (xl, xa) -> (ẋl, ẋa) at the actuation ua_act: (b, n_act)
    and winds wind_l: (d,), wind_a: (b, d)."""
    load, agent = team.load, team.agent
    no_act = jnp.zeros((load.n_act,), wind_l.dtype)

    def field(xl, xa):
        pull, _ = _rigid_pull(team, pd, xl, xa, ua_act, wind_l, wind_a)
        fl = load.derivative(pd.load_params, xl, no_act, wind_l + jnp.sum(pull, axis=0))
        fa = jax.vmap(agent.derivative)(pd.agent_params, xa, ua_act, wind_a - pull)
        return fl, fa

    return field


def _pair_step(method, field, mask, xl, xa, h):
    """One step of `method` on the pair (xl, xa), as one flat vector (mask: its velocity
    entries, for semi-implicit Euler)."""
    nl = xl.shape[0]
    shape = xa.shape

    def flat(z):
        fl, fa = field(z[:nl], z[nl:].reshape(shape))
        return jnp.concatenate([fl, fa.reshape(-1)])

    z = jnp.concatenate([xl, xa.reshape(-1)])
    z = integrators.get(method)(flat, z, h, mask)
    return z[:nl], z[nl:].reshape(shape)


def fly(
    team: tm.Team,
    pd: PlantData,
    xl,
    xa,
    ul,
    ua,
    wind_l,
    wind_a,
    plant: str = "rigid",
    integrator: str = "rk4",
    substeps: int = 10,
):
    """One knot interval of the plant from (xl: (nxL,), xa: (b, nx)) under the controls
    ul: (nuL,), ua: (b, nu) and the winds wind_l: (d,), wind_a: (b, d) (held over the
    period). plant, integrator, substeps: static. -> xl, xa after pd.dt, and the cable
    tensions γ: (b,) at the start of the period (rigid; the planned ones for "model": the
    load's cable input along each cable)."""
    if plant not in PLANTS:
        raise ValueError(f"plant must be one of {PLANTS}, got {plant!r}")
    h = pd.dt / substeps
    load, agent = team.load, team.agent
    if plant == "rigid":
        field = rigid_field(team, pd, ua[:, : agent.n_act], wind_l, wind_a)
        mask = jnp.concatenate(
            [load.velocity_mask(), jnp.tile(agent.velocity_mask(), team.num_agents)]
        )

        def sub(_, z):
            xl, xa = _pair_step(integrator, field, mask, *z, h)
            return load.normalize(xl), jax.vmap(agent.normalize)(xa)

        _, gamma = _rigid_pull(team, pd, xl, xa, ua[:, : agent.n_act], wind_l, wind_a)
        xl, xa = jax.lax.fori_loop(0, substeps, sub, (xl, xa))
        return xl, xa, gamma

    wl, wa = tm.load_exogenous(team, xa), tm.agent_exogenous(team, xl)
    fl = load.cable_force(pd.load_params, xl, ul, wl) + wind_l
    fa = jax.vmap(lambda p, x, u, w: agent.cable_force(p, x, u, wa) + w)(
        pd.agent_params, xa, ua, wind_a
    )
    ul_act, ua_act = ul[: load.n_act], ua[:, : agent.n_act]

    def sub(_, z):
        xl, xa = z
        xl = load.normalize(
            integrators.get(integrator)(
                _body_field(load, pd.load_params, ul_act, fl), xl, h, load.velocity_mask()
            )
        )
        xa = jax.vmap(
            lambda p, x, u, f: agent.normalize(
                integrators.get(integrator)(
                    _body_field(agent, p, u, f), x, h, agent.velocity_mask()
                )
            )
        )(pd.agent_params, xa, ua_act, fa)
        return xl, xa

    gamma = _planned_tensions(team, xl, ul, xa)
    xl, xa = jax.lax.fori_loop(0, substeps, sub, (xl, xa))
    return xl, xa, gamma
