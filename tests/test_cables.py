"""Cable realizability from exported arrays (`verify.check_cables`), against plans built by
hand: a cable pulls along itself, so anything else (a push, a sideways force) is flagged."""

import json

import numpy as np
import pytest
from conftest import r19

import jaxadmm
from jaxadmm.app import verify

N, D = 4, 3
AGENTS = np.array([[1.0, 0.0, 1.0], [-1.0, 0.5, 1.2]])  # positions relative to the load
E = AGENTS / np.linalg.norm(AGENTS, axis=1, keepdims=True)  # unit vectors load -> agent


def plan(model, tension=(2.0, 3.0), sideways=(0.0, 0.0)):
    """Double integrators at fixed offsets from a load at rest; cable i pulls with tension_i
    along e_i, plus `sideways` newtons perpendicular to it on both ends."""
    b = len(AGENTS)
    XL = np.zeros((N, 2 * D))
    XA = np.zeros((b, N, 2 * D))
    XA[:, :, :D] = AGENTS[:, None]
    perp = np.cross(E, [0.0, 0.0, 1.0])
    perp /= np.linalg.norm(perp, axis=1, keepdims=True)
    f_load = np.asarray(tension)[:, None] * E + np.asarray(sideways)[:, None] * perp  # (b, d)
    if model == "force":
        UL = np.tile(f_load.reshape(-1), (N - 1, 1))
        UA = np.zeros((b, N - 1, D + D))
        UA[:, :, D:] = -f_load[:, None]  # Newton's third law
    else:
        UL = np.tile(np.asarray(tension), (N - 1, 1))
        UA = np.zeros((b, N - 1, D + 1))
        UA[:, :, D] = np.asarray(tension)[:, None]
    arrays = dict(load_states=XL, load_controls=UL, agent_states=XA, agent_controls=UA)
    info = dict(dim=D, agent="double_integrator", cable_model=model, load_cable_mask=[1.0, 1.0])
    return arrays, info


@pytest.mark.parametrize("model", ["force", "tension"])
def test_pulling_along_every_cable_is_realizable(model):
    out = verify.check_cables(*plan(model))
    assert out["realizable"] is True
    assert out["min_tension_n"] == pytest.approx(2.0)
    assert out["max_off_axis_ratio"] == pytest.approx(0.0, abs=1e-12)


@pytest.mark.parametrize("model", ["force", "tension"])
def test_a_push_is_not(model):
    out = verify.check_cables(*plan(model, tension=(2.0, -0.5)))
    assert out["realizable"] is False and out["min_tension_n"] == pytest.approx(-0.5)


def test_a_sideways_force_is_not():
    out = verify.check_cables(*plan("force", sideways=(0.0, 6.0)))
    assert out["realizable"] is False
    assert out["max_off_axis_ratio"] == pytest.approx(2.0)  # 6 N off-axis on a 3 N pull
    assert out["min_tension_n"] == pytest.approx(2.0)


def test_a_slack_cable_with_rounding_sideways_is_realizable():
    """A cable at zero pull with a 1e-5 N sideways residue can be flown: the off-axis test is
    in newtons for slack cables, though the ratio itself is large."""
    out = verify.check_cables(*plan("force", tension=(2.0, 0.0), sideways=(0.0, 1e-5)))
    assert out["realizable"] is True and out["max_off_axis_ratio"] > 1e3
    assert out["max_off_axis_n"] == pytest.approx(1e-5)


@pytest.mark.parametrize("model", ["force", "tension"])
def test_ends_that_disagree_are_not_one_cable(model):
    arrays, info = plan(model)
    if model == "force":
        arrays["agent_controls"][0, :, D:] *= 1.5  # the agent pulled harder than the load
    else:
        arrays["agent_controls"][0, :, D] *= 1.5
    out = verify.check_cables(arrays, info)
    assert out["realizable"] is False and out["max_end_mismatch_n"] == pytest.approx(1.0)
    assert out["min_tension_n"] == pytest.approx(2.0)


def test_a_cable_masked_off_the_load_is_judged_at_its_agent():
    arrays, info = plan("force")
    arrays["load_controls"][:, 3:] = [5.0, 5.0, -5.0]  # cable 2's column on the load: unused
    info["load_cable_mask"] = [1.0, 0.0]
    assert verify.check_cables(arrays, info)["realizable"] is True
    info["load_cable_mask"] = [1.0, 1.0]
    assert verify.check_cables(arrays, info)["realizable"] is False


def test_summary_reports_what_the_exported_arrays_show(tmp_path):
    """summary.json's "cables" equals the check recomputed from result.npz and the summary's
    own model block (nothing else)."""
    config = r19("r19_3di_3d", ["problem.knots=5", "solver.max_outer_iterations=5"])
    out = jaxadmm.save(jaxadmm.solve(config), tmp_path / "run", figures=False)
    arrays, summary = jaxadmm.load_result(out)
    again = verify.check_cables(arrays, summary["model"])
    assert json.loads(json.dumps(again)) == summary["cables"]
    assert set(summary["cables"]) == {
        "min_tension_n",
        "max_off_axis_ratio",
        "max_off_axis_n",
        "max_end_mismatch_n",
        "realizable",
        "tolerance",
        "relaxed",
    }
    assert summary["cables"]["relaxed"] is True  # the report's relaxation, flagged


def test_exported_tensions_colour_the_viewer(tmp_path):
    """result.npz carries each cable's pull, (b, N-1), which the viewer loads; for the tension
    model it is the load's tension input."""
    from jaxadmm.viewer import load_run

    config = r19(
        "r19_3di_3d",
        ["problem.knots=5", "solver.max_outer_iterations=5", "problem.cable_model=tension"],
    )
    out = jaxadmm.save(jaxadmm.solve(config), tmp_path / "run", figures=False)
    arrays, summary = jaxadmm.load_result(out)
    assert arrays["tensions"].shape == (3, 4)
    np.testing.assert_array_equal(arrays["tensions"], arrays["load_controls"].T)
    np.testing.assert_array_equal(load_run(out).tensions, arrays["tensions"])
    assert summary["cables"]["min_tension_n"] == pytest.approx(
        min(arrays["tensions"].min(), arrays["agent_controls"][..., 3].min())
    )
