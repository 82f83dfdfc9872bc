"""iLQR: exact on linear-quadratic problems (against an independent least-squares solve),
quadrotor flights, vmapped agents equal to separate solves, no recompilation on new values,
honest stops (a stall is not convergence, a line-search failure is reported)."""

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxadmm.core import costs, ilqr
from jaxadmm.core.status import Status
from jaxadmm.models import Quadrotor, quadrotor_params
from jaxadmm.models.body_problem import BodyProblem, body_data


@dataclasses.dataclass(frozen=True)
class LinearProblem:
    """x⁺ = A x + B u + c; cost ½Σ‖Sq(x − x̄_k)‖² + ‖Sr u‖² + ½‖Sf(x_N − x̄_N)‖²."""

    def dynamics(self, d, k, x, u):
        return d["A"] @ x + d["B"] @ u + d["c"]

    def stage_residual(self, d, k, x, u):
        return jnp.concatenate([d["Sq"] @ (x - d["xr"][k]), d["Sr"] @ u])

    def terminal_residual(self, d, x):
        return d["Sf"] @ (x - d["xr"][-1])


def lq_data(rng, nx=4, nu=2, N=12):
    A = np.eye(nx) + 0.1 * rng.normal(size=(nx, nx))
    return dict(
        A=A,
        B=rng.normal(size=(nx, nu)),
        c=0.1 * rng.normal(size=nx),
        Sq=np.diag(rng.uniform(0.5, 1.5, nx)),
        Sr=np.diag(rng.uniform(0.2, 1.0, nu)),
        Sf=3.0 * np.eye(nx),
        xr=rng.normal(size=(N, nx)),
    ), N


def least_squares_reference(d, x0, N):
    """Eliminate the states with NumPy and solve the linear least-squares problem in U."""
    A, B, c = d["A"], d["B"], d["c"]
    nx, nu = B.shape
    n = (N - 1) * nu
    # x_k = F_k x0 + G_k U + h_k
    F, G, h = [np.eye(nx)], [np.zeros((nx, n))], [np.zeros(nx)]
    for k in range(N - 1):
        Gk = A @ G[-1]
        Gk[:, k * nu : (k + 1) * nu] += B
        F.append(A @ F[-1]), G.append(Gk), h.append(A @ h[-1] + c)
    rows, rhs = [], []
    for k in range(N - 1):
        rows.append(d["Sq"] @ G[k])
        rhs.append(-d["Sq"] @ (F[k] @ x0 + h[k] - d["xr"][k]))
        E = np.zeros((nu, n))
        E[:, k * nu : (k + 1) * nu] = d["Sr"]
        rows.append(E), rhs.append(np.zeros(nu))
    rows.append(d["Sf"] @ G[-1])
    rhs.append(-d["Sf"] @ (F[-1] @ x0 + h[-1] - d["xr"][-1]))
    U = np.linalg.lstsq(np.vstack(rows), np.concatenate(rhs), rcond=None)[0]
    X = np.stack([F[k] @ x0 + G[k] @ U + h[k] for k in range(N)])
    return X, U.reshape(N - 1, nu)


def test_lq_problem_is_solved_exactly_in_one_iteration():
    d, N = lq_data(np.random.default_rng(0))
    x0 = np.array([1.0, -1.0, 0.5, 0.0])
    X_ref, U_ref = least_squares_reference(d, x0, N)
    data = jax.tree.map(jnp.asarray, d)
    U0 = jnp.zeros((N - 1, 2))
    one = ilqr.solve(LinearProblem(), data, jnp.asarray(x0), U0, max_iterations=1)
    np.testing.assert_allclose(one.U, U_ref, atol=1e-10)
    np.testing.assert_allclose(one.X, X_ref, atol=1e-10)
    full = ilqr.solve(LinearProblem(), data, jnp.asarray(x0), U0, max_iterations=10)
    assert int(full.status) == Status.CONVERGED
    assert int(full.iterations) == 2  # one Newton step, then a check that stops
    np.testing.assert_allclose(full.U, U_ref, atol=1e-10)


def quad_problem(N, mass=0.5, inertia=(0.0023, 0.0023, 0.004), goal_x=10.0, Qf=1e3):
    prob = BodyProblem(Quadrotor(), "rk3")
    x0 = jnp.zeros(13).at[3].set(1.0).at[2].set(1.0)
    xg = x0.at[0].set(goal_x)
    cost = costs.quadratic_cost(1e-2, 1e-4, Qf, jnp.tile(xg, (N, 1)), jnp.zeros((N - 1, 7)))
    data = body_data(prob, quadrotor_params(mass, inertia), cost, 5.0 / (N - 1), N)
    U0 = jnp.tile(jnp.array([mass * 9.81 / 4] * 4 + [0.0, 0.0, 0.0]), (N - 1, 1))
    return prob, data, x0, U0, xg


@pytest.mark.parametrize("N", [15, 51])
def test_quadrotor_flies_10m_to_hover(N):
    prob, data, x0, U0, xg = quad_problem(N)
    sol = ilqr.solve(prob, data, x0, U0, ilqr.Settings(cost_tolerance=1e-8), max_iterations=200)
    assert int(sol.status) == Status.CONVERGED
    assert float(jnp.max(jnp.abs(sol.X[-1, :3] - xg[:3]))) < 1e-2
    assert float(jnp.max(jnp.abs(sol.X[-1, 7:]))) < 1e-2  # at rest
    np.testing.assert_allclose(jnp.linalg.norm(sol.X[:, 3:7], axis=1), 1.0, atol=1e-12)
    # the gradient of the cost through the rollout vanishes at the solution
    J = lambda U: ilqr.objective(prob, data, ilqr.rollout(prob, data, x0, U), U)
    g = jax.grad(J)(sol.U)
    assert float(jnp.max(jnp.abs(g))) < 1e-3 * float(jnp.max(jnp.abs(jax.grad(J)(U0))))


def test_vmapped_agents_equal_separate_solves():
    masses, goals = [0.4, 0.5, 0.65, 0.8], [8.0, 10.0, 6.0, 12.0]
    inertias = [
        (0.002, 0.0023, 0.004),
        (0.0023, 0.0023, 0.004),
        (0.003, 0.0025, 0.005),
        (0.0023, 0.002, 0.0035),
    ]
    problems = [quad_problem(15, m, J, g) for m, J, g in zip(masses, inertias, goals)]
    prob = problems[0][0]
    stack = lambda i: jax.tree.map(lambda *a: jnp.stack(a), *[p[i] for p in problems])
    settings = ilqr.Settings(cost_tolerance=1e-8)
    batched = jax.vmap(lambda d, x0, U0: ilqr.solve(prob, d, x0, U0, settings, 100))(
        stack(1), stack(2), stack(3)
    )
    for i, (_, d, x0, U0, _) in enumerate(problems):
        single = ilqr.solve(prob, d, x0, U0, settings, 100)
        np.testing.assert_allclose(batched.X[i], single.X, rtol=0, atol=1e-10)
        np.testing.assert_allclose(batched.U[i], single.U, rtol=0, atol=1e-10)
        assert int(batched.iterations[i]) == int(single.iterations)
        assert int(batched.status[i]) == int(single.status)
        # each stopped on its own: a stationary unregularised step, or a stall (a shortened
        # step that no longer changed the cost)
        assert int(single.status) in (Status.CONVERGED, Status.STALLED)
    assert len(set(np.asarray(batched.iterations).tolist())) > 1  # lanes stopped at different times


def test_new_values_do_not_recompile():
    prob, data, x0, U0, _ = quad_problem(15)
    ilqr.solve(prob, data, x0, U0, ilqr.Settings(cost_tolerance=1e-8), max_iterations=200)
    before = ilqr.solve._cache_size()
    for mass, goal, Qf in [(0.6, 7.0, 500.0), (0.45, 12.0, 2e3)]:
        _, d2, x2, U2, _ = quad_problem(15, mass, (0.003, 0.003, 0.005), goal, Qf)
        ilqr.solve(prob, d2, x2, U2, ilqr.Settings(cost_tolerance=1e-5), max_iterations=200)
    assert ilqr.solve._cache_size() == before


def test_nonfinite_start_is_reported():
    prob, data, x0, U0, _ = quad_problem(15)
    sol = ilqr.solve(
        prob,
        data,
        x0,
        U0.at[3, 0].set(jnp.nan),
        ilqr.Settings(cost_tolerance=1e-8),
        max_iterations=200,
    )
    assert int(sol.status) == Status.NONFINITE


@dataclasses.dataclass(frozen=True)
class MisleadingProblem:
    """A residual whose derivative lies: r(u) = u − 1 − sg(2u) has the value −u − 1 but the
    derivative +1, so every step the Gauss-Newton model proposes (u up) raises J = ½(u + 1)²
    from u = 0. No step size passes at any ρ: a line-search failure."""

    def dynamics(self, d, k, x, u):
        return x

    def stage_residual(self, d, k, x, u):
        return u - 1.0 - jax.lax.stop_gradient(2.0 * u)

    def terminal_residual(self, d, x):
        return jnp.zeros((0,), x.dtype)


def test_a_line_search_failure_is_reported_and_does_not_move():
    U0 = jnp.zeros((3, 1))
    settings = ilqr.Settings(cost_tolerance=1e-14)
    sol = ilqr.solve(MisleadingProblem(), {}, jnp.zeros(1), U0, settings, 100)
    assert int(sol.status) == Status.LINE_SEARCH_FAILED
    assert float(sol.rho) >= settings.rho_max
    np.testing.assert_array_equal(sol.U, U0)  # no step was taken
    assert float(sol.cost) == pytest.approx(1.5)  # ½(0 + 1)² at each of 3 knots


def lq_case():
    d, N = lq_data(np.random.default_rng(0))
    x0 = np.array([1.0, -1.0, 0.5, 0.0])
    X_ref, U_ref = least_squares_reference(d, x0, N)
    data = jax.tree.map(jnp.asarray, d)
    J_ref = float(ilqr.objective(LinearProblem(), data, jnp.asarray(X_ref), jnp.asarray(U_ref)))
    return data, jnp.asarray(x0), jnp.zeros((N - 1, 2)), J_ref


def test_a_flat_regularised_step_is_a_stall_not_convergence():
    """At ρ = 10¹⁰ the step −(Quu + ρI)⁻¹Qu predicts almost no decrease although the gradient
    is large: the solve stops (STALLED), far from the optimum, and does not call it converged."""
    data, x0, U0, J_ref = lq_case()
    settings = ilqr.Settings(cost_tolerance=1e-6, rho_initial=1e10)
    sol = ilqr.solve(LinearProblem(), data, x0, U0, settings, max_iterations=50)
    assert int(sol.status) == Status.STALLED
    assert float(sol.cost) > 2.0 * J_ref
    unregularised = ilqr.solve(LinearProblem(), data, x0, U0, settings._replace(rho_initial=0.0))
    assert int(unregularised.status) == Status.CONVERGED
    assert float(unregularised.cost) == pytest.approx(J_ref, rel=1e-12)


def test_a_small_change_after_a_shortened_step_is_a_stall_not_convergence():
    """With the only step size α = 10⁻⁷ every accepted step changes J by less than the
    tolerance: a small change alone stops the solve as STALLED, not CONVERGED."""
    data, x0, U0, J_ref = lq_case()
    settings = ilqr.Settings(cost_tolerance=1e-6, alphas=(1e-7,))
    sol = ilqr.solve(LinearProblem(), data, x0, U0, settings, max_iterations=50)
    assert int(sol.status) == Status.STALLED and int(sol.iterations) == 1
    assert float(sol.cost) > 2.0 * J_ref
    J0 = ilqr.objective(LinearProblem(), data, ilqr.rollout(LinearProblem(), data, x0, U0), U0)
    assert float(sol.cost) < float(J0)  # the step was taken: it lowered J, by too little


def test_the_declined_step_of_a_converged_solve_is_the_exact_lq_minimiser():
    """Started 1e-3 from the LQ optimum with a loose tolerance, the solve stops CONVERGED
    without moving; the step it declined (`take_declined_step`) lands on the least-squares
    reference, unless the step would raise J. A solve stopped otherwise (STALLED) declines
    nothing."""
    data, x0, U0, J_ref = lq_case()
    d, N = lq_data(np.random.default_rng(0))
    X_ref, U_ref = least_squares_reference(d, np.asarray(x0), N)
    U_near = jnp.asarray(U_ref) + 1e-3 * jnp.asarray(
        np.random.default_rng(1).normal(size=U_ref.shape)
    )
    settings = ilqr.Settings(cost_tolerance=1e-3)
    sol = ilqr.solve(LinearProblem(), data, x0, U_near, settings, max_iterations=10)
    assert int(sol.status) == Status.CONVERGED and int(sol.iterations) == 1
    np.testing.assert_array_equal(sol.U, U_near)  # it did not move
    assert np.abs(np.asarray(sol.U) - U_ref).max() > 1e-4
    taken = ilqr.take_declined_step(LinearProblem(), data, sol)
    np.testing.assert_allclose(taken.U, U_ref, atol=1e-10)
    np.testing.assert_allclose(taken.X, X_ref, atol=1e-10)
    assert float(taken.cost) == pytest.approx(J_ref, rel=1e-10)
    # a step that would raise J (here the declined feedforward overshot 20 times) is not taken
    overshot = sol._replace(d=20.0 * sol.d)
    kept = ilqr.take_declined_step(LinearProblem(), data, overshot)
    for k in ("X", "U", "cost"):
        np.testing.assert_array_equal(getattr(kept, k), getattr(sol, k), err_msg=k)

    stalled = ilqr.solve(
        LinearProblem(), data, x0, U0, ilqr.Settings(cost_tolerance=1e-6, rho_initial=1e10)
    )
    assert int(stalled.status) == Status.STALLED
    kept = ilqr.take_declined_step(LinearProblem(), data, stalled)
    for k in ("X", "U", "cost"):
        np.testing.assert_array_equal(getattr(kept, k), getattr(stalled, k), err_msg=k)
