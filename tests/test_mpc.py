"""Receding-horizon control in closed loop (`jaxadmm.app.mpc`, `jaxadmm mpc`): the plant
against analytic references, the windows and shifts, the closed loop against the open-loop
plan, wind rejection, warm starts, honest statuses, the files and the bad input.

The closed loops share one small problem (R19 B, 3-D double integrators, free cable
directions, 6 knots) so that the replan programs compile once per window length.
"""

from __future__ import annotations

import json
import pathlib

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxadmm.app import build, cli, mpc, mpc_results, solve
from jaxadmm.app.config import (
    DISTANCE_RATIO_FORCE,
    NEWTON_RATIO_FORCE,
    NEWTON_RATIO_TENSION,
    load_config,
)
from jaxadmm.core.status import Status
from jaxadmm.team import plant as pl
from jaxadmm.team import receding

ROOT = pathlib.Path(__file__).resolve().parents[1]
CONFIG = str(ROOT / "configs" / "r19_3di_3d.toml")
OVERLAYS = [str(ROOT / "configs" / "overlays" / "r19_relaxed.toml")]
SMALL = ["problem.knots=6", "problem.horizon=2.0"]
# tight tolerances ADMM meets on SMALL (inner solves to 1e-12, penalties to 1e4): its plans
# are then optimal to ~1e-8, which the reproduction test needs
TIGHT = [
    "solver.constraint_tolerance=1e-7",
    "solver.inner_cost_tolerance=1e-12",
    "solver.penalty_max=1e4",
    "mpc.warm_penalty_scale=1.0",
]
MODEL_PLANT = [
    "mpc.plant=model",
    "mpc.plant_integrator=semi_implicit_euler",
    "mpc.substeps=1",
    "mpc.min_horizon_knots=2",
]
REPRODUCTION_TOL = 1e-6  # m, m/s: closed loop against the open-loop plan without disturbance
WIND_BOUND = 0.35  # m: the load's final miss under the constant wind of the wind test


def config(*overrides):
    return load_config(CONFIG, [*SMALL, *overrides], OVERLAYS)


# --- the plant ------------------------------------------------------------------------------


def _two_bodies(agent_velocity, gravity=False):
    """One double integrator on a rigid cable with the load, from the R19 B config (b = 1)."""
    c = load_config(
        CONFIG, ["problem.num_agents=1", "problem.knots=6", "mpc.substeps=50"], OVERLAYS
    )
    with build.precision(c):
        team, data, guess = build.from_config(c)
        pd = mpc.plant_data(c, data)
        if not gravity:
            zero = lambda p: p._replace(gravity=jnp.zeros_like(p.gravity))
            pd = pd._replace(load_params=zero(pd.load_params), agent_params=zero(pd.agent_params))
        xa = np.array(data.x0_agents)
        xa[0, 3:6] = agent_velocity
        return c, team, data, guess, pd, jnp.asarray(xa)


def test_rigid_plant_circular_motion_matches_the_analytic_tension():
    """Without gravity, a relative velocity v across the cable: the two bodies circle their
    common centre; tension μv²/ℓ (μ the reduced mass), length, energy and momentum held."""
    v = np.array([0.0, 1.5, 0.0])  # across the (vertical-radial) cable
    c, team, data, guess, pd, xa = _two_bodies(v)
    with build.precision(c):
        d = np.asarray(xa[0, :3] - data.x0_load[:3])
        assert abs(d @ v) < 1e-12
        ell = float(data.cable_length[0])
        mA, mL = float(pd.agent_params.mass[0]), float(pd.load_params.mass)
        red = mA * mL / (mA + mL)
        fly = mpc._flyer(team, "rigid", "rk4", 50)
        T = 20
        U = jnp.zeros((T, team.load.nu)), jnp.zeros((1, T, team.agent.nu))
        XL, XA, G = (np.asarray(a) for a in fly(pd, data.x0_load, xa, *U, jnp.zeros((T, 2, 3))))
        np.testing.assert_allclose(G, red * (v @ v) / ell, rtol=1e-5)
        length = np.linalg.norm(XA[:, 0, :3] - XL[:, :3], axis=-1)
        np.testing.assert_allclose(length, ell, atol=1e-8)
        energy = 0.5 * mL * np.sum(XL[:, 3:] ** 2, -1) + 0.5 * mA * np.sum(XA[:, 0, 3:] ** 2, -1)
        np.testing.assert_allclose(energy, 0.5 * mA * (v @ v), rtol=1e-7)
        momentum = mL * XL[:, 3:] + mA * XA[:, 0, 3:]
        np.testing.assert_allclose(momentum, np.tile(mA * v, (T, 1)), atol=1e-9)


def test_rigid_plant_holds_the_hover_trim_still():
    """At the hover trim (agents' thrust = their weight + their cable's pull) nothing moves and
    each rigid cable carries the trim's tension."""
    c = config("solver.initial_guess=trim")
    with build.precision(c):
        team, data, guess = build.from_config(c)
        pd = mpc.plant_data(c, data)
        fly = mpc._flyer(team, "rigid", "rk4", 10)
        T = 5
        UL = jnp.repeat(guess.UL[:1], T, 0)
        UA = jnp.repeat(guess.UA[:, :1], T, 1)
        XL, XA, G = (
            np.asarray(a)
            for a in fly(pd, data.x0_load, data.x0_agents, UL, UA, jnp.zeros((T, 4, 3)))
        )
        np.testing.assert_allclose(XL, np.tile(np.asarray(data.x0_load), (T, 1)), atol=1e-12)
        np.testing.assert_allclose(XA[-1], np.asarray(data.x0_agents), atol=1e-12)
        planned = np.linalg.norm(np.asarray(guess.UL[0]).reshape(3, 3), axis=-1)
        np.testing.assert_allclose(G[0], planned, rtol=1e-10)


def test_rigid_cable_goes_slack_instead_of_pushing():
    """Agents pushed towards the load (a shortening cable) get no tension: γ = 0, not < 0."""
    c, team, data, guess, pd, xa = _two_bodies(np.zeros(3))
    with build.precision(c):
        d = np.asarray(xa[0, :3] - data.x0_load[:3])
        xa = xa.at[0, 3:6].set(-0.5 * d / np.linalg.norm(d))  # moving towards the load
        fly = mpc._flyer(team, "rigid", "rk4", 50)
        _, _, G = fly(
            pd, data.x0_load, xa, jnp.zeros((1, 3)), jnp.zeros((1, 1, 6)), jnp.zeros((1, 2, 3))
        )
        assert float(G[0, 0]) == 0.0


# --- windows and shifts ---------------------------------------------------------------------


def test_rows_repeat_the_last_row_past_the_end():
    a = jnp.arange(5.0)[:, None] * jnp.ones((1, 2))
    np.testing.assert_array_equal(receding.rows(a, 0, 3, 4)[:, 0], [3, 4, 4, 4])
    b = jnp.arange(5.0)[None, :, None] * jnp.ones((2, 1, 3))
    np.testing.assert_array_equal(receding.rows(b, 1, 1, 2)[0, :, 0], [1, 2])


def test_window_of_the_whole_problem_is_the_problem():
    c = config()
    with build.precision(c):
        team, data, guess = build.from_config(c)
        w = receding.window(data, 0, c.problem["knots"], data.x0_load, data.x0_agents)
        for a, b in zip(jax.tree.leaves(w), jax.tree.leaves(data)):
            np.testing.assert_array_equal(a, b)
        w2 = receding.window(data, 2, 3, data.x0_load, data.x0_agents)
        assert w2.load.cost.x_ref.shape[0] == 3 and w2.agents.cost.u_ref.shape[1] == 2


# --- the closed loop ------------------------------------------------------------------------


@pytest.fixture(scope="module")
def nominal():
    """The closed loop without disturbance on the planner's own model (plain shrinking)."""
    return mpc.run(config(*TIGHT, *MODEL_PLANT))


def test_closed_loop_without_disturbance_reproduces_the_open_loop_plan(nominal):
    cl = nominal
    T = cl.load_states.shape[0]
    assert cl.stop in ("horizon", "goal")
    assert T >= 4
    np.testing.assert_allclose(cl.load_states, cl.plans_load[0][:T], atol=REPRODUCTION_TOL)
    np.testing.assert_allclose(cl.agent_states, cl.plans_agents[0][:, :T], atol=REPRODUCTION_TOL)
    assert np.all(cl.status == Status.CONVERGED)
    np.testing.assert_allclose(cl.prediction_error, 0.0, atol=1e-9)  # the model plant


def test_warm_starts_reduce_outer_iterations(nominal):
    cold = mpc.run(config(*TIGHT, *MODEL_PLANT, "mpc.warm_start=false"))
    n = min(len(cold.outer_iterations), len(nominal.outer_iterations))
    warm_its = nominal.outer_iterations[1:n].sum()
    cold_its = cold.outer_iterations[1:n].sum()
    assert warm_its * 5 <= cold_its, (nominal.outer_iterations, cold.outer_iterations)


def test_constant_wind_is_rejected_by_replanning():
    """A constant side wind of 1 N on every body (unknown to the planner): the replanned load
    ends within WIND_BOUND of its goal and at most a sixth of the open-loop flight's miss (the
    first plan flown with the same wind). What remains is the last period's unmodelled drift:
    1 m/s² over 0.4 s."""
    cl = mpc.run(config("mpc.wind=[0.0, 1.0, 0.0]", *MODEL_PLANT))
    closed, open_ = cl.goal_error(), cl.goal_error(open_loop=True)
    assert open_ > 2.0, open_
    assert closed < WIND_BOUND and closed < open_ / 6, (closed, open_)


def test_budget_replans_report_their_stop_tests_honestly():
    """A fixed budget of 2 outer iterations per replan, under a side wind the plans must
    absorb: CONVERGED exactly where the last iteration passed both stop tests, else the
    iteration cap; never a silent success."""
    c = config(
        "mpc.replan=budget", "mpc.outer_iterations=2", "mpc.wind=[0.0, 1.0, 0.0]", *MODEL_PLANT
    )
    cl = mpc.run(c)
    tol, dual_tol = c.solver["constraint_tolerance"], c.solver["dual_tolerance"]
    warm = slice(1, None)
    assert np.all(cl.outer_iterations[warm] == 2)
    passed = (cl.max_violation <= tol) & (cl.dual_residual <= dual_tol * cl.dual_scale)
    expected = np.where(passed, Status.CONVERGED, Status.MAX_ITERATIONS)
    np.testing.assert_array_equal(cl.status[warm], expected[warm])
    assert np.any(cl.status[warm] == Status.MAX_ITERATIONS)


def test_the_first_plan_is_the_single_solve_of_the_cold_config():
    """The first (cold) replan runs with the config's own inner caps and the warm replans'
    Newton ratio (`cold_config`; `replan_config` is for the warm replans): its plan is the
    single solve of that config."""
    c = config("mpc.steps=1")
    cold = mpc.cold_config(c)
    assert (
        cold.inner_caps("admm") == c.inner_caps("admm") != mpc.replan_config(c).inner_caps("admm")
    )
    assert cold.newton_ratio() == NEWTON_RATIO_TENSION != c.newton_ratio()
    cl = mpc.run(c)
    single = solve.solve(cold)
    assert single.converged and cl.outer_iterations[0] == single.outer_iterations
    np.testing.assert_array_equal(cl.plans_load[0], single.load_states)
    np.testing.assert_array_equal(cl.plans_agents[0], single.agent_states)


def test_warm_replans_grow_their_penalties_by_their_own_factor():
    """Budget replans of 2 outer iterations, each from its predecessor's penalties
    (warm_penalty_scale 1): a warm replan ends at its predecessor's largest penalty times
    warm_penalty_scaling² (no hold), under solver.penalty_max."""
    growth = 1.5
    c = config(
        "mpc.replan=budget",
        "mpc.outer_iterations=2",
        "mpc.warm_penalty_scale=1.0",
        f"mpc.warm_penalty_scaling={growth}",
        *MODEL_PLANT,
    )
    assert growth != c.solver["penalty_scaling"]
    cl = mpc.run(c)
    assert len(cl.max_penalty) >= 3
    expected = np.minimum(cl.max_penalty[:-1] * growth**2, c.solver["penalty_max"])
    np.testing.assert_allclose(cl.max_penalty[1:], expected, rtol=1e-12)


def test_a_non_finite_replan_is_not_flown(monkeypatch):
    """A replan whose plan is NaN: its status is NONFINITE, the previous plan (shifted) is
    flown instead, and the flight stays finite."""
    real = mpc._compiled

    def poisoned(programs, team, static, K, warm, args, S=1):
        program, t = real(programs, team, static, K, warm, args, S)
        if not warm:
            return program, t
        nan = lambda sol: sol._replace(UL=sol.UL * jnp.nan)
        return (lambda *a: nan(program(*a))), t

    monkeypatch.setattr(mpc, "_compiled", poisoned)
    cl = mpc.run(config(*MODEL_PLANT))
    assert cl.status[0] == Status.CONVERGED and not cl.fallback[0]
    assert np.all(cl.fallback[1:]) and np.all(cl.status[1:] == Status.NONFINITE)
    assert np.all(np.isfinite(cl.load_states))


# --- files and the command line -------------------------------------------------------------


def test_cli_mpc_writes_the_closed_loop(tmp_path, capsys, monkeypatch):
    monkeypatch.setenv("JAXADMM_NO_CACHE", "1")
    out = tmp_path / "run"
    argv = ["mpc", CONFIG, "--out", str(out), "--quiet", "--overlay", OVERLAYS[0]]
    for s in (*SMALL, *MODEL_PLANT):
        argv += ["--set", s]
    rc = cli.main(argv)
    text = capsys.readouterr().out
    arrays, summary = mpc_results.load(out)
    assert rc == (0 if summary["stop"] == "goal" else 1)
    assert "goal error" in text and (out / "closed_loop.png").exists()
    assert summary["replans"] == len(arrays["status"]) >= 2
    assert summary["mpc"]["plant"] == "model"
    assert "vertical_cylinders" in summary["flown_limits"]["items"]  # checked on the flown states
    assert arrays["load_states"].shape[0] == summary["knots_flown"] + 1
    assert json.loads((out / mpc_results.MPC_SUMMARY_JSON).read_text())["config"] == "r19_3di_3d"
    # the viewer plays it: the flown trajectories, replan j as iterate j (its plan from t_j)
    from jaxadmm.viewer.data import load_runs

    (run,) = load_runs(out)
    np.testing.assert_array_equal(run.load_states, arrays["load_states"])
    assert run.num_iterates == summary["replans"]
    k0 = int(arrays["step_knot"][1])
    n = min(int(np.sum(np.isfinite(arrays["plans_load"][1][:, 0]))), run.num_knots - k0)
    np.testing.assert_array_equal(
        run.iterate_load_states[1][k0 : k0 + n], arrays["plans_load"][1][:n]
    )
    np.testing.assert_array_equal(run.iterate_load_states[1][:k0], arrays["load_states"][:k0])
    # a second run refuses the directory, one line, exit 2
    assert cli.main(argv) == 2
    assert "already holds" in capsys.readouterr().err


@pytest.mark.parametrize(
    "setting, field",
    [
        ("mpc.period=0", "mpc.period"),
        ("mpc.period=-0.4", "mpc.period"),
        ("mpc.period=0.3", "mpc.period"),  # not a whole number of knots (dt = 0.4)
        ("mpc.substeps=5000", "mpc.substeps"),
        ("mpc.substeps=0", "mpc.substeps"),
        ("mpc.horizon_knots=7", "mpc.horizon_knots"),  # the problem has 6
        ("mpc.min_horizon_knots=9", "mpc.min_horizon_knots"),
        ("mpc.wind=[1.0, 2.0]", "mpc.wind"),
        ("mpc.plant=spring", "mpc.plant"),
    ],
)
def test_cli_mpc_bad_input(tmp_path, capsys, setting, field):
    out = tmp_path / "run"
    argv = ["mpc", CONFIG, "--out", str(out), "--set", SMALL[0], "--set", SMALL[1]]
    rc = cli.main([*argv, "--set", setting])
    err = capsys.readouterr().err
    assert rc == 2
    lines = err.strip().splitlines()
    assert len(lines) == 1 and field in lines[0] and "Traceback" not in err
    assert not out.exists()


def test_cli_mpc_bad_steps(tmp_path, capsys):
    out = tmp_path / "run"
    assert cli.main(["mpc", CONFIG, "--out", str(out), "--steps", "0"]) == 2
    assert "mpc.steps" in capsys.readouterr().err
    assert not out.exists()


def test_replans_solve_their_subproblems_where_the_caps_are_automatic():
    c = config()
    assert c.solver["inner_max_iterations"] == 0 and c.inner_caps("admm") == (5, 100)
    r = mpc.replan_config(c)
    # warm replans start at the previous plan's penalties: inexact inner solves diverge there
    assert r.inner_caps("admm") == (100, 100)
    assert mpc.replan_static(r, True) == mpc.replan_static(c, True)  # one static loop bound
    explicit = config(
        "solver.inner_max_iterations=7",
        "solver.newton_penalty_ratio=0.5",
        "solver.distance_penalty_ratio=2",
    )
    assert mpc.replan_config(explicit) is explicit


def test_replans_keep_the_softer_newton_rows_where_the_ratio_is_automatic():
    c = config()  # R19 B: the force model, whose cold starts take the stiffer Newton rows
    assert c.newton_ratio() == NEWTON_RATIO_FORCE
    r = mpc.replan_config(c)
    # no hold in a warm replan: the Newton rows start at the tension model's softer ratio
    assert r.newton_ratio() == NEWTON_RATIO_TENSION < NEWTON_RATIO_FORCE
    assert float(mpc.admm_settings(r).newton_penalty_ratio) == NEWTON_RATIO_TENSION
    assert mpc.replan_static(r, True) == mpc.replan_static(c, True)  # numbers, not statics
    fixed = mpc.replan_config(config("solver.newton_penalty_ratio=0.2"))
    assert fixed.newton_ratio() == 0.2  # an explicit value holds
    # the closed loop keeps uniform distance rows where their ratio is automatic
    assert c.distance_ratio() == DISTANCE_RATIO_FORCE and r.distance_ratio() == 1.0
    assert mpc.cold_config(c).distance_ratio() == 1.0


def test_plants_are_named_once():
    from jaxadmm.app.config import SCHEMA

    assert SCHEMA["mpc"]["plant"].choices == pl.PLANTS


def test_scenarios_fly_in_lock_step_and_match_single_runs(tmp_path, capsys, monkeypatch):
    """Two gust seeds vmapped: scenario 0 is the single run of the same config (its seed),
    scenario 1 has other gusts; the CLI writes both (scenarios.npz) and the summary block."""
    gusts = ["mpc.gust_std=0.5", "mpc.steps=3", *MODEL_PLANT]
    c = config(*gusts)
    many = mpc.run_scenarios(c, 2)
    single = mpc.run(c)
    np.testing.assert_allclose(many[0].load_states, single.load_states, atol=1e-6)
    np.testing.assert_array_equal(many[0].wind, single.wind)
    assert not np.allclose(many[1].wind, many[0].wind)
    assert not np.allclose(many[1].load_states, many[0].load_states, atol=1e-3)
    monkeypatch.setenv("JAXADMM_NO_CACHE", "1")
    out = tmp_path / "many"
    argv = ["mpc", CONFIG, "--out", str(out), "--quiet", "--overlay", OVERLAYS[0]]
    for s in (*SMALL, *gusts):
        argv += ["--set", s]
    cli.main([*argv, "--scenarios", "2"])
    assert "scenarios:" in capsys.readouterr().out
    arrays, summary = mpc_results.load(out)
    stacked = np.load(out / mpc_results.SCENARIOS_NPZ)
    assert stacked["load_states"].shape[0] == 2 and summary["scenarios"]["count"] == 2
    np.testing.assert_array_equal(stacked["load_states"][0], arrays["load_states"])
    assert cli.main([*argv, "--scenarios", "0", "--force"]) == 2
    assert "--scenarios" in capsys.readouterr().err
