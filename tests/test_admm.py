"""ADMM on the R19 problems: convergence, the exported result re-simulated by an independent
NumPy model, the batched agent block equal to agents solved one by one, one trace whatever b."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
import reference_sim
from conftest import CONFIGS, r19

import jaxadmm
from jaxadmm.app import build
from jaxadmm.app import results as io
from jaxadmm.app import solve as solver
from jaxadmm.app.config import DISTANCE_RATIO_FORCE, GOAL_RATIO_FORCE
from jaxadmm.core import ilqr
from jaxadmm.core.status import Status
from jaxadmm.team import admm, duals, joint, presolve, subproblems
from jaxadmm.team import model as tm

# the R19 tuned schedule of experiments/reproduce_r19.py: small penalties held for 50 outer
# iterations, the Newton rows smaller still, then a gentle growth; with its team presolve
TUNED = [CONFIGS / "overlays" / "r19_budget.toml", CONFIGS / "overlays" / "r19_tuned.toml"]


@pytest.fixture(scope="module")
def di3_admm(tmp_path_factory):
    config = r19("r19_3di_3d", overlays=TUNED)
    sol = jaxadmm.solve(config, "admm")
    out = jaxadmm.save(sol, tmp_path_factory.mktemp("di3") / "run")
    return config, sol, out


@pytest.fixture(scope="module")
def di3_joint():
    config = r19("r19_3di_3d")
    return jaxadmm.solve(config, "joint")


def test_admm_converges_and_reaches_the_goal(di3_admm):
    config, sol, _ = di3_admm
    assert sol.converged and sol.status == "converged"
    assert sol.max_violation <= config.solver["constraint_tolerance"]
    assert sol.max_cable_length_error_m <= 1e-4
    np.testing.assert_allclose(sol.load_states[-1, :3], [10.0, 0.0, 0.0], atol=1e-2)
    # the history ends where the solution is
    assert sol.history["max_violation"][-1] == pytest.approx(sol.max_violation)
    assert len(sol.history["cost"]) == sol.outer_iterations


def test_inner_stops_are_counted(di3_admm, di3_joint):
    """Every outer iteration counts the 1 + b subproblem statuses; the summary totals them and
    a converged inner solve is one whose unregularised step was stationary."""
    config, sol, out = di3_admm
    rows = sol.history["inner_statuses"]
    assert rows.shape == (sol.outer_iterations, len(Status))
    np.testing.assert_array_equal(rows.sum(axis=1), 1 + config.problem["num_agents"])
    assert rows[:, Status.RUNNING].sum() == 0
    total = {Status(i).label: int(n) for i, n in enumerate(rows.sum(axis=0)) if n}
    assert sol.inner_stops == total
    _, summary = io.load_result(out)
    assert summary["inner_stops"] == total
    # the joint solve: one inner iLQR solve per outer iteration
    assert sum(di3_joint.inner_stops.values()) == di3_joint.outer_iterations


def test_exported_result_is_physically_consistent(di3_admm):
    _, sol, out = di3_admm
    arrays, summary = io.load_result(out)
    sim = reference_sim.resimulate(arrays, summary["model"])
    assert sim["max_state_error"] < 1e-8
    assert sim["cable_length_error"].max() < 1e-4
    # Newton's third law on the exported forces: force on the load = −force on the agent
    d, b = 3, 3
    f_load = arrays["load_controls"].reshape(-1, b, d)
    f_agent = np.transpose(arrays["agent_controls"][:, :, d:], (1, 0, 2))
    np.testing.assert_allclose(f_load, -f_agent, atol=1e-3)


def test_joint_matches_the_ipopt_optimum(di3_joint):
    # CasADi + Ipopt on the same transcription: 3.434193 (experiments/baselines/ipopt_joint.py)
    assert di3_joint.converged
    assert di3_joint.cost == pytest.approx(3.434193, rel=1e-5)
    assert di3_joint.max_violation < 1e-5


def test_admm_cost_within_one_percent_of_joint(di3_admm, di3_joint):
    _, sol, _ = di3_admm
    gap = sol.cost / di3_joint.cost - 1.0
    assert gap >= -1e-3  # the joint optimum is a lower bound here
    assert gap <= 0.01  # measured +0.0002 % (+0.013 % with the old schedule)


def test_admm_on_c_is_within_one_percent_of_the_joint_solve():
    # R19 C, 3 quadrotors: with the old schedule (μ growing to 100 within 10 iterations) ADMM
    # stopped at 3.4627, +5 % over the joint solve's 3.297704 (see README, ADMM notes)
    config = r19("r19_3quad", overlays=TUNED)
    sol = jaxadmm.solve(config, "admm")
    joint = jaxadmm.solve(r19("r19_3quad", ["solver.max_outer_iterations=30"]), "joint")
    assert sol.converged and sol.max_violation <= 1e-4
    assert sol.max_cable_length_error_m <= 1e-4
    np.testing.assert_allclose(sol.load_states[-1, :3], [10.0, 0.0, 0.0], atol=1e-2)
    assert sol.cost <= 1.01 * joint.cost  # measured 3.290651, 0.2 % below it
    assert sol.cost <= 1.01 * 3.372497  # Ipopt's best known optimum


def test_penalties_are_held_then_grow_and_newton_rows_start_smaller():
    config = r19("r19_3di_3d")
    team, data, guess = build.from_config(config)
    settings = admm.Settings(
        penalty_initial=1e-2,
        newton_penalty_ratio=0.25,
        penalty_hold=3,
        penalty_scaling=2.0,
        constraint_tolerance=0.0,
    )
    s = admm.init(team, data, guess.UL, guess.UA, settings, 6)
    np.testing.assert_array_equal(s.state.mu.eq.stage[..., :-1], 2.5e-3)  # force rows
    np.testing.assert_array_equal(s.state.mu.eq.stage[..., -1], 1e-2)  # cable length rows
    np.testing.assert_array_equal(s.state.mu.eq.terminal, 1e-2)
    sol = admm.solve(team, data, guess.UL, guess.UA, settings, max_outer_iterations=6)
    # the penalty each outer iteration used (the largest row): 3 held, then doubled each time
    np.testing.assert_allclose(sol.history.penalty, [1e-2, 1e-2, 1e-2, 2e-2, 4e-2, 8e-2])
    np.testing.assert_allclose(sol.mu.eq.stage[..., :-1], 2.5e-3 * 16)


def _doubling_from(name, rows, ratio):
    """configs/NAME.toml with solver.ROWS_penalty_ratio = ratio and a hold of 2, its ADMM
    settings (the ratio checked) doubling every penalty without a ceiling, and the initial
    penalties. -> (config, settings, team, data, guess, mu)."""
    config = jaxadmm.load_config(
        CONFIGS / f"{name}.toml",
        [f"solver.{rows}_penalty_ratio={ratio}", "solver.penalty_hold_iterations=2"],
    )
    settings = solver.admm_settings(config)
    assert float(getattr(settings, f"{rows}_penalty_ratio")) == ratio
    team, data, guess = build.from_config(config)
    settings = settings._replace(penalty_scaling=2.0, penalty_max=1e300, constraint_tolerance=0.0)
    mu = admm.init(team, data, guess.UL, guess.UA, settings, 4).state.mu
    return config, settings, team, data, guess, mu


def test_the_distance_rows_start_at_their_own_penalty_ratio():
    force = jaxadmm.load_config(CONFIGS / "r19_3di_3d.toml")
    tension = jaxadmm.load_config(CONFIGS / "ral20_doorway.toml")
    assert float(solver.admm_settings(force).distance_penalty_ratio) == DISTANCE_RATIO_FORCE
    assert force.distance_ratio() == DISTANCE_RATIO_FORCE > tension.distance_ratio() == 1.0
    config, settings, team, data, guess, mu = _doubling_from("r19_3di_3d", "distance", 4)
    mu0, newton = float(settings.penalty_initial), float(settings.newton_penalty_ratio)
    np.testing.assert_array_equal(mu.eq.stage[..., -1], 4 * mu0)  # the distance at every knot
    np.testing.assert_array_equal(mu.eq.terminal, 4 * mu0)
    np.testing.assert_array_equal(mu.eq.stage[..., :-1], newton * mu0)  # the Newton rows
    np.testing.assert_array_equal(mu.eq.align, mu0)
    np.testing.assert_array_equal(mu.ineq.pull, mu0)
    # the schedule grows every row by the same factor: the ratio stays
    sol = admm.solve(team, data, guess.UL, guess.UA, settings, max_outer_iterations=4)
    np.testing.assert_allclose(sol.mu.eq.terminal, 4 * mu0 * 2**3)
    np.testing.assert_allclose(sol.mu.eq.stage[:, 1:, :-1], newton * mu0 * 2**3)


def test_the_goal_rows_start_at_their_own_penalty_ratio_and_the_split_s_penalty_ignores_them():
    force = jaxadmm.load_config(CONFIGS / "r19_2di_2d.toml")  # every body has a terminal goal
    tension = jaxadmm.load_config(CONFIGS / "ral20_doorway.toml")  # the load has one
    assert float(solver.admm_settings(force).goal_penalty_ratio) == GOAL_RATIO_FORCE
    assert force.goal_ratio() == GOAL_RATIO_FORCE > tension.goal_ratio() == 1.0
    config, settings, team, data, guess, mu = _doubling_from("r19_2di_2d", "goal", 300)
    mu0, distance = float(settings.penalty_initial), config.distance_ratio()
    assert mu.eq.goal_load.shape == (team.load.nx,) and mu.eq.goal_agents.shape[1] > 0
    np.testing.assert_array_equal(mu.eq.goal_load, 300 * mu0)
    np.testing.assert_array_equal(mu.eq.goal_agents, 300 * mu0)
    np.testing.assert_array_equal(mu.eq.terminal, distance * mu0)  # the coupling rows: as before
    np.testing.assert_array_equal(mu.eq.align, mu0)
    sol = admm.solve(team, data, guess.UL, guess.UA, settings, max_outer_iterations=4)
    np.testing.assert_allclose(sol.mu.eq.goal_agents, 300 * mu0 * 2**3)  # grown with the rest
    # the recorded penalty is the split's, the largest coupling row (the distance rows; from
    # the second outer iteration the first knot's at ten times the second's), not the goal
    # rows' larger one
    expected = distance * mu0 * np.array([1, 10, 20, 40])
    np.testing.assert_allclose(sol.history.penalty, expected)


def test_r19_a_with_the_defaults_converges_at_the_joint_optimum_from_its_own_plan():
    # R19 A (every body has a terminal goal): with the goal rows held as soft as the coupling
    # rows ADMM ended at the iteration cap 3-5 % above the optimum; near-hard from the start
    # (the force model's automatic goal ratio) it converges there
    config = jaxadmm.load_config(CONFIGS / "r19_2di_2d.toml")
    assert config.solver["method"] == "admm"
    sol = jaxadmm.solve(config)
    assert sol.converged and sol.max_violation <= 1e-4
    assert set(sol.stop_tests) == {"primal", "dual"}
    assert all(t["passed"] for t in sol.stop_tests.values())
    assert sol.outer_iterations < config.solver["max_outer_iterations"]
    np.testing.assert_allclose(sol.load_states[-1, :2], [10.0, 0.0], atol=1e-4)
    # the independent reference: the joint AL-iLQR started from ADMM's controls (the cold
    # joint solve from the config's guess ends at a local optimum 8.7 % above)
    team, data, _ = build.from_config(config)
    s = config.solver
    _, XL, UL, XA, UA = joint.solve(
        team,
        data,
        jnp.asarray(sol.load_controls),
        jnp.asarray(sol.agent_controls),
        solver.joint_settings(config),
        max_outer_iterations=s["max_outer_iterations"],
        inner_max_iterations=s["joint_inner_max_iterations"],
    )
    best = float(tm.team_cost(team, data, XL, UL, XA, UA))
    assert abs(sol.cost - best) <= 1e-2 * best  # measured 145.623498 against 145.623060
    cold = jaxadmm.solve(config, "joint")
    assert cold.converged and sol.cost < cold.cost


def test_the_first_knot_coupling_rows_take_their_penalty_ratio_from_the_second_iteration():
    config = jaxadmm.load_config(CONFIGS / "r19_3di_3d.toml")  # cables along themselves
    team, data, guess = build.from_config(config)
    settings = admm.Settings(
        penalty_initial=1e-2,
        newton_penalty_ratio=0.25,
        first_knot_penalty_ratio=10.0,
        penalty_hold=3,
        penalty_scaling=2.0,
        penalty_max=5e-2,
        constraint_tolerance=0.0,
    )
    mu = admm.init(team, data, guess.UL, guess.UA, settings, 6).state.mu
    assert mu.eq.align.shape[-1] == 3 and mu.ineq.pull.shape[-1] == 1  # cables along themselves
    np.testing.assert_array_equal(mu.eq.stage[..., :-1], 2.5e-3)  # uniform in the first
    np.testing.assert_array_equal(mu.eq.stage[..., -1], 1e-2)
    sol = admm.solve(team, data, guess.UL, guess.UA, settings, max_outer_iterations=6)
    # the largest row each outer iteration used: the first knot's ten times the others' from
    # the second, held to the third, then doubled up to its own ceiling 10·penalty_max
    np.testing.assert_allclose(sol.history.penalty, [1e-2, 1e-1, 1e-1, 2e-1, 4e-1, 5e-1])
    mu = sol.mu
    np.testing.assert_allclose(mu.eq.stage[:, 0, :-1], 4e-1)  # the force rows, grown ×16
    np.testing.assert_allclose(mu.eq.stage[:, 1:, :-1], 4e-2)
    for rows in (mu.eq.stage[..., -1:], mu.eq.align, mu.ineq.pull):  # capped
        np.testing.assert_allclose(rows[:, 0], 5e-1)
        np.testing.assert_allclose(rows[:, 1:], 5e-2)
    for rows in (mu.eq.terminal, mu.eq.goal_load, mu.eq.goal_agents, mu.ineq.agents):
        np.testing.assert_allclose(rows, 5e-2)  # rows without a first knot of coupling


def test_a_block_that_stopped_without_moving_reads_no_zero_dual_residual():
    """R19 B as shipped: late in the run the agents' inner solves often stop converged at
    their first pass, declining a step within their tolerance. The block takes that step
    (`ilqr.take_declined_step`), so no outer iteration's dual residual is exactly 0 and the stop's
    dual test passes on a measured motion (before, ADMM stopped on such a zero)."""
    config = jaxadmm.load_config(CONFIGS / "r19_3di_3d.toml")
    sol = jaxadmm.solve(config, "admm")
    n = sol.outer_iterations
    dual = np.asarray(sol.history["dual_residual"][:n])
    assert np.all(dual > 0), np.flatnonzero(dual == 0)
    assert sol.status == "converged" and sol.stop_tests["dual"]["passed"]
    assert 0 < sol.stop_tests["dual"]["value"] == pytest.approx(dual[-1])


def test_parallel_admm_on_b_is_within_one_percent(di3_joint):
    config = r19("r19_3di_3d", overlays=TUNED)
    sol = jaxadmm.solve(config, "admm-parallel")
    assert sol.converged
    assert sol.cost <= 1.01 * di3_joint.cost


@pytest.mark.parametrize("cable_model", ["force", "tension"])
def test_team_presolve_is_an_exact_rigid_team_motion(cable_model):
    # double integrators carried rigidly: the team rollout of the presolve's controls gives
    # back its trajectories, and every coupling constraint holds (forces, tensions, lengths)
    config = r19("r19_3di_3d", [f"problem.cable_model={cable_model}"])
    team, data, guess = build.from_config(config)
    (XL, XA), UL, UA, status = presolve.presolve_load(team, data, guess.UL, guess.UA, cost="team")
    assert int(status) == Status.CONVERGED
    XL_sim, XA_sim = tm.simulate(team, data, UL, UA)
    np.testing.assert_allclose(XL_sim, XL, atol=1e-10)
    np.testing.assert_allclose(XA_sim, XA, atol=1e-10)
    c = duals.constraint_values(team, data, XL, UL, XA, UA)
    assert float(duals.max_violation(c)) < 1e-9
    np.testing.assert_allclose(XL[-1, :3], [10.0, 0.0, 0.0], atol=1e-3)  # near its goal (soft)
    # a feasible team motion, so no cheaper than the joint optimum (force model: 3.434193,
    # Ipopt; tension model: 3.626145, joint AL-iLQR). The force model's optimum keeps the
    # formation: the presolve is within 0.1 % of it (measured +0.012 %); the tension model's
    # does not quite (measured +1.2 %).
    cost = float(tm.team_cost(team, data, XL, UL, XA, UA))
    optimum, above = {"force": (3.434193, 1.001), "tension": (3.626145, 1.02)}[cable_model]
    assert optimum * (1 - 1e-6) <= cost <= optimum * above


# the tracking start's distance to the carried formation at the last knot (measured 0.04 m,
# R19 C; the first knots lag by up to 3.4 m: a level quadrotor must tilt before it can follow
# a load that starts at once), and how far its cable inputs stay from the load's (measured
# 0.11 N, of tensions near 5 N)
TRACKING_END_M = 0.1
TRACKING_CABLE_N = 0.2


def test_the_tracking_start_flies_the_quadrotors_after_the_carried_formation():
    """R19 C's team presolve (the shipped config): its level rollout ends metres from the carried formation; the
    tracking start's controls roll out (each agent's own dynamics) exactly to its returned
    trajectories, which end within TRACKING_END_M of the carried formation, the cable inputs
    within TRACKING_CABLE_N of the load's; the load's trajectory and controls are untouched. Point
    masses keep their carried start (exact already)."""
    config = jaxadmm.load_config(CONFIGS / "r19_3quad.toml")
    team, data, guess = build.from_config(config)
    (XL, XA), UL, UA, _ = presolve.presolve_load(team, data, guess.UL, guess.UA, cost="team")
    (XL2, XA2), UL2, UA2, _ = presolve.presolve_load(
        team, data, guess.UL, guess.UA, cost="team", agent_start="tracking"
    )
    np.testing.assert_array_equal(XL2, XL)
    np.testing.assert_array_equal(UL2, UL)
    roll = jax.vmap(lambda d, x0, U: ilqr.rollout(team.agent_problem, d, x0, U))
    np.testing.assert_allclose(roll(data.agents, data.x0_agents, UA2), XA2, rtol=0, atol=1e-10)
    gap = lambda X: np.linalg.norm(np.asarray(X[:, :, :3] - XA[:, :, :3]), axis=-1)
    assert gap(roll(data.agents, data.x0_agents, UA))[:, -1].min() > 5.0  # level: left behind
    assert gap(XA2)[:, -1].max() < TRACKING_END_M
    n = team.agent.n_act
    np.testing.assert_allclose(UA2[..., n:], UA[..., n:], rtol=0, atol=TRACKING_CABLE_N)
    di = jaxadmm.load_config(CONFIGS / "r19_3di_3d.toml")
    team, data, guess = build.from_config(di)
    a = presolve.presolve_load(team, data, guess.UL, guess.UA, cost="team")
    b = presolve.presolve_load(team, data, guess.UL, guess.UA, cost="team", agent_start="tracking")
    jax.tree.map(np.testing.assert_array_equal, a[:3], b[:3])
    with pytest.raises(ValueError, match="agent_start"):
        admm.init(team, data, guess.UL, guess.UA, presolve="team", agent_start="level")


def test_the_automatic_agent_start_follows_the_cable_model():
    config = jaxadmm.load_config(CONFIGS / "r19_3quad.toml")
    assert config.solver["presolve_agents"] == "auto"
    assert solver.admm_static(config, "admm")["agent_start"] == "tracking"
    tension = config.replace(problem={"cable_model": "tension"})
    assert tension.agent_start() == "rollout"
    for start in ("rollout", "tracking"):  # an explicit start holds on both models
        for c in (config, tension):
            assert c.replace(solver={"presolve_agents": start}).agent_start() == start
    with pytest.raises(jaxadmm.ConfigError, match="solver.presolve_agents"):
        jaxadmm.load_config(CONFIGS / "r19_3quad.toml", ["solver.presolve_agents=level"])


def test_presolve_cost_is_checked():
    with pytest.raises(jaxadmm.ConfigError, match="solver.presolve_cost"):
        r19("r19_3di_3d", ["solver.presolve_cost=agents"])


def small_team(b, agent="double_integrator"):
    overrides = [f"problem.num_agents={b}", "problem.knots=6", "solver.max_outer_iterations=2"]
    path = CONFIGS / ("r19_3di_3d.toml" if agent == "double_integrator" else "r19_3quad.toml")
    config = jaxadmm.load_config(path, overrides)
    return config, *build.from_config(config)


def test_batched_agent_block_equals_one_by_one():
    config, team, data, guess = small_team(3)
    settings = solver.admm_settings(config)
    XL, XA = tm.simulate(team, data, guess.UL, guess.UA)
    c = duals.constraint_values(team, data, XL, guess.UL, XA, guess.UA)
    lam = jax.tree.map(lambda a: 0.1 * jnp.ones_like(a), c)
    mu = jax.tree.map(lambda a: 10.0 * jnp.ones_like(a), c)
    batched = subproblems.solve_agents(
        team, data, XL, guess.UL, XA, lam, mu, guess.UA, settings, 50, 50
    )
    ad = subproblems._agent_data(team, data, XL, guess.UL, XA, lam, mu)
    prob = subproblems.AgentSubproblem(team)
    for i in range(team.num_agents):
        di = jax.tree.map(lambda a: a[i], ad)
        one = jaxadmm.core.ilqr.solve(
            prob, di, data.x0_agents[i], guess.UA[i], settings.inner, 50, 50
        )
        np.testing.assert_allclose(batched.U[i], one.U, atol=1e-10)
        np.testing.assert_allclose(batched.X[i], one.X, atol=1e-10)


def test_agent_subproblem_is_traced_once_whatever_b(monkeypatch):
    counts = {}
    original = subproblems.AgentSubproblem.stage_residual

    def counting(self, *args):
        counts[self.team.num_agents] = counts.get(self.team.num_agents, 0) + 1
        return original(self, *args)

    monkeypatch.setattr(subproblems.AgentSubproblem, "stage_residual", counting)
    for b in (2, 5):
        config, team, data, guess = small_team(b)
        admm.solve.lower(
            team,
            data,
            guess.UL,
            guess.UA,
            solver.admm_settings(config),
            **solver.admm_static(config, "admm"),
        )
    assert counts[2] == counts[5] > 0


def test_tension_model_parallel_admm_is_physically_consistent(tmp_path):
    config = r19("r19_3di_3d", ["problem.cable_model=tension"], overlays=TUNED)
    sol = jaxadmm.solve(config, "admm-parallel")
    assert sol.converged and sol.max_violation <= 1e-4
    arrays, summary = io.load_result(jaxadmm.save(sol, tmp_path / "tension"))
    assert arrays["load_controls"].shape == (10, 3) and arrays["agent_controls"].shape[-1] == 4
    sim = reference_sim.resimulate(arrays, summary["model"])
    # in the tension model each body's dynamics read the other cable ends' positions, which
    # ADMM takes from the other block's latest trajectory: the joint re-simulation agrees to
    # the last outer iteration's change (measured 2e-6 m; below 1e-8 without the presolve)
    assert sim["max_state_error"] < 1e-5
    assert sim["cable_length_error"].max() < 1e-4
    # equal tensions at both ends of every cable
    np.testing.assert_allclose(
        arrays["load_controls"].T, arrays["agent_controls"][:, :, 3], atol=1e-3
    )
    np.testing.assert_allclose(sol.load_states[-1, :3], [10.0, 0.0, 0.0], atol=1e-2)


def test_tension_model_sequential_admm_with_team_presolve_is_near_the_joint_optimum():
    # without a presolve this diverges (see README); measured +0.57 %
    config = r19("r19_3di_3d", ["problem.cable_model=tension"], overlays=TUNED)
    sol = jaxadmm.solve(config, "admm")
    # the joint solve with its own settings (TUNED's penalty cap of 100 would stop it short)
    ref = jaxadmm.solve(r19("r19_3di_3d", ["problem.cable_model=tension"]), "joint")
    assert sol.converged and ref.converged
    assert sol.max_violation <= 1e-4
    assert ref.cost * (1 - 1e-3) <= sol.cost <= 1.01 * ref.cost
