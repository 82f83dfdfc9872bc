"""The force model's cable-direction rows (problem.cable_direction = "along"): every cable
force pulls along its cable. Judged by `verify.check_cables` on the exported arrays, against
R19's relaxation ("free") on a team whose relaxed optimum pushes and pulls sideways."""

import numpy as np
import pytest
from conftest import CONFIGS

import jaxadmm
from jaxadmm.team import model as tm

DI3 = CONFIGS / "r19_3di_3d.toml"
TUNED = [CONFIGS / "overlays" / "r19_budget.toml", CONFIGS / "overlays" / "r19_tuned.toml"]


def solved(direction, method, overlays=()):
    config = jaxadmm.load_config(DI3, [f"problem.cable_direction={direction}"], overlays)
    sol = jaxadmm.solve(config, method)
    cables = sol.summary()["cables"]
    return sol, cables


@pytest.fixture(scope="module")
def joint():
    return {d: solved(d, "joint") for d in ("free", "along")}


def test_relaxed_optimum_is_not_flyable(joint):
    sol, cables = joint["free"]
    assert sol.converged
    assert cables["realizable"] is False
    assert cables["min_tension_n"] < -1.0 or cables["max_off_axis_n"] > 1.0


def test_joint_with_direction_rows_pulls_along_every_cable_at_no_lower_cost(joint):
    sol, cables = joint["along"]
    assert sol.converged and sol.max_violation <= 1e-4
    assert cables["realizable"] is True, cables
    assert sol.cost >= joint["free"][0].cost


def test_admm_with_direction_rows_matches_the_joint_solve(joint):
    """ADMM with the R19 tuned schedule reaches the realizable joint optimum (within 2 %)."""
    sol, cables = solved("along", "admm", TUNED)
    assert sol.converged, sol.status
    assert cables["realizable"] is True, cables
    assert sol.cost == pytest.approx(joint["along"][0].cost, rel=2e-2)


def test_rows_vanish_when_free_and_hold_on_a_pulling_cable():
    import jax.numpy as jnp

    config = jaxadmm.load_config(DI3, ["problem.cable_direction=along"])
    from jaxadmm.app import build

    team, _, _ = build.from_config(config)
    assert (team.align_dim, team.pull_dim) == (3, 1)
    xa = jnp.array([1.0, 2.0, 2.0, 0, 0, 0])  # agent 0 at d = (1, 2, 2), |d| = 3
    xl = jnp.zeros(6)
    u = jnp.zeros(team.load.nu).at[0:3].set(jnp.array([1.0, 2.0, 2.0]) * 2.0)  # 6 N along
    align, pull = tm.direction_rows(team, 0, xa, xl, u)
    np.testing.assert_allclose(align, 0.0, atol=1e-12)
    np.testing.assert_allclose(pull, [-6.0], rtol=1e-9)
    sideways = u.at[0:3].set(jnp.array([2.0, -1.0, 0.0]))  # ⊥ d: 0 pull, |f × e| = √5
    align, pull = tm.direction_rows(team, 0, xa, xl, sideways)
    assert float(jnp.linalg.norm(align)) == pytest.approx(np.sqrt(5.0))
    np.testing.assert_allclose(pull, [0.0], atol=1e-12)
    free = build.from_config(jaxadmm.load_config(DI3, ["problem.cable_direction=free"]))[0]
    assert [r.shape for r in tm.direction_rows(free, 0, xa, xl, u)] == [(0,), (0,)]


def test_rounds_carry_the_rows():
    """The rounds variant keeps the direction rows in both of its solves: its plan pulls
    along every cable, whatever its cost (the rounds are Gauss-Seidel on rigidly pinned
    bodies, far from the optimum here)."""
    config = jaxadmm.load_config(DI3, ["problem.knots=5", "solver.max_rounds=2"])
    sol = jaxadmm.solve(config, "rounds")
    assert sol.status in ("converged", "iteration cap")
    assert sol.summary()["cables"]["realizable"]
