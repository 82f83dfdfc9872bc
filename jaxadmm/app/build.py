"""Building a team problem (Team, TeamData, initial guess) from a validated `Config`."""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from jaxadmm.app.config import ConfigError, body_models
from jaxadmm.core import costs
from jaxadmm.core.arrays import host_array, host_stack
from jaxadmm.models import (
    Quadrotor,
    default_gravity,
    point_mass_params,
    quadrotor_params,
)
from jaxadmm.models.body_problem import BodyData
from jaxadmm.team import environment as envm
from jaxadmm.team import trim
from jaxadmm.team.model import Team, TeamData, formation_offsets, static_cable_forces


def precision(config):
    """The JAX precision context of a config's solve: 64-bit floats on exactly when
    problem.dtype is "float64" (the package never changes JAX's global setting; every array
    of a solve is built and traced inside this context)."""
    return jax.enable_x64(config.problem["dtype"] == "float64")


class Guess(NamedTuple):
    """Initial controls: UL: (N-1, nuL), UA: (b, N-1, nu)."""

    UL: jax.Array
    UA: jax.Array


def limits_from_config(config) -> envm.Limits:
    lim, ob = config.limits, config.obstacles
    return envm.Limits(
        thrust=lim["thrust_min"] is not None or lim["thrust_max"] is not None,
        floor=lim["floor"] is not None,
        ceiling=lim["ceiling"] is not None,
        vertical_cylinders=len(ob["vertical"] or []),
        horizontal_cylinders=len(ob["horizontal"] or []),
        tension=config.taut_cables,
        separation=lim["separation"] is not None,
    )


def environment_from_config(config, dtype) -> envm.Environment:
    lim, ob = config.limits, config.obstacles
    val = lambda v, default: default if v is None else v
    return envm.environment(
        thrust_min=val(lim["thrust_min"], -np.inf),
        thrust_max=val(lim["thrust_max"], np.inf),
        floor=val(lim["floor"], -np.inf),
        ceiling=val(lim["ceiling"], np.inf),
        separation=val(lim["separation"], 0.0),
        tension_min=lim["tension_min"],
        vertical=np.array(ob["vertical"] or np.zeros((0, 3))),
        horizontal=np.array(ob["horizontal"] or np.zeros((0, 3))),
        agent_clearance=config.clearance("agent"),
        load_clearance=config.clearance("load"),
        dtype=dtype,
    )


TRIM_TOLERANCE = 1e-6  # m/s², rad/s²: the largest acceleration left at a hover trim


def check_trim(config, hover: trim.Trim) -> None:
    """A hover trim that did not converge, or that needs a taut cable to push, is a
    ConfigError naming the formation (the team cannot hover in it as configured)."""
    where = f"{config.source}: formation"
    if not hover.residual <= TRIM_TOLERANCE:
        raise ConfigError(
            f"{where}: the hover trim did not converge (acceleration {hover.residual:.3g} left "
            f"after {hover.iterations} iterations); the team cannot hover in this formation"
        )
    if config.taut_cables:
        least = float(np.min(hover.tensions))
        if least < config.limits["tension_min"] - TRIM_TOLERANCE:
            raise ConfigError(
                f"{where}: hovering in this formation needs a cable tension of {least:.3g} N, "
                f"below limits.tension_min = {config.limits['tension_min']:g} N"
            )


def cable_lengths(config) -> np.ndarray:
    """The cable lengths (b,): formation.cable_length (one for all or one per agent), or each
    agent's distance from the load in the formation."""
    p, fm = config.problem, config.formation
    b = p["num_agents"]
    if fm["cable_length"] is None:
        offsets = formation_offsets(p["dim"], b, fm["radius"], fm["height"], fm["azimuth_offset"])
        return np.linalg.norm(offsets, axis=1)
    return np.broadcast_to(np.array(fm["cable_length"], float), (b,)).copy()


def load_cable_mask(config) -> np.ndarray:
    """Which cables' forces act on the load (b,): all (1.0), except under problem.report_compat
    for 3-D double integrators, where R19's code ignored the third cable (0.0)."""
    p = config.problem
    b = p["num_agents"]
    mask = np.ones(b)
    if p["report_compat"] and p["agent"] == "double_integrator" and p["dim"] == 3 and b >= 3:
        mask[2] = 0.0
    return mask


def load_has_gravity(config) -> bool:
    """Whether gravity acts on the load: always, except under problem.report_compat with
    quadrotors (R19's code left the load's gravity out there)."""
    p = config.problem
    return not (p["report_compat"] and p["agent"] == "quadrotor")


def _waypoints(config, N):
    """(load (N, d), agents (b, N, d), weight (N,)) or None."""
    wp = config.waypoint
    if wp["knot"] is None:
        return None
    k = wp["knot"] - 1
    weight = np.zeros(N)
    weight[k] = wp["weight"]
    load = np.zeros((N, len(wp["load"])))
    load[k] = wp["load"]
    agents = np.zeros((len(wp["agents"]), N, 3))
    agents[:, k] = wp["agents"]
    return load, agents, weight


def from_config(config):
    """Team, TeamData and the initial guess of a validated `config.Config`."""
    p, fm, lo, ag, so = config.problem, config.formation, config.load, config.agent, config.solver
    dtype = jnp.float64 if p["dtype"] == "float64" else jnp.float32
    d, b, N = p["dim"], p["num_agents"], p["knots"]
    dt = config.dt
    agent = body_models(p)["agent"]
    team = Team(
        agent,
        b,
        p["integrator"],
        p["attitude_error"],
        p["terminal_goal"],
        p["load_terminal_goal"],
        limits_from_config(config),
        so["position_copies"] and p["cable_model"] == "tension",
        p["cable_direction"],
    )
    gravity = np.array(default_gravity(d))

    # geometry
    offsets = formation_offsets(d, b, fm["radius"], fm["height"], fm["azimuth_offset"])
    load_start, load_goal = config.load_start(), config.load_goal()
    lengths = cable_lengths(config)

    # parameters (report_compat: see load_has_gravity and load_cable_mask)
    load_gravity = gravity if load_has_gravity(config) else np.zeros(d)
    mask = load_cable_mask(config)
    load_params = point_mass_params(d, lo["mass"], b, tuple(load_gravity), tuple(mask), dtype)
    masses = np.broadcast_to(np.array(ag["mass"], float), (b,))
    if p["agent"] == "quadrotor":
        plist = [
            quadrotor_params(m, ag["inertia"], ag["arm_length"], ag["km"], tuple(gravity), dtype)
            for m in masses
        ]
    else:
        plist = [point_mass_params(d, m, 1, tuple(gravity), None, dtype) for m in masses]
    agent_params = jax.tree.map(lambda *a: host_stack(a), *plist)

    # hover trim (controls and quadrotor attitudes holding every body still)
    hover = None
    if p["hover_reference"] or so["initial_guess"] == "trim":
        hover = trim.hover_trim(
            team, agent_params, load_params, offsets, masses, lo["mass"], gravity
        )
        check_trim(config, hover)
    attitudes = (
        hover.attitudes
        if (hover is not None and p["hover_reference"])
        else np.tile([1.0, 0, 0, 0], (b, 1))
    )

    # states
    x0L = np.concatenate([load_start, np.zeros(d)])
    xgL = np.concatenate([load_goal, np.zeros(d)])

    def agent_state(pos, q):
        """At rest at pos; a quadrotor's attitude q follows its position in the state."""
        x = np.zeros(agent.nx)
        x[:d] = pos
        if isinstance(agent, Quadrotor):
            x[d : d + len(q)] = q
        return x

    x0A = np.stack([agent_state(load_start + o, q) for o, q in zip(offsets, attitudes)])
    xgA = np.stack([agent_state(load_goal + o, q) for o, q in zip(offsets, attitudes)])

    # costs (control references: zero, or the hover trim)
    qs = team.agent_problem.quaternion_start
    nuL, nu = team.load.nu, agent.nu
    uL_ref = np.zeros(nuL) if not p["hover_reference"] else hover.UL
    uA_ref = np.zeros((b, nu)) if not p["hover_reference"] else hover.UA
    wps = _waypoints(config, N)
    wl = {} if wps is None else dict(waypoint=wps[0], waypoint_weight=wps[2])
    load_cost = costs.quadratic_cost(
        lo["Q"],
        lo["R"],
        lo["Qf"],
        np.tile(xgL, (N, 1)),
        np.tile(uL_ref, (N - 1, 1)),
        None,
        dtype,
        **wl,
    )
    agent_costs = [
        costs.quadratic_cost(
            ag["Q"],
            ag["R"],
            ag["Qf"],
            np.tile(xg, (N, 1)),
            np.tile(uA_ref[i], (N - 1, 1)),
            qs,
            dtype,
            **({} if wps is None else dict(waypoint=wps[1][i], waypoint_weight=wps[2])),
        )
        for i, xg in enumerate(xgA)
    ]
    agent_cost = jax.tree.map(lambda *a: host_stack(a), *agent_costs)

    dt_arr = host_array(dt, dtype)
    data = TeamData(
        load=BodyData(
            load_params, load_cost, dt_arr, host_array(np.zeros((N - 1, team.load.nw)), dtype)
        ),
        agents=BodyData(
            agent_params,
            agent_cost,
            host_array(np.full((b,), dt), dtype),
            host_array(np.zeros((b, N - 1, agent.nw)), dtype),
        ),
        cable_length=host_array(lengths, dtype),
        x0_load=host_array(x0L, dtype),
        x0_agents=host_array(x0A, dtype),
        env=environment_from_config(config, dtype),
    )
    if so["initial_guess"] == "trim":
        guess = Guess(np.tile(hover.UL, (N - 1, 1)), np.repeat(hover.UA[:, None], N - 1, axis=1))
    else:
        guess = initial_guess(
            team,
            offsets,
            masses,
            lo["mass"],
            gravity,
            load_gravity,
            N,
            so["initial_guess"],
            so["initial_control"],
            so["seed"],
        )
    return team, data, Guess(host_array(guess.UL, dtype), host_array(guess.UA, dtype))


def initial_guess(
    team: Team, offsets, agent_masses, load_mass, gravity, load_gravity, N, kind, value=0.0, seed=0
) -> Guess:
    """Initial controls (NumPy).

    static: the cables hold the load still (minimum-norm tensions along the cables); each agent
      carries its weight plus the vertical part of its cable's pull, so every body hovers and
      only the horizontal Newton's-third-law mismatch is violated at the start.
    hover: agents carry their own weight only, cable inputs zero (R19's quadrotor guess).
    constant: every control equals `value` (R19 2-D guess: 5). uniform: U[0, 1), seeded.
    """
    b, d = team.num_agents, team.dim
    agent, nuL = team.agent, team.load.nu
    if kind == "constant":
        return Guess(np.full((N - 1, nuL), value), np.full((b, N - 1, agent.nu), value))
    if kind == "uniform":
        rng = np.random.default_rng(seed)
        return Guess(rng.uniform(size=(N - 1, nuL)), rng.uniform(size=(b, N - 1, agent.nu)))
    up = np.eye(d)[-1]
    g = np.linalg.norm(gravity)
    if kind == "static":
        forces, tensions = static_cable_forces(
            offsets, load_mass, load_gravity if np.any(load_gravity) else gravity
        )
        if not np.any(load_gravity):
            forces, tensions = forces * 0.0, tensions * 0.0
    else:
        forces, tensions = np.zeros((b, d)), np.zeros(b)
    UA = np.zeros((b, N - 1, agent.nu))
    UL = np.zeros((N - 1, nuL))
    for i in range(b):
        pull_down = max(forces[i] @ up, 0.0)  # vertical pull of cable i on agent i
        lift = agent_masses[i] * g + pull_down
        if isinstance(agent, Quadrotor):  # the rotors share the lift
            UA[i, :, : agent.n_act] = lift / agent.n_act
        else:
            UA[i, :, :d] = lift * up
        if team.cable_model == "force":
            UA[i, :, agent.n_act :] = -(forces[i] @ up) * up
            UL[:, i * d : (i + 1) * d] = forces[i]
        else:
            UA[i, :, agent.n_act] = tensions[i]
            UL[:, i] = tensions[i]
    return Guess(UL, UA)
