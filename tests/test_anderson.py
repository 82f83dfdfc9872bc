"""Anderson acceleration: the extrapolation against NumPy's least squares and the exact
solution of a linear fixed point; ADMM with it stops only at iterates its subproblems
produced (the plan is the rollout of its controls) and reports its stop tests honestly."""

import jax.numpy as jnp
import numpy as np
import pytest
from conftest import CONFIGS

import jaxadmm
from jaxadmm.app import build
from jaxadmm.team import admm, anderson
from jaxadmm.team import model as tm

# float64 rounding of a 6×6 least-squares problem and a 4-D linear solve
TOL = 1e-9


def _linear_map(n=4, seed=0):
    rng = np.random.default_rng(seed)
    A = rng.normal(size=(n, n))
    A *= 0.9 / np.max(np.abs(np.linalg.eigvals(A)))  # a contraction, spectral radius 0.9
    b = rng.normal(size=n)
    return A, b, np.linalg.solve(np.eye(n) - A, b)


def _iterates(A, b, x0, k):
    xs = [x0]
    for _ in range(k):
        xs.append(A @ xs[-1] + b)
    return xs


def test_extrapolation_matches_numpy_least_squares():
    A, b, _ = _linear_map(n=6)
    xs = _iterates(A, b, np.ones(6), 3)  # three points and their images, memory of 5
    mem = anderson.init(5, 6, jnp.float64)
    for x, fx in zip(xs[:-1], xs[1:]):
        mem = anderson.push(mem, jnp.asarray(x), jnp.asarray(fx))
    assert int(mem.count) == 3
    X, F = np.array(xs[:-1]), np.array(xs[1:])
    G = F - X
    dG, dF = np.diff(G, axis=0), np.diff(F, axis=0)
    gamma = np.linalg.lstsq(dG.T, G[-1], rcond=None)[0]
    np.testing.assert_allclose(anderson.extrapolate(mem), F[-1] - dF.T @ gamma, atol=TOL)


def test_full_memory_solves_a_linear_fixed_point_exactly():
    """On f(x) = Ax + b in n dimensions, n + 1 points of the plain iteration span the Krylov
    space: the extrapolation is the fixed point (I − A)⁻¹b, which the plain iteration only
    approaches at the rate 0.9."""
    A, b, star = _linear_map(n=4)
    xs = _iterates(A, b, np.zeros(4), 5)
    mem = anderson.init(4, 4, jnp.float64)
    for x, fx in zip(xs[:-1], xs[1:]):
        mem = anderson.push(mem, jnp.asarray(x), jnp.asarray(fx))
    np.testing.assert_allclose(anderson.extrapolate(mem), star, atol=1e-7)
    assert np.max(np.abs(xs[-1] - star)) > 1e-2


def test_memory_keeps_the_newest_and_clears():
    mem = anderson.init(2, 1, jnp.float64)
    for v in range(5):
        mem = anderson.push(mem, jnp.array([float(v)]), jnp.array([v + 0.5]))
    assert int(mem.count) == 3
    np.testing.assert_array_equal(mem.X[:, 0], [2.0, 3.0, 4.0])
    # one point: nothing to extrapolate from, the newest image
    one = anderson.push(anderson.clear(mem), jnp.array([1.0]), jnp.array([2.0]))
    assert int(one.count) == 1 and float(anderson.extrapolate(one)[0]) == 2.0


def _accelerated(overrides=()):
    config = jaxadmm.load_config(
        CONFIGS / "r19_3di_3d.toml",
        ["solver.anderson_memory=5", "solver.anderson_guard=1.5", *overrides],
    )
    return config, jaxadmm.solve(config, "admm")


def _is_rollout(config, sol):
    team, data, _ = build.from_config(config)
    XL, XA = tm.simulate(
        team, data, jnp.asarray(sol.load_controls), jnp.asarray(sol.agent_controls)
    )
    np.testing.assert_allclose(sol.load_states, XL, atol=TOL)
    np.testing.assert_allclose(sol.agent_states, XA, atol=TOL)


def test_accelerated_admm_converges_at_a_plan_of_its_subproblems():
    config, sol = _accelerated()
    assert sol.status == "converged"
    assert sol.stop_tests["primal"]["passed"] and sol.stop_tests["dual"]["passed"]
    assert sol.max_violation <= config.solver["constraint_tolerance"]
    assert sol.history["max_violation"][-1] == pytest.approx(sol.max_violation)
    _is_rollout(config, sol)


def test_accelerated_admm_at_the_cap_returns_a_plain_iterate():
    """The last outer iteration never extrapolates: the plan at the iteration cap is one the
    subproblems produced, with the residuals of its own outer iteration (the last one's, or,
    where the last outer iteration rejected the extrapolated point it started from, those of
    the plain iterate it went back to: a row of the history either way)."""
    config, sol = _accelerated(["solver.max_outer_iterations=30", "solver.anderson_start=5"])
    assert sol.status == "iteration cap" and sol.outer_iterations == 30
    rows = np.asarray(sol.history["max_violation"])
    assert np.any(np.isclose(rows, sol.max_violation, rtol=1e-12, atol=0.0))
    _is_rollout(config, sol)


def test_acceleration_needs_plain_coordination():
    config = jaxadmm.load_config(CONFIGS / "r19_3di_3d.toml")
    team, data, guess = build.from_config(config)
    with pytest.raises(ValueError, match="anderson_memory"):
        admm.init(team, data, guess.UL, guess.UA, anderson_memory=3, coordination="sensitivity")
