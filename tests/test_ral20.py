"""The RAL20 scenarios: a small doorway (N = 26) solved by ADMM with every constraint type,
checked on the exported result (independent NumPy checks and re-simulation), and the
point-to-point config for every team size 3..15."""

import json

import numpy as np
import pytest
import reference_sim
from conftest import CONFIGS, OVERLAYS

import jaxadmm
from jaxadmm.app import results as io
from jaxadmm.app import verify

SMALL_DOORWAY = ["problem.knots=26", "waypoint.knot=13"]


@pytest.fixture(scope="module")
def doorway(tmp_path_factory):
    # ADMM with the paper's stop (the violation alone); the config ships the joint solve
    config = jaxadmm.load_config(
        CONFIGS / "ral20_doorway.toml", SMALL_DOORWAY, [OVERLAYS / "ral20_paper_stop.toml"]
    )
    sol = jaxadmm.solve(config, "admm")
    out = jaxadmm.save(sol, tmp_path_factory.mktemp("door") / "run")
    return config, sol, out


def test_small_doorway_admm_converges_and_every_constraint_holds(doorway):
    config, sol, out = doorway
    assert sol.converged, sol.status
    assert sol.max_violation <= 1e-4
    report = verify.check_limits(sol, tolerance=1e-4)
    assert report["ok"], report
    expected = {
        "thrust_max",
        "thrust_min",
        "floor",
        "ceiling",
        "vertical_cylinders",
        "separation",
        "tension",
        "load_goal",
    }
    assert expected <= set(report["items"])
    np.testing.assert_allclose(sol.load_states[-1, :3], [6.0, 0.0, 0.25], atol=1e-3)
    # the team passed the door: at the door (x = 2.5..3) every quadrotor is inside the gap
    arrays, summary = io.load_result(out)
    XA = arrays["agent_states"]
    near = (XA[..., 0] > 2.5) & (XA[..., 0] < 3.0)
    assert near.any()
    assert np.all(np.abs(XA[..., 1][near]) < 1.0 - 0.5 - 1.25 * 0.275 + 1e-3)
    assert [o["kind"] for o in summary["obstacles"]] == ["vertical_cylinder"] * 4


def test_small_doorway_is_physically_consistent(doorway):
    _, sol, out = doorway
    arrays, summary = io.load_result(out)
    sim = reference_sim.resimulate(arrays, summary["model"])
    # the load's cable directions come from copies of the quadrotor positions that agree
    # with them to the constraint tolerance (1e-4); integrated over the horizon this leaves
    # millimetres in the load (see the README)
    assert sim["max_state_error"] < 1e-2
    assert sim["agent_state_error"] < 1e-3
    assert sim["cable_length_error"].max() < 1e-4
    np.testing.assert_allclose(
        arrays["load_controls"].T, arrays["agent_controls"][:, :, 4], atol=2e-3
    )


@pytest.mark.parametrize("L", range(3, 16))
def test_point_to_point_config_for_every_team_size(L):
    config = jaxadmm.load_config(CONFIGS / "ral20_p2p.toml", [f"problem.num_agents={L}"])
    fm = config.formation
    radius, length = (1.2, 1.55) if L <= 6 else (3.0, 3.875)
    assert fm["radius"] == radius and fm["cable_length"] == length
    assert fm["height"] == pytest.approx(np.sqrt(length**2 - radius**2))
    summary = json.loads(json.dumps(io.model_summary(config)))
    assert summary["num_agents"] == L and summary["cable_length"] == [length] * L


def test_rounds_variant_reports_its_consistency_honestly():
    """RAL20's variant: each round's subproblems are solved to their own tolerance (the team
    constraints hold), the agents' motion since the load's solve shrinks round by round, and
    the status says converged only when that motion is within the tolerance."""
    config = jaxadmm.load_config(
        CONFIGS / "ral20_p2p.toml", ["problem.knots=26", "solver.max_rounds=4"]
    )
    sol = jaxadmm.solve(config, "rounds")
    h = sol.history
    assert sol.outer_iterations == h["max_violation"].size >= 2
    assert np.all(h["primal_residual"] <= 1e-3)  # constraints of the subproblems
    moved = h["agent_motion"]  # agents' motion per round
    assert np.all(np.diff(moved) < 0), moved
    solved = h["subproblems_converged"][-1] == 1.0  # every subproblem of the last round
    assert sol.converged == (sol.max_violation <= config.solver["constraint_tolerance"] and solved)
    assert sol.max_violation == pytest.approx(max(moved[-1], h["primal_residual"][-1]))
    report = verify.check_limits(sol, tolerance=1e-3)
    assert report["ok"], report
