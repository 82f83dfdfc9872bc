"""Local constraints (`environment.py`): the rows against direct formulas, and each constraint
type turning a violating initial guess into a feasible solution (checked on the exported arrays
by the NumPy `verify.check_limits`)."""

import copy

import jax.numpy as jnp
import numpy as np
import pytest

import jaxadmm
from jaxadmm.app import build, verify
from jaxadmm.app import config as cfgm
from jaxadmm.app import solve as solver
from jaxadmm.models import Quadrotor
from jaxadmm.team import environment as envm
from jaxadmm.team import joint
from jaxadmm.team import model as tm

# 3 double integrators carry a load 3 m along x (tension model, RAL20-like numbers)
BASE = {
    "problem": {
        "agent": "double_integrator",
        "dim": 3,
        "num_agents": 3,
        "cable_model": "tension",
        "integrator": "midpoint",
        "horizon": 4.0,
        "knots": 21,
        "load_terminal_goal": True,
        "hover_reference": True,
    },
    "formation": {
        "radius": 1.2,
        "cable_length": 1.55,
        "height": 0.9810708435174292,
        "load_start": [0.0, 0.0, 0.25],
        "load_goal": [3.0, 0.0, 0.25],
    },
    "load": {"mass": 0.9, "Q": 0.05, "R": 1.0, "Qf": 0.0},
    "agent": {"mass": 1.0, "Q": 0.1, "R": [2e-3, 2e-3, 2e-3, 1.0], "Qf": 100.0},
    "solver": {
        "initial_guess": "trim",
        "max_outer_iterations": 40,
        "joint_constraint_tolerance": 1e-6,
    },
}
# each bound cuts into the unconstrained solution (see test_unconstrained_violates_each)
LIMITS = {
    "limits": {
        "thrust_min": -3.0,
        "thrust_max": 13.0,
        "floor": 0.24,
        "ceiling": 1.35,
        "separation": 2.1,
        "taut_cables": True,
    },
    "obstacles": {"vertical": [[3.6, 0.0, 0.15]], "horizontal": [[2.0, 1.75, 0.3]]},
}
TYPES = (
    "thrust_max",
    "thrust_min",
    "floor",
    "ceiling",
    "vertical_cylinders",
    "horizontal_cylinders",
    "separation",
)


def config(extra=None):
    raw = copy.deepcopy(BASE)
    for section, values in (extra or {}).items():
        raw.setdefault(section, {}).update(values)
    return cfgm.from_dict(raw, "<test>", "di_team")


@pytest.fixture(scope="module")
def unconstrained():
    sol = jaxadmm.solve(config(), "joint")
    assert sol.converged
    return sol


@pytest.fixture(scope="module")
def constrained(unconstrained):
    """The joint solve with every limit, warm-started from the unconstrained solution with
    slack (negative) tensions on a few steps, so the guess violates the taut-cable rows too."""
    c = config(LIMITS)
    team, data, _ = build.from_config(c)
    UL0 = unconstrained.load_controls.copy()
    UA0 = unconstrained.agent_controls.copy()
    UL0[3:6] = -0.5
    UA0[:, 3:6, 3] = -0.5
    sol, XL, UL, XA, UA = joint.solve(
        team,
        data,
        jnp.asarray(UL0),
        jnp.asarray(UA0),
        solver.joint_settings(c),
        max_outer_iterations=40,
        inner_max_iterations=200,
    )
    cost = float(tm.team_cost(team, data, XL, UL, XA, UA))
    return c, solver._solution(
        c,
        "joint",
        int(sol.status),
        int(sol.outer_iterations),
        cost,
        float(sol.max_violation),
        0.0,
        0.0,
        0.0,
        XL,
        UL,
        XA,
        UA,
        {},
    )


def test_unconstrained_violates_each(unconstrained):
    unconstrained.config = config(LIMITS)  # judge it against the limits
    items = verify.check_limits(unconstrained)["items"]
    for name in TYPES:
        assert items[name] > 1e-2, name


def test_violating_guess_becomes_feasible(constrained, unconstrained):
    c, sol = constrained
    assert sol.converged
    report = verify.check_limits(sol, tolerance=1e-5)
    assert report["ok"], report
    assert sol.cost > unconstrained.cost  # the limits cost something
    # the solver's own violation measure agrees with the independent check
    assert sol.max_violation <= 1e-6


def test_rows_match_direct_formulas():
    rng = np.random.default_rng(0)
    lim = envm.Limits(
        thrust=True,
        floor=True,
        ceiling=True,
        vertical_cylinders=2,
        horizontal_cylinders=1,
        tension=True,
        separation=True,
    )
    env = envm.environment(
        0.0,
        4.0,
        0.1,
        2.1,
        0.55,
        [[1.0, 2.0, 0.5], [3.0, -1.0, 0.4]],
        [[2.0, 1.5, 0.3]],
        agent_clearance=0.3,
        load_clearance=0.25,
    )
    quad = Quadrotor(cable_model="tension")
    x = np.concatenate([rng.normal(size=3), [1.0, 0, 0, 0], rng.normal(size=6)])
    u = rng.normal(size=5) * 3
    others = rng.normal(size=(4, 3))
    h = np.asarray(
        envm.agent_stage(lim, env, quad, 3, jnp.asarray(x), jnp.asarray(u), 1, jnp.asarray(others))
    )
    p = x[:3]
    expect = [
        0.1 - p[2],
        p[2] - 2.1,
        0.5 + 0.3 - np.hypot(p[0] - 1.0, p[1] - 2.0),
        0.4 + 0.3 - np.hypot(p[0] - 3.0, p[1] + 1.0),
        0.3 + 0.3 - np.hypot(p[0] - 2.0, p[2] - 1.5),
    ]
    sep = [0.55 - np.hypot(*(p[:2] - o[:2])) for o in others]
    sep[1] = -1.55  # its own row is inactive
    expect += sep + list(0.0 - u[:4]) + list(u[:4] - 4.0) + [-u[4]]
    np.testing.assert_allclose(h, expect, atol=1e-9)
    # state rows are not imposed at the fixed initial knot
    h0 = np.asarray(
        envm.agent_stage(lim, env, quad, 0, jnp.asarray(x), jnp.asarray(u), 1, jnp.asarray(others))
    )
    np.testing.assert_array_equal(h0[:9], -1.0)
    np.testing.assert_allclose(h0[9:], expect[9:], atol=1e-9)


def test_config_rejects_bad_limits():
    cases = [
        ({"limits": {"thrust_min": 5.0, "thrust_max": 4.0}}, "limits.thrust_max"),
        ({"limits": {"floor": 2.0, "ceiling": 1.0}}, "limits.ceiling"),
        ({"obstacles": {"vertical": [[1.0, 2.0]]}}, "obstacles.vertical"),
        ({"obstacles": {"horizontal": [[1.0, 2.0, -0.5]]}}, "obstacles.horizontal"),
        ({"waypoint": {"knot": 99, "load": [0, 0, 0], "agents": [[0, 0, 0]] * 3}}, "waypoint.knot"),
        (
            {"waypoint": {"knot": 5, "load": [0, 0, 0], "agents": [[0, 0, 0]] * 2}},
            "waypoint.agents",
        ),
        ({"waypoint": {"load": [0, 0, 0]}}, "waypoint.knot"),
    ]
    for extra, field in cases:
        with pytest.raises(cfgm.ConfigError, match=field.replace(".", r"\.")):
            config(extra)
    raw = copy.deepcopy(BASE)
    raw["problem"]["cable_model"] = "force"
    raw["problem"]["cable_direction"] = "free"  # the relaxation has no tensions to keep taut
    raw["agent"]["R"] = [2e-3] * 6
    raw["limits"] = {"taut_cables": True}
    with pytest.raises(cfgm.ConfigError, match=r"limits\.taut_cables"):
        cfgm.from_dict(raw)
