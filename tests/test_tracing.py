"""Numbers are arrays, structure is static: a solver traced for one team is reused for other
numbers (masses, references, settings) without tracing again, and only a change of structure
(shapes) traces anew. Counted with chex.assert_max_traces."""

import chex
import jax
import numpy as np
import pytest
from conftest import r19

from jaxadmm.app import build
from jaxadmm.app import solve as solve_module
from jaxadmm.core import ilqr
from jaxadmm.team import admm

SMALL = ["problem.knots=5", "solver.max_outer_iterations=4", "solver.inner_max_iterations=5"]


def team_problem(extra=()):
    config = r19("r19_3di_3d", SMALL + list(extra))
    team, data, guess = build.from_config(config)
    return config, team, data, guess


def traced_once(team, static):
    def solve(data, UL, UA, settings):
        return admm.solve.__wrapped__(team, data, UL, UA, settings, **static)

    return jax.jit(chex.assert_max_traces(solve, n=1))


def test_admm_other_numbers_reuse_the_trace():
    chex.clear_trace_counter()
    config, team, data, guess = team_problem()
    static = solve_module.admm_static(config, "admm")
    fn = traced_once(team, static)
    settings = solve_module.admm_settings(config)
    first = fn(data, guess.UL, guess.UA, settings)

    _, team2, data2, guess2 = team_problem(["load.mass=0.7", "agent.mass=1.3"])
    assert team2 == team
    other = settings._replace(penalty_initial=3.0, constraint_tolerance=1e-3)
    second = fn(data2, guess2.UL * 1.01, guess2.UA, other)  # traced once: no AssertionError
    assert np.all(np.isfinite(first.cost)) and np.all(np.isfinite(second.cost))
    assert float(first.cost) != float(second.cost)


def test_a_new_shape_traces_again():
    """The counter works: a different number of knots is a new structure."""
    chex.clear_trace_counter()
    config, team, data, guess = team_problem()
    fn = traced_once(team, solve_module.admm_static(config, "admm"))
    fn(data, guess.UL, guess.UA, solve_module.admm_settings(config))
    _, team6, data6, guess6 = team_problem(["problem.knots=6"])
    with pytest.raises(AssertionError, match="traced"):
        fn(data6, guess6.UL, guess6.UA, solve_module.admm_settings(config))


def test_ilqr_settings_are_numbers():
    chex.clear_trace_counter()
    config, team, data, guess = team_problem()
    problem = team.load_problem

    def solve(d, x0, U0, settings):
        return ilqr.solve.__wrapped__(problem, d, x0, U0, settings, 20)

    fn = jax.jit(chex.assert_max_traces(solve, n=1))
    a = fn(data.load, data.x0_load, guess.UL, ilqr.Settings())
    b = fn(data.load, data.x0_load, guess.UL * 0.5, ilqr.Settings(cost_tolerance=1e-3, rho_max=1e6))
    assert int(a.status) in (0, 1) and int(b.status) in (0, 1)
