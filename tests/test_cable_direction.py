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
    """The rounds variant keeps the direction rows in both of its solves: the load's problem
    (the agents fixed) carries the alignment rows as equalities and the pull rows as
    inequalities toward the fixed agents, each agent's problem (the load fixed) its cable along
    the load's force on it, all equal to `model.direction_rows` at a random point. The rounds'
    plans are not judged by flyability here: two rounds on this team end with every subproblem
    at its iteration cap, and such a plan's cables depend on rounding (a slack cable 3 mN off
    its axis under JAX 0.10, a 90 N push under JAX 0.12); its status must say so."""
    import jax
    import jax.numpy as jnp

    from jaxadmm.app import build
    from jaxadmm.team import rounds

    config = jaxadmm.load_config(DI3, ["problem.knots=5", "solver.max_rounds=2"])
    with build.precision(config):
        team, data, _ = build.from_config(config)
        assert team.along and team.pull_dim == 1
        b, dim, k = team.num_agents, team.dim, 2
        rng = np.random.default_rng(0)
        N = data.load.cost.x_ref.shape[0]
        P = jnp.asarray(rng.normal(size=(b, N, dim)) + np.array([0.0, 0.0, 1.0]))
        x = jnp.asarray(rng.normal(size=team.load.nx) * 0.1)
        u = jnp.asarray(rng.normal(size=team.load.nu))
        least = tm.tension_min(data.env)
        align, pull = jax.vmap(lambda i, p: tm.direction_rows(team, i, p, x, u, least))(
            jnp.arange(b), P[:, k]
        )
        load = rounds.LoadRound(team)
        ld = rounds.LoadRoundData(data.load, data.cable_length, P, data.env)
        eq, ineq = load.stage_eq(ld, k, x, u), load.stage_ineq(ld, k, x, u)
        assert eq.shape == (b + align.size,) and align.size == b * team.align_dim
        np.testing.assert_allclose(eq[b:], align.reshape(-1), rtol=1e-12, atol=1e-12)
        np.testing.assert_allclose(ineq[-b:], pull.reshape(-1), rtol=1e-12, atol=1e-12)

        # agent 1 with the load's state x and a cable force f on it: its rows end with f × e
        i = 1
        cable = jnp.asarray(rng.normal(size=(N - 1, dim)))
        XL = jnp.broadcast_to(x, (N, team.load.nx))
        xa = jnp.asarray(rng.normal(size=team.agent.nx)).at[:dim].set(P[i, k])
        body = jax.tree.map(lambda a: a[i], data.agents)
        ad = rounds.AgentRoundData(body, i, data.cable_length[i], XL, cable, P, data.env)
        ua = jnp.zeros(team.agent.nu)
        rows = rounds.AgentRound(team).stage_eq(ad, k, xa, ua)
        start, width = tm.cable_slice(team, i)
        u_load = jnp.zeros(team.load.nu).at[start : start + width].set(-cable[k])
        want, _ = tm.direction_rows(team, i, xa, x, u_load)
        np.testing.assert_allclose(rows[-want.size :], want, rtol=1e-12, atol=1e-12)
        assert float(jnp.linalg.norm(want)) > 1e-3  # a random force is not along the cable

    sol = jaxadmm.solve(config, "rounds")
    assert sol.status in ("converged", "iteration cap")
    if sol.status == "converged":
        assert sol.summary()["cables"]["realizable"]
