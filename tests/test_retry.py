"""ADMM's second solve after one that did not converge (`solver.retry_start`,
`solve.with_retry`): the rule by cable model and agents, its validation, and the plan kept,
checked against independent solves from each start."""

import dataclasses

import numpy as np
import pytest
from conftest import CONFIGS

import jaxadmm
from jaxadmm.app import results as io
from jaxadmm.app import solve as solver
from jaxadmm.app.batch import problem_configs, sample_formations, solve_batch

R19 = CONFIGS / "r19_3quad.toml"
# too few outer iterations for the first solve to converge: the second one always runs
SHORT = ["solver.max_outer_iterations=4"]


def test_the_automatic_retry_starts_from_the_start_the_first_did_not_use():
    force = jaxadmm.load_config(R19)
    assert force.agent_start() == "tracking" and force.retry_start() == "rollout"
    level = force.replace(solver={"presolve_agents": "rollout"})
    assert level.retry_start() == "tracking"
    # the tension model's quadrotors start from the rollout: the retry from the tracking solve
    tension = jaxadmm.load_config(CONFIGS / "ral20_doorway.toml")
    assert tension.agent_start() == "rollout" and tension.retry_start() == "tracking"
    # point masses start carried whatever the start: nothing to retry; nor without a presolve
    assert jaxadmm.load_config(CONFIGS / "r19_3di_3d.toml").retry_start() is None
    assert force.replace(solver={"presolve": False}).retry_start() is None
    assert force.replace(solver={"retry_start": "none"}).retry_start() is None


@pytest.mark.parametrize(
    "path, overrides",
    [
        (R19, ["solver.retry_start=tracking"]),  # the first solve's own start
        (R19, ["solver.presolve_agents=rollout", "solver.retry_start=rollout"]),
        (CONFIGS / "r19_3di_3d.toml", ["solver.retry_start=rollout"]),  # point masses
        (R19, ["solver.presolve=false", "solver.retry_start=rollout"]),
        (R19, ["solver.retry_start=twice"]),
    ],
)
def test_a_retry_start_that_cannot_differ_names_the_field(path, overrides):
    with pytest.raises(jaxadmm.ConfigError, match="solver.retry_start"):
        jaxadmm.load_config(path, overrides)


@pytest.fixture(scope="module")
def short():
    """R19 C with a budget too small to converge: the solve (with its retry) and the two
    solves from each start alone."""
    config = jaxadmm.load_config(R19, SHORT)
    alone = config.replace(solver={"retry_start": "none"})
    level = config.replace(solver={"presolve_agents": "rollout", "retry_start": "none"})
    return config, jaxadmm.solve(config), jaxadmm.solve(alone), jaxadmm.solve(level)


def test_the_second_solve_is_the_other_start_solved_alone(short):
    config, sol, first, second = short
    assert not first.converged and sol.retry is not None
    retry = sol.retry
    assert retry["agent_start"] == "rollout"
    for key, ref in (("first", first), ("retry", second)):
        got = retry[key]
        assert got["status"] == ref.status and got["converged"] == ref.converged
        assert got["outer_iterations"] == ref.outer_iterations
        np.testing.assert_allclose(got["cost"], ref.cost, rtol=1e-12)
        np.testing.assert_allclose(got["max_violation"], ref.max_violation, rtol=1e-12)
    # neither converged nor feasible: the plan kept is the one with the lower max |c|,
    # returned as it is
    assert not first.stop_tests["primal"]["passed"] and not second.stop_tests["primal"]["passed"]
    kept = second if second.max_violation < first.max_violation else first
    assert retry["kept"] == ("retry" if kept is second else "first")
    np.testing.assert_allclose(sol.agent_controls, kept.agent_controls, rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(sol.cost, kept.cost, rtol=1e-12)
    assert sol.status == kept.status and sol.outer_iterations == kept.outer_iterations
    assert sol.config.name == config.name  # the config asked for, not the retry's
    out = io.summary(sol)
    assert out["retry"] == retry
    assert out["agent_start"] == ("rollout" if kept is second else "tracking")


def feasible(sol, **changes):
    """sol passing the primal test (its dual test still failing), with changes."""
    tests = {**sol.stop_tests, "primal": {**sol.stop_tests["primal"], "passed": True}}
    return dataclasses.replace(sol, stop_tests=tests, **changes)


def test_the_kept_plan_prefers_convergence_then_feasibility_then_cost(short):
    _, _, first, second = short
    kept = lambda a, b: solver.with_retry(a, b, "rollout").retry["kept"]  # noqa: E731
    converged = dataclasses.replace(second, converged=True, max_violation=1.0)
    assert kept(first, converged) == "retry"
    assert kept(feasible(first), converged) == "retry"  # converged beats feasible
    # neither converged: a plan that passes the primal test beats one that does not
    assert kept(feasible(first, max_violation=1e-5), second) == "first"
    assert kept(first, feasible(second, max_violation=1e-5)) == "retry"
    # both feasible: the lower cost, whatever their max |c|
    a = feasible(first, cost=5.0, max_violation=3e-5)
    b = feasible(second, cost=5.1, max_violation=3e-6)
    assert kept(a, b) == "first" and kept(b, a) == "retry"
    # neither feasible: the lower max |c|, NaN the worst; a tie keeps the first
    nan = dataclasses.replace(second, max_violation=float("nan"))
    assert kept(first, nan) == "first" and kept(nan, first) == "retry"
    assert kept(first, dataclasses.replace(second, max_violation=first.max_violation)) == "first"
    worse = dataclasses.replace(second, max_violation=first.max_violation * 2)
    out = solver.with_retry(first, worse, "rollout")
    assert out.retry["kept"] == "first" and out.cost == first.cost


def test_a_batch_retries_its_unconverged_problems_as_single_solves_do(short):
    config = short[0]
    batch = solve_batch(config, 2, seed=3, progress=False, scheduler="loop")
    configs = problem_configs(config, sample_formations(config, 2, 3))
    for got, c in zip(batch.solutions, configs):
        ref = jaxadmm.solve(c)
        assert got.retry is not None and got.retry["kept"] == ref.retry["kept"]
        for key in ("first", "retry"):
            assert got.retry[key]["outer_iterations"] == ref.retry[key]["outer_iterations"]
            np.testing.assert_allclose(got.retry[key]["cost"], ref.retry[key]["cost"], rtol=1e-9)
        np.testing.assert_allclose(got.cost, ref.cost, rtol=1e-9)
    summary = batch.summary()
    assert summary["num_retried"] == 2
    # the lanes computed both solves' outer iterations
    assert batch.lane_iterations == sum(
        s.retry["first"]["outer_iterations"] + s.retry["retry"]["outer_iterations"]
        for s in batch.solutions
    )
