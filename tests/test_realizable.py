"""Flyable plans by default: every shipped config's cables pull along themselves, and the
exported plans say so to an independent check.

The reference: `reference_sim.resimulate` (NumPy, written from the equations) re-simulates
each body with the cable forces rebuilt from tensions alone, γ_i,k e_i,k and −γ_i,k e_i,k with
e_i,k the unit vector from the load to agent i at knot k and γ_i,k the pull the plan exports.
A plan whose cables pull along themselves is reproduced; R19's relaxation (free force vectors)
is not.
"""

import sys

import numpy as np
import pytest
import reference_sim
from conftest import CONFIGS, ROOT

import jaxadmm
from jaxadmm.app import build, verify
from jaxadmm.app.batch import solve_batch
from jaxadmm.app.results import TRAJECTORY_ARRAYS

# max |re-simulated − exported| state (m, m/s, quaternion) over the whole plan when the forces
# are rebuilt from tensions: the direction rows hold to the constraint tolerance (1e-4 N)
STATE_TOLERANCE = 1e-3
SHIPPED = sorted(CONFIGS.glob("*.toml"))


def tension_form(arrays: dict, model: dict) -> tuple[dict, dict]:
    """The plan with every cable force replaced by a tension along its cable: the
    tension-model arrays (load_controls (N-1, b), agent_controls [actuation, γ]) and model.
    Written here from the equations: γ_i = f_L,i · e_i (force model), e_i = (r_i − r_L)/‖·‖."""
    if model["cable_model"] == "tension":
        return arrays, model
    d = model["dim"]
    XL, UL = arrays["load_states"], arrays["load_controls"]
    XA, UA = arrays["agent_states"], arrays["agent_controls"]
    b, n = XA.shape[0], UL.shape[0]
    e = XA[:, :n, :d] - XL[None, :n, :d]
    e = e / np.linalg.norm(e, axis=-1, keepdims=True)  # (b, n, d)
    f_load = UL.reshape(n, b, d).transpose(1, 0, 2)  # (b, n, d)
    gamma = np.sum(f_load * e, axis=-1)  # (b, n)
    n_act = UA.shape[-1] - d  # the agent's own actuation first, its cable force last
    out = dict(arrays)
    out["load_controls"] = gamma.T
    out["agent_controls"] = np.concatenate([UA[..., :n_act], gamma[..., None]], axis=-1)
    return out, dict(model, cable_model="tension")


def resimulated_error(sol) -> float:
    """max state error of `reference_sim` on the plan with its forces rebuilt from tensions."""
    summary = sol.summary()
    arrays = {k: getattr(sol, k) for k in TRAJECTORY_ARRAYS}
    t_arrays, t_model = tension_form(arrays, summary["model"])
    return reference_sim.resimulate(t_arrays, t_model)["max_state_error"]


@pytest.mark.parametrize("path", SHIPPED, ids=[p.stem for p in SHIPPED])
def test_every_shipped_config_asks_for_cables_that_pull_along_themselves(path):
    config = jaxadmm.load_config(path)
    assert not config.relaxed_cables and config.taut_cables
    team, _, _ = build.from_config(config)
    assert team.limits.tension
    if team.cable_model == "force":
        assert (team.align_dim, team.pull_dim) == (3 if team.dim == 3 else 1, 1)


@pytest.mark.parametrize("path", SHIPPED, ids=[p.stem for p in SHIPPED])
def test_no_shipped_config_turns_the_dual_test_off(path):
    """ "converged" keeps its meaning in every shipped config: the dual test at the default
    tolerance (the RAL20 paper's stop without it is an overlay, `ral20_paper_stop.toml`)."""
    config = jaxadmm.load_config(path)
    default = jaxadmm.load_config().solver["dual_tolerance"]
    assert config.solver["dual_tolerance"] <= default


def test_the_builtin_default_solve_is_converged_and_flyable():
    """What `jaxadmm solve` does with no arguments: ADMM converges with both stop tests, every
    cable pulls along itself, and the plan re-simulates with its forces rebuilt from tensions."""
    config = jaxadmm.load_config()
    assert not config.relaxed_cables and config.taut_cables
    sol = jaxadmm.solve(config)
    assert sol.method == "admm" and sol.converged, sol.status
    assert sol.retry is None  # converged at the first solve: no second one
    assert set(sol.stop_tests) == {"primal", "dual"}
    assert all(t["passed"] for t in sol.stop_tests.values())
    assert sol.optimality["passed"], sol.optimality  # and the plan is stationary
    cables = sol.summary()["cables"]
    assert cables["realizable"] and not cables["relaxed"], cables
    assert resimulated_error(sol) <= STATE_TOLERANCE


CASES = {
    # (config, overrides, method): one per model and agent kind
    "force-di-admm": ("r19_3di_3d", [], "admm"),
    "force-quad-joint": ("r19_3quad", [], "joint"),
    "force-di-2d-joint": ("r19_2di_2d", [], "joint"),
    "tension-di-joint": ("r19_3di_3d", ["problem.cable_model=tension"], "joint"),
}


@pytest.fixture(scope="module")
def solved():
    out = {}
    for key, (name, sets, method) in CASES.items():
        out[key] = jaxadmm.solve(jaxadmm.load_config(CONFIGS / f"{name}.toml", sets), method)
    return out


@pytest.mark.parametrize("key", list(CASES))
def test_resimulated_with_forces_rebuilt_from_tensions(solved, key):
    sol = solved[key]
    assert sol.converged, sol.status
    cables = sol.summary()["cables"]
    assert cables["realizable"] and not cables["relaxed"], cables
    assert resimulated_error(sol) <= STATE_TOLERANCE


def test_the_relaxation_is_flagged_and_fails_the_rebuilt_resimulation():
    """The check can fail: R19's relaxed optimum of the same team pushes or pulls sideways."""
    config = jaxadmm.load_config(CONFIGS / "r19_3di_3d.toml", ["problem.cable_direction=free"])
    sol = jaxadmm.solve(config, "joint")
    cables = sol.summary()["cables"]
    assert sol.converged and cables["relaxed"] and not cables["realizable"]
    assert resimulated_error(sol) > 100 * STATE_TOLERANCE


# a wide formation under a heavy load: the relaxed optimum leans on sideways forces
WIDE_HEAVY = ["formation.radius=1.3", "formation.height=1.0", "load.mass=2.0"]


def test_wide_heavy_team_default_pulls_along_every_cable_at_no_lower_cost():
    relaxed = jaxadmm.solve(
        jaxadmm.load_config(
            CONFIGS / "r19_3di_3d.toml", [*WIDE_HEAVY, "problem.cable_direction=free"]
        ),
        "joint",
    )
    off = relaxed.summary()["cables"]
    assert relaxed.converged and not off["realizable"]
    assert off["min_tension_n"] < -0.1 or off["max_off_axis_ratio"] > 0.1
    default = jaxadmm.solve(jaxadmm.load_config(CONFIGS / "r19_3di_3d.toml", WIDE_HEAVY))
    cables = default.summary()["cables"]
    assert default.method == "admm" and default.converged, default.status
    assert cables["realizable"], cables
    assert default.cost >= relaxed.cost * (1 - 1e-6)
    assert resimulated_error(default) <= STATE_TOLERANCE


def test_batch_with_default_settings_is_realizable():
    """16 sampled formations of the B team with the config's own settings: every problem
    converges and `verify` finds every cable pulling along itself."""
    config = jaxadmm.load_config(
        CONFIGS / "r19_3di_3d.toml", ["batch.radius=[0.8, 1.1]", "batch.load_mass=[0.7, 1.3]"]
    )
    result = solve_batch(config, 16, seed=3, progress=False, scheduler="loop")
    assert result.num_problems == 16
    for s in result.solutions:
        arrays = {k: getattr(s, k) for k in TRAJECTORY_ARRAYS}
        check = verify.check_cables(arrays, s.summary()["model"])
        assert s.converged and check["realizable"], (s.status, check)
    assert result.summary()["num_realizable"] == 16


@pytest.mark.ipopt
def test_realizable_optimum_agrees_with_casadi_ipopt(solved):
    """CasADi + Ipopt on R19 C with each load force γ (r_i − r_L)/ℓ_i, γ ≥ 0 (written apart
    from jaxadmm's direction rows) reaches the joint solve's cost, and its plan is flyable."""
    pytest.importorskip("casadi")
    sys.path.insert(0, str(ROOT / "experiments"))
    from baselines import ipopt_joint

    res = ipopt_joint.solve_joint("C", init="straight_line", cable_direction="along")
    assert res["success"] and res["max_violation"] < 1e-6
    assert res["cost"] == pytest.approx(solved["force-quad-joint"].cost, rel=1e-4)
    assert verify.check_cables(res, res["model"])["realizable"]


def test_cli_flags_the_relaxation_whatever_its_numbers():
    from jaxadmm.app import cli

    base = dict(
        min_tension_n=2.0,
        max_off_axis_ratio=0.0,
        max_off_axis_n=0.0,
        max_end_mismatch_n=0.0,
        realizable=True,
    )
    relaxed = cli.cable_line(dict(base, relaxed=True))
    assert "relaxed cable forces" in relaxed and "not flyable" in relaxed
    assert "pulls along itself" in cli.cable_line(dict(base, relaxed=False))
    assert "not flyable" in cli.cable_line(dict(base, relaxed=False, realizable=False))
