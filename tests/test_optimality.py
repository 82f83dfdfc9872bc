"""The first-order certificate (`team.optimality`): its stationarity residual against a
finite-difference and NumPy least-squares reference, and its verdicts on plans known to be
optimal or not."""

import jax
import numpy as np
import pytest
from conftest import CONFIGS

import jaxadmm
from jaxadmm.app import build
from jaxadmm.team import optimality

FD_STEP = 1e-6
FD_TOLERANCE = 1e-6  # relative agreement of the gradient with the finite-difference one
# the residual: relative, or absolute against the gradient (the differences' noise floor
# where the residual itself is near zero, at an optimum)
RESIDUAL_RTOL, RESIDUAL_FLOOR = 1e-3, 1e-7


@pytest.fixture(scope="module")
def small():
    config = jaxadmm.load_config(CONFIGS / "r19_3di_3d.toml")  # R19 B: 270 control entries
    joint = jaxadmm.solve(config, "joint")
    # the config's ADMM stops "converged" by its own tests at +0.95 % of the joint cost
    admm = jaxadmm.solve(config, "admm")
    return config, joint, admm


def _reference(config, UL, UA, active_tolerance):
    """‖∇J + Gᵀy‖∞ and ‖∇J‖∞ with ∇J, G by central differences and y by NumPy's lstsq."""
    team, data, _ = build.from_config(config)
    shapes = (UL.shape, UA.shape)
    v0 = np.concatenate([UL.ravel(), UA.ravel()])

    m = int(optimality._values(team, data, UL, UA)[1])
    at = jax.jit(
        lambda v: optimality._values(
            team, data, v[: UL.size].reshape(shapes[0]), v[UL.size :].reshape(shapes[1])
        )[0]
    )
    values = lambda v: np.asarray(at(v))
    f0 = values(v0)
    D = np.empty((f0.size, v0.size))
    for j in range(v0.size):
        e = np.zeros_like(v0)
        e[j] = FD_STEP
        D[:, j] = (values(v0 + e) - values(v0 - e)) / (2 * FD_STEP)
    g = D[0]
    active = np.concatenate([np.ones(m, bool), f0[1 + m :] >= -active_tolerance])
    G = D[1:][active]
    G = G / np.maximum(np.linalg.norm(G, axis=1, keepdims=True), 1e-300)
    y = np.linalg.lstsq(G.T, -g, rcond=optimality.RCOND)[0]
    return np.abs(g + G.T @ y).max(), np.abs(g).max(), int(active.sum())


@pytest.mark.parametrize("which", ["joint", "admm"])
def test_certificate_matches_finite_differences_and_numpy_lstsq(small, which):
    config, joint, admm = small
    sol = {"joint": joint, "admm": admm}[which]
    tol = config.solver["constraint_tolerance"]
    with build.precision(config):
        team, data, _ = build.from_config(config)
        cert = optimality.certify(team, data, sol.load_controls, sol.agent_controls, tol)
        stat, grad, rows = _reference(config, sol.load_controls, sol.agent_controls, tol)
    assert int(cert.rows) == rows
    assert int(cert.variables) == sol.load_controls.size + sol.agent_controls.size
    np.testing.assert_allclose(float(cert.gradient), grad, rtol=FD_TOLERANCE)
    np.testing.assert_allclose(
        float(cert.stationarity), stat, rtol=RESIDUAL_RTOL, atol=RESIDUAL_FLOOR * grad
    )


def test_optimal_plan_is_certified_and_a_suboptimal_converged_one_is_not(small):
    config, joint, admm = small
    assert joint.converged and joint.optimality["passed"], joint.optimality
    assert admm.converged and admm.cost > 1.005 * joint.cost  # its own stop tests passed
    assert not admm.optimality["passed"], admm.optimality
    assert admm.optimality["value"] > 10 * config.solver["optimality_tolerance"]


def test_certificate_is_reported_in_summary_and_by_the_cli(tmp_path, capsys):
    from jaxadmm.app import cli

    out = tmp_path / "run"
    path = str(CONFIGS / "r19_3di_3d.toml")
    args = ["solve", path, "--method", "joint", "--out", str(out)]
    assert cli.main(args) == 0
    text = capsys.readouterr().out
    assert "first-order optimality: relative stationarity" in text and "(stationary;" in text
    summary = jaxadmm.load_result(out)[1]
    test = summary["optimality"]
    assert test["passed"] and test["tolerance"] == 1e-4 and test["active_rows"] > 0
    assert set(test) >= {"value", "stationarity", "gradient", "variables", "compile_s"}


def test_certificate_does_not_depend_on_the_cost_scale(small):
    """Stationarity relative to the cost gradient: scaling every cost weight by 10 leaves the
    joint optimum's plan, and the relative residual, unchanged."""
    config, joint, _ = small
    tol = config.solver["constraint_tolerance"]
    with build.precision(config):
        team, data, _ = build.from_config(config)
        a = optimality.certify(team, data, joint.load_controls, joint.agent_controls, tol)
        scaled = data._replace(
            load=data.load._replace(cost=_scaled(data.load.cost, 10.0)),
            agents=data.agents._replace(cost=_scaled(data.agents.cost, 10.0)),
        )
        b = optimality.certify(team, scaled, joint.load_controls, joint.agent_controls, tol)
    np.testing.assert_allclose(float(b.gradient), 10 * float(a.gradient), rtol=1e-9)
    np.testing.assert_allclose(float(b.relative), float(a.relative), rtol=1e-6, atol=1e-12)


def _scaled(cost, factor):
    """A body's quadratic cost times factor: its square-root weights times √factor."""
    root = np.sqrt(factor)
    return cost._replace(
        Q_sqrt=cost.Q_sqrt * root, R_sqrt=cost.R_sqrt * root, Qf_sqrt=cost.Qf_sqrt * root
    )


def test_batch_certifies_every_problem_as_a_single_solve_would():
    """The vmapped certificates of a batch (3 problems in chunks of 2: one padded lane) equal
    `optimality.certify` of each problem's plan alone, and the summary counts them."""
    from jaxadmm.app.batch import problem_configs, sample_formations, solve_batch

    config = jaxadmm.load_config(CONFIGS / "r19_3di_3d.toml", ["solver.max_outer_iterations=5"])
    result = solve_batch(config, 3, seed=1, chunk_size=2, progress=False, scheduler="chunks")
    configs = problem_configs(config, sample_formations(config, 3, 1))
    for c, s in zip(configs, result.solutions):
        with build.precision(c):
            team, data, _ = build.from_config(c)
            tol = c.solver["constraint_tolerance"]
            one = optimality.certify(team, data, s.load_controls, s.agent_controls, tol)
        np.testing.assert_allclose(s.optimality["value"], float(one.relative), rtol=1e-8)
        assert s.optimality["active_rows"] == int(one.rows)
    summary = result.summary()
    assert summary["num_stationary"] == sum(s.optimality["passed"] for s in result.solutions)
    assert summary["certify_time_s"] > 0


@pytest.mark.parametrize("which", ["joint", "admm"])
def test_host_fallback_agrees_with_the_compiled_certificate(small, which):
    """`solve.host_certificate` (NumPy's lstsq, used where LAPACK's SVD fails inside the
    compiled certificate) gives the compiled certificate's numbers."""
    from jaxadmm.app import solve as solver

    config, joint, admm = small
    sol = {"joint": joint, "admm": admm}[which]
    tol = np.asarray(config.solver["constraint_tolerance"])
    with build.precision(config):
        team, data, _ = build.from_config(config)
        a = optimality.certify(team, data, sol.load_controls, sol.agent_controls, tol)
        b = solver.host_certificate(team, data, sol.load_controls, sol.agent_controls, tol)
    assert int(a.rows) == int(b.rows) and int(a.variables) == int(b.variables)
    np.testing.assert_allclose(float(b.gradient), float(a.gradient), rtol=1e-12)
    np.testing.assert_allclose(
        float(b.stationarity),
        float(a.stationarity),
        rtol=1e-6,
        atol=RESIDUAL_FLOOR * float(a.gradient),
    )
