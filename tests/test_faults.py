"""Solver faults (issue 7): bad numbers give a clean status, never a crash, and nothing is
reported as converged that does not meet its tolerances.

Every solve uses one of two small shapes (3-D double integrators, 5 knots, one outer
iteration; with and without terminal goal constraints); tolerances, penalties, horizons and
goals are runtime data, so each shape compiles once (the first is shared with test_cli.py).
"""

from __future__ import annotations

import json
import math

import jax.numpy as jnp
import numpy as np
import pytest
from conftest import r19
from test_config import DI3

import jaxadmm
from jaxadmm.app import build
from jaxadmm.app import results as io
from jaxadmm.app.config import ConfigError
from jaxadmm.core.status import Status

SMALL = ["problem.knots=5", "solver.max_outer_iterations=1"]
LABELS = {s.label for s in Status if s != Status.RUNNING}


@pytest.fixture(scope="module")
def base():
    return r19("r19_3di_3d", SMALL)


def tolerance(config):
    s = config.solver
    return s["joint_constraint_tolerance"] if s["method"] == "joint" else s["constraint_tolerance"]


def assert_honest(sol):
    """The status is a final one and `converged` agrees with the numbers."""
    assert sol.status in LABELS
    assert sol.status == Status(sol.status_code).label
    assert sol.converged == (sol.status_code == Status.CONVERGED)
    if sol.converged:
        assert math.isfinite(sol.max_violation) and math.isfinite(sol.cost)
        assert sol.max_violation <= tolerance(sol.config)
        assert np.all(np.isfinite(sol.load_states)) and np.all(np.isfinite(sol.agent_states))
    if not (math.isfinite(sol.max_violation) and math.isfinite(sol.cost)):
        assert sol.status == "non-finite"


def test_nan_initial_guess_is_non_finite(base, monkeypatch, tmp_path):
    real = build.from_config

    def nan_guess(config):
        team, data, guess = real(config)
        return team, data, build.Guess(guess.UL, guess.UA.at[1, 2, 0].set(jnp.nan))

    monkeypatch.setattr(build, "from_config", nan_guess)
    # loose tolerances: only the non-finite check can stop it being reported converged
    sol = jaxadmm.solve(base.replace(solver={"constraint_tolerance": 1e6, "dual_tolerance": 1e6}))
    assert_honest(sol)
    assert sol.status == "non-finite" and not sol.converged
    assert sol.optimality["passed"] is False  # the certificate of a non-finite plan: NaN
    jaxadmm.save(sol, tmp_path / "run", figures=False)
    arrays, summary = io.load_result(tmp_path / "run")
    assert summary["status"] == "non-finite" and summary["converged"] is False
    json.loads(
        (tmp_path / "run" / "summary.json").read_text(),
        parse_constant=lambda c: pytest.fail(f"non-standard JSON constant {c}"),
    )


@pytest.mark.parametrize(
    "edit, field",
    [
        ({"agent": {"mass": 0.0}}, "agent.mass"),
        ({"agent": {"mass": [1.0, 0.0, 1.0]}}, "agent.mass"),
        ({"load": {"mass": 0.0}}, "load.mass"),
        ({"load": {"mass": -0.0}}, "load.mass"),
        ({"agent": {"mass": 1e-320}}, None),  # tiny but positive: a valid config
    ],
)
def test_zero_mass_body_is_a_config_error(base, monkeypatch, edit, field):
    monkeypatch.setattr(build, "from_config", lambda c: pytest.fail("built a team"))
    if field is None:
        assert base.replace(**edit)
        return
    with pytest.raises(ConfigError, match=rf"^{DI3}: {field}: must be > 0"):
        base.replace(**edit)
    sets = [f"{sec}.{k}={v!r}".replace("'", "") for sec, kv in edit.items() for k, v in kv.items()]
    with pytest.raises(ConfigError, match=rf"{field}: must be > 0"):
        r19("r19_3di_3d", SMALL + sets)


def test_unreachable_goal_is_not_converged(base):
    """A 1 ms horizon, the goal 1 km away as a hard terminal constraint, loose tolerances."""
    config = base.replace(
        problem={"horizon": 1e-3, "terminal_goal": True},
        formation={"load_goal": [1000.0, 0.0, 0.0]},
        solver={"constraint_tolerance": 1.0, "dual_tolerance": 1e6},
    )
    sol = jaxadmm.solve(config)
    assert_honest(sol)
    assert not sol.converged and sol.status != "converged"
    assert sol.max_violation > 1.0  # ~ 1000 m from the goal


@pytest.mark.parametrize("tol", [1e-6, 1e3])
def test_far_goal_cost_only_status_agrees_with_tolerance(base, tol):
    """Without the goal constraint a far goal is only a cost: converged iff within tolerance."""
    config = base.replace(
        problem={"horizon": 1e-3},
        formation={"load_goal": [1000.0, 0.0, 0.0]},
        solver={"constraint_tolerance": tol, "dual_tolerance": 1e6},
    )
    sol = jaxadmm.solve(config)
    assert_honest(sol)
    assert sol.converged == (sol.max_violation <= tol)


@pytest.mark.parametrize(
    "solver_edit, other",
    [
        ({"penalty_initial": 1e300}, {}),
        ({"penalty_initial": 1e300, "constraint_tolerance": 1e3, "dual_tolerance": 1e6}, {}),
        ({"penalty_initial": 1e308, "penalty_max": 1e308, "penalty_scaling": 1e300}, {}),
        ({}, {"load": {"Qf": 1e308}}),
        ({"constraint_tolerance": 1e3, "dual_tolerance": 1e6}, {"agent": {"Q": 1e300}}),
    ],
)
def test_overflowing_numbers_give_a_clean_status(base, solver_edit, other):
    sol = jaxadmm.solve(base.replace(solver=solver_edit, **other))
    assert_honest(sol)
    summary = sol.summary()
    assert summary["status"] == sol.status and summary["converged"] == sol.converged


def test_failed_subproblems_are_not_convergence(base):
    sol = jaxadmm.solve(
        base.replace(
            solver={"penalty_initial": 1e300, "constraint_tolerance": 1e3, "dual_tolerance": 1e6}
        )
    )
    assert_honest(sol)
    assert not sol.converged
