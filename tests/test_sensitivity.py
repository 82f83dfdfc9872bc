"""Sensitivity coordination (`jaxadmm/team/sensitivity.py`): the load's sensitivity against
central differences of its objective, the agents' added term against its formula, the
option's validation and where "auto" turns it on."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from conftest import CONFIGS

import jaxadmm
from jaxadmm.app import build
from jaxadmm.app import config as config_module
from jaxadmm.app import solve as solver
from jaxadmm.core import ilqr
from jaxadmm.team import admm, sensitivity, subproblems

# tolerance of a central difference with step 1e-6 in float64 (truncation ~1e-12 · f''')
FD_RTOL = 1e-5


def tension_team(overrides=()):
    """A small tension-model team without position copies (3 double integrators, 8 knots)."""
    config = jaxadmm.load_config(
        CONFIGS / "r19_3di_3d.toml",
        ["problem.cable_model=tension", "problem.knots=8", *overrides],
    )
    return config, *build.from_config(config)


@pytest.fixture(scope="module")
def iterate():
    config, team, data, guess = tension_team()
    settings = solver.admm_settings(config)
    it = admm.init(team, data, guess.UL, guess.UA, settings, presolve="team").state
    return team, data, it


def test_load_sensitivity_is_the_gradient_of_the_load_objective(iterate):
    team, data, it = iterate
    g = sensitivity.load_sensitivity(team, data, it.XA, it.UA, it.lam, it.mu, it.UL)
    assert g.shape == (team.num_agents, it.XA.shape[1], team.dim)
    base = subproblems.LoadData(data.load, data.cable_length, it.XA, it.UA, data.env, it.lam, it.mu)
    P = sensitivity.LoadWithInputs(team)

    def JL(W):
        return ilqr.objective(P, (base, W), ilqr.rollout(P, (base, W), data.x0_load, it.UL), it.UL)

    W, eps = it.XA[:, :, : team.dim], 1e-6
    # with the agents' own positions as inputs it is the load subproblem's objective, but
    # its constant Σλ²/2μ
    plain = subproblems.LoadSubproblem(team)
    X = ilqr.rollout(plain, base, data.x0_load, it.UL)
    ref = ilqr.objective(plain, base, X, it.UL) - plain.objective_constant(base)
    np.testing.assert_allclose(float(JL(W)), float(ref), rtol=1e-12)
    for i, k, j in ((0, 2, 0), (1, 5, 2), (2, 6, 1)):
        e = jnp.zeros_like(W).at[i, k, j].set(eps)
        fd = (JL(W + e) - JL(W - e)) / (2 * eps)
        assert abs(float(g[i, k, j]) - float(fd)) <= FD_RTOL * (1 + abs(float(fd)))
    # the last knot's positions enter no dynamics step
    np.testing.assert_array_equal(g[:, -1], 0.0)
    assert float(jnp.abs(g).max()) > 0


def test_coordinated_agent_adds_the_linear_and_proximal_terms(iterate):
    team, data, it = iterate
    n, N = team.dim, it.XA.shape[1]
    d = jax.tree.map(
        lambda a: a[1], subproblems._agent_data(team, data, it.XL, it.UL, it.XA, it.lam, it.mu)
    )
    rng = np.random.default_rng(0)
    G = jnp.asarray(rng.normal(size=(N, n)))
    R = it.XA[1, :, :n] + 0.01 * jnp.asarray(rng.normal(size=(N, n)))
    s = 0.7
    plain, coord = subproblems.AgentSubproblem(team), sensitivity.CoordinatedAgent(team)
    X = ilqr.rollout(plain, d, data.x0_agents[1], it.UA[1])
    np.testing.assert_allclose(X, ilqr.rollout(coord, (d, G, R, s), data.x0_agents[1], it.UA[1]))
    added = ilqr.objective(coord, (d, G, R, s), X, it.UA[1]) - ilqr.objective(plain, d, X, it.UA[1])
    # Σ_k ½ s ‖r_k − r̄_k + g_k/s‖² = Σ_k (g_kᵀ r_k + ½ s ‖r_k − r̄_k‖²) + const
    r = np.asarray(X[:, :n])
    ref = 0.5 * s * np.sum((r - np.asarray(R) + np.asarray(G) / s) ** 2)
    np.testing.assert_allclose(float(added), ref, rtol=1e-10)


def test_check_names_what_the_coordination_needs():
    _, team, _, _ = tension_team()
    sensitivity.check(team, "sensitivity", "load_first")
    sensitivity.check(team, "none", "agents_first")
    with pytest.raises(ValueError, match="load-first order"):
        sensitivity.check(team, "sensitivity", "agents_first")
    with pytest.raises(ValueError, match="coordination: must be one of"):
        sensitivity.check(team, "sensitvity", "load_first")
    _, force, _, _ = tension_team(["problem.cable_model=force"])
    with pytest.raises(ValueError, match="tension model without position copies"):
        sensitivity.check(force, "sensitivity", "load_first")


def test_auto_turns_it_on_only_for_the_tension_model_without_copies():
    tension, *_ = tension_team()
    assert tension.coordination("admm") == "sensitivity"
    assert tension.coordination("admm-parallel") == "none"
    assert tension.coordination("joint") == "none"
    copies, *_ = tension_team(["solver.position_copies=true"])
    assert copies.coordination("admm") == "none"
    force, *_ = tension_team(["problem.cable_model=force"])
    assert force.coordination("admm") == "none"
    off, *_ = tension_team(["solver.coordination=none"])
    assert off.coordination("admm") == "none"


def test_the_automatic_inner_caps_follow_the_coordination():
    tension, *_ = tension_team()
    # the coordination's first-order term needs solved subproblems; plain ADMM takes inexact ones
    assert tension.inner_caps("admm") == (100, 100)
    assert tension.inner_caps("admm-parallel") == (5, 100)
    off, *_ = tension_team(["solver.coordination=none"])
    assert off.inner_caps("admm") == (5, 100)
    assert solver.admm_settings(off).inner_iterations == 5
    assert solver.admm_static(off, "admm")["inner_max_iterations"] == 100
    # an explicit cap holds under either coordination; the first cap defaults to it
    fixed, *_ = tension_team(["solver.inner_max_iterations=20"])
    assert fixed.inner_caps("admm") == fixed.inner_caps("admm-parallel") == (20, 20)
    first, *_ = tension_team(["solver.inner_first_max_iterations=30"])
    assert first.inner_caps("admm") == (100, 30) and first.inner_caps("admm-parallel") == (5, 30)


def test_the_automatic_first_knot_ratio_follows_the_cable_model():
    tension, *_ = tension_team()
    force, *_ = tension_team(["problem.cable_model=force"])
    # stiffer first knot on the force model, uniform penalties on the tension model
    assert tension.first_knot_ratio() == 1.0
    assert force.first_knot_ratio() == config_module.FIRST_KNOT_RATIO_FORCE > 1.0
    assert solver.admm_settings(force).first_knot_penalty_ratio == force.first_knot_ratio()
    fixed, *_ = tension_team(["solver.first_knot_penalty_ratio=3"])  # an explicit value holds
    assert fixed.first_knot_ratio() == 3.0
    with pytest.raises(jaxadmm.ConfigError, match="solver.first_knot_penalty_ratio"):
        tension_team(["solver.first_knot_penalty_ratio=-1"])


def test_the_automatic_newton_ratio_follows_the_cable_model():
    tension, team, data, guess = tension_team()
    force, *_ = tension_team(["problem.cable_model=force"])
    # the force model's Newton rows start stiffer than the tension model's
    assert tension.newton_ratio() == config_module.NEWTON_RATIO_TENSION
    assert force.newton_ratio() == config_module.NEWTON_RATIO_FORCE > tension.newton_ratio()
    for config in (tension, force):
        assert solver.admm_settings(config).newton_penalty_ratio == config.newton_ratio()
    # and ADMM's first penalties carry it: the Newton rows at ratio·μ₀, the distance at μ₀
    settings = solver.admm_settings(tension)
    mu = admm.init(team, data, guess.UL, guess.UA, settings).state.mu
    mu0 = float(settings.penalty_initial)
    np.testing.assert_allclose(mu.eq.stage[..., :-1], mu0 * tension.newton_ratio(), rtol=1e-15)
    np.testing.assert_allclose(mu.eq.stage[..., -1], mu0, rtol=1e-15)
    fixed, *_ = tension_team(["solver.newton_penalty_ratio=0.5"])  # an explicit value holds
    assert fixed.newton_ratio() == 0.5
    with pytest.raises(jaxadmm.ConfigError, match="solver.newton_penalty_ratio"):
        tension_team(["solver.newton_penalty_ratio=-1"])


@pytest.mark.parametrize(
    "overrides, match",
    [
        (["problem.cable_model=force", "solver.coordination=sensitivity"], "solver.coordination"),
        (["solver.position_copies=true", "solver.coordination=sensitivity"], "position_copies"),
        (["solver.coordination=newton"], "solver.coordination"),
        (["solver.sensitivity_weight=0"], "solver.sensitivity_weight"),
        (["solver.sensitivity_start=-1"], "solver.sensitivity_start"),
        (["solver.sensitivity_penalty_scaling=0.9"], "solver.sensitivity_penalty_scaling"),
        (["solver.sensitivity_penalty_initial=0"], "solver.sensitivity_penalty_initial"),
    ],
)
def test_bad_coordination_settings_name_the_field(overrides, match):
    with pytest.raises(jaxadmm.ConfigError, match=match):
        tension_team(overrides)


def test_the_coordination_starts_from_its_own_initial_penalties():
    config, team, data, guess = tension_team(["solver.sensitivity_penalty_initial=0.004"])
    settings = solver.admm_settings(config)
    ratio = float(settings.newton_penalty_ratio)
    for coordination, mu0 in (("sensitivity", 0.004), ("none", float(settings.penalty_initial))):
        mu = admm.init(team, data, guess.UL, guess.UA, settings, coordination=coordination)
        mu = mu.state.mu
        # the Newton rows (all stage columns but the last, the distance) at ratio·μ₀
        np.testing.assert_allclose(mu.eq.stage[..., :-1], mu0 * ratio, rtol=1e-15)
        np.testing.assert_allclose(mu.eq.stage[..., -1], mu0, rtol=1e-15)
        for leaf in jax.tree.leaves(mu.ineq):
            np.testing.assert_allclose(leaf, mu0, rtol=1e-15)
    assert mu0 != 0.004  # the two settings differ, so the test tells them apart


def test_parallel_admm_refuses_an_explicit_sensitivity_coordination():
    config, *_ = tension_team(["solver.coordination=sensitivity"])
    with pytest.raises(jaxadmm.ConfigError, match="needs method 'admm'"):
        jaxadmm.solve(config, "admm-parallel")


def test_fallback_returns_to_the_start_and_goes_on_as_plain_admm():
    # a fallback ratio of 1 falls back at the first outer iteration from the start whose
    # violation is above the lowest so far
    config, team, data, guess = tension_team(["solver.max_outer_iterations=40"])
    settings = solver.admm_settings(config)._replace(
        sensitivity_start=2, sensitivity_fallback=1.0, penalty_hold=0
    )
    kw = dict(presolve="team")
    s = admm.init(team, data, guess.UL, guess.UA, settings, 40, coordination="sensitivity", **kw)
    assert int(s.state.guard.at) == -1
    step = jax.jit(
        lambda s, c: admm.step(team, data, s, settings, coordination=c), static_argnums=1
    )
    while int(s.state.guard.at) < 0 and int(s.iteration) < 40:
        prev, s = s, step(s, "sensitivity")
    at = int(s.state.guard.at)
    assert at >= 2 and at == int(s.iteration) - 1
    # the violation that triggered it is recorded; the iterate is the one saved at the start
    assert float(s.history.history.max_violation[at]) > float(prev.state.guard.lowest)
    saved = s.state.guard.saved
    for a, b in zip(saved[:4], (s.state.XL, s.state.UL, s.state.XA, s.state.UA)):
        np.testing.assert_array_equal(a, b)
    # from there on the outer iterations are plain ADMM's (both terms zero, its own growth)
    plain = s._replace(state=s.state._replace(guard=None))
    a, b = step(s, "sensitivity"), step(plain, "none")
    np.testing.assert_allclose(a.state.XA, b.state.XA, rtol=1e-9, atol=1e-12)
    np.testing.assert_allclose(a.state.XL, b.state.XL, rtol=1e-9, atol=1e-12)
    for m, n in zip(jax.tree.leaves(a.state.mu), jax.tree.leaves(b.state.mu)):
        np.testing.assert_allclose(m, n, rtol=1e-12)
    # the solve reports where it fell back
    sol = jaxadmm.solve(
        config.replace(
            solver={"sensitivity_start": 2, "sensitivity_fallback": 1.0, "max_outer_iterations": 40}
        ),
        "admm",
    )
    assert sol.summary()["coordination"] == "sensitivity"
    assert sol.coordination_fallback is not None and sol.coordination_fallback >= 2
    assert sol.summary()["coordination_fallback"] == sol.coordination_fallback
