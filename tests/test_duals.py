"""`team.duals`: the Duals layout (an equality and an inequality sub-tree), its updates and
the agents' named slices."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from conftest import CONFIGS, r19

from jaxadmm.app import build
from jaxadmm.team import duals
from jaxadmm.team import model as tm
from jaxadmm.team.duals import Duals, Equalities, Inequalities

b, N, nc, nx, na, nl = 2, 4, 3, 6, 2, 1


def example(seed=0):
    """Values of every documented shape, some leaves empty."""
    keys = iter(jax.random.split(jax.random.PRNGKey(seed), 11))
    r = lambda *shape: jax.random.normal(next(keys), shape)
    eq = Equalities(r(b, N - 1, nc), r(b, 1), r(0), r(b, nx), r(b, N - 1, 0), r(b, N - 1, 3))
    ineq = Inequalities(r(b, N - 1, na), r(b, 0), r(N - 1, nl), r(nl), r(b, N - 1, 1))
    return Duals(eq, ineq)


def test_max_violation_max_abs_and_dual_residual():
    c = example()
    e, h = c.eq, c.ineq
    eq = max(float(jnp.max(jnp.abs(a), initial=0.0)) for a in e)
    ineq = max(float(jnp.max(jnp.maximum(a, 0.0), initial=0.0)) for a in h)
    assert float(duals.max_violation(c)) == max(eq, ineq)
    every = np.concatenate([np.abs(np.ravel(a)) for a in jax.tree.leaves(c)])
    assert float(duals.max_abs(c)) == every.max()
    # the dual residual: equalities only, weighted by the penalties
    mu = jax.tree.map(lambda a: 2.0 * jnp.ones_like(a), c)
    c_half = jax.tree.map(jnp.zeros_like, c)
    assert float(duals.dual_residual(mu, c, c_half)) == 2.0 * eq


def test_the_coupling_penalty_ignores_the_goal_and_inequality_rows():
    mu = jax.tree.map(lambda a: jnp.full_like(a, 0.5), example())
    assert float(duals.coupling_penalty(mu)) == 0.5
    big = mu._replace(
        eq=mu.eq._replace(goal_agents=mu.eq.goal_agents * 1e3),
        ineq=jax.tree.map(lambda a: a * 1e3, mu.ineq),
    )
    assert float(duals.max_abs(big)) == 500.0
    assert float(duals.coupling_penalty(big)) == 0.5  # the split's penalty
    stiff = mu._replace(eq=mu.eq._replace(align=mu.eq.align.at[0, 1, 2].set(7.0)))
    assert float(duals.coupling_penalty(stiff)) == 7.0


def test_update_multipliers_clips_equalities_and_projects_inequalities():
    c = example(1)
    lam = jax.tree.map(jnp.zeros_like, c)
    mu = jax.tree.map(lambda a: 10.0 * jnp.ones_like(a), c)
    new = duals.update_multipliers(lam, mu, c, lambda_max=5.0)
    assert isinstance(new, Duals) and isinstance(new.eq, Equalities)
    for a, v in zip(new.eq, c.eq):
        np.testing.assert_array_equal(a, jnp.clip(10.0 * v, -5.0, 5.0))
    for a, v in zip(new.ineq, c.ineq):
        np.testing.assert_array_equal(a, jnp.clip(10.0 * v, 0.0, 5.0))


def test_agent_slices_have_named_fields():
    c = example(2)
    a = duals.agent_duals(c)
    assert a.stage is c.eq.stage and a.terminal is c.eq.terminal
    assert a.goal is c.eq.goal_agents and a.copies is c.eq.copies
    assert a.ineq is c.ineq.agents and a.ineq_N is c.ineq.agents_N
    one = jax.tree.map(lambda x: x[1], a)
    assert one.stage.shape == (N - 1, nc) and one.terminal.shape == (1,)


def test_team_constraint_values_have_the_documented_shapes():
    config = r19("r19_3di_3d", ["problem.knots=5"])
    team, data, guess = build.from_config(config)
    XL, XA = tm.simulate(team, data, guess.UL, guess.UA)
    c = duals.constraint_values(team, data, XL, guess.UL, XA, guess.UA)
    b, n = team.num_agents, 5
    assert c.eq.stage.shape[:2] == (b, n - 1) and c.eq.terminal.shape == (b, 1)
    assert c.eq.goal_agents.shape[0] == b and c.eq.copies.shape == (b, n - 1, 0)
    assert c.ineq.agents.shape[:2] == (b, n - 1) and c.ineq.load.shape[0] == n - 1


@pytest.mark.parametrize(
    "name, overrides",
    [
        ("r19_3quad", []),  # the force model with the cables along: alignment and pull rows
        ("r19_3quad", ["problem.cable_model=tension"]),
        ("ral20_doorway", []),  # the bodies' limits and obstacles
    ],
    ids=["force-along", "tension", "limits"],
)
def test_joint_rows_match_the_joint_problems_own_constraints(name, overrides):
    """`joint.joint_rows` of the team's constraint values (the Duals layout ADMM keeps) equals
    the joint problem's own constraints at the same trajectories, row for row; only the
    initial knot's distance rows differ (the team layer counts them as met)."""
    import jaxadmm
    from jaxadmm.core import constraints as cons
    from jaxadmm.core import ilqr
    from jaxadmm.team import joint

    config = jaxadmm.load_config(CONFIGS / f"{name}.toml", overrides)
    with build.precision(config):
        team, data, guess = build.from_config(config)
        prob = joint.JointProblem(team)
        V = prob.pack_trajectory(guess.UL, guess.UA)
        Z = ilqr.rollout(prob, data, prob.pack(data.x0_load, data.x0_agents), V)
        XL, XA = prob.unpack_trajectory(Z, team.load.nx)
        expected = cons.evaluate(prob, data, Z, V)
        values = duals.constraint_values(team, data, XL, guess.UL, XA, guess.UA)
        got = joint.joint_rows(team, values)
    nc = values.eq.stage.shape[-1]
    distance_at_start = np.arange(team.num_agents) * nc + nc - 1
    expected = expected._replace(eq=expected.eq.at[0, distance_at_start].set(0.0))
    assert [a.shape for a in got] == [a.shape for a in expected]
    assert all(a.size for a in (got.eq, got.ineq, got.eq_N))
    for g, e in zip(got, expected):
        np.testing.assert_allclose(g, e, rtol=1e-12, atol=1e-12)
