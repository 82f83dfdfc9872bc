"""Iterative LQR for one trajectory, in least-squares (Gauss-Newton) form.

A problem is any hashable object (a frozen dataclass; it is a `jit` static argument) with

    dynamics(data, k, x, u) -> x_{k+1}: (nx,)
    stage_residual(data, k, x, u) -> r_k: (nr,)       stage cost   ½‖r_k‖²
    terminal_residual(data, x) -> r_N: (nrN,)          terminal     ½‖r_N‖²

where `data` is a pytree of arrays (parameters, references, multipliers) and k the knot index
(0 ≤ k ≤ N-2), and optionally objective_constant(data) -> () subtracted from the objective.
The objective is J = Σ_k ½‖r_k‖² + ½‖r_N‖² (− constant); the Gauss-Newton expansion uses
∇J = JᵣᵀR and ∇²J ≈ JᵣᵀJᵣ (exact for quadratic costs).

One iteration: linearise (autodiff, vmapped over knots), backward Riccati pass (`lax.scan` in
reverse) with Quu + ρI, then a line search that rolls out all step sizes α at once (`vmap`)
with u = ū + α d + K (x − x̄) and takes the lowest cost among those whose actual/expected
decrease lies in [accept_low, accept_high]. ρ shrinks on success and grows on failure. The
whole solve is one `lax.while_loop` (`loop.iterate`); `jax.vmap(solve, ...)` solves many
problems at once.

Shapes: X: (N, nx), U: (N-1, nu), K: (N-1, nu, nx), d: (N-1, nu).
"""

from __future__ import annotations

import functools
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
from jax import lax

from jaxadmm.core import loop
from jaxadmm.core.status import Status


class Settings(NamedTuple):
    """Numbers of the iLQR solve (array-valued: changing them does not recompile).

    cost_tolerance: tol·max(1, |J|) bounds the expected decrease of a converged pass (ρ = 0);
      a pass whose regularised expected decrease, or whose |ΔJ| after a shortened (α < 1) or
      regularised step, is below it stalls.
    alphas: (n_alpha,) step sizes tried at once. rho_*: Quu regularisation.
    """

    cost_tolerance: Any = 1e-8
    alphas: Any = tuple(2.0**-i for i in range(10))
    accept_low: Any = 1e-8
    accept_high: Any = 10.0
    rho_initial: Any = 0.0
    rho_floor: Any = 1e-8  # ρ below this after a decrease is set to 0 (no regularisation)
    rho_fail_minimum: Any = 1e-6  # first nonzero ρ after a failure
    rho_decrease: Any = 1.6
    rho_increase: Any = 10.0
    rho_max: Any = 1e8


class Solution(NamedTuple):
    """Result of one iLQR solve.

    X: (N, nx), U: (N-1, nu), K: (N-1, nu, nx), d: (N-1, nu), cost: () objective,
    iterations: () passes done, status: () `Status`, rho: () final regularisation,
    cost_history: (max_iterations,) objective after each pass (NaN past the end).
    """

    X: jax.Array
    U: jax.Array
    K: jax.Array
    d: jax.Array
    cost: jax.Array
    iterations: jax.Array
    status: jax.Array
    rho: jax.Array
    cost_history: jax.Array


class Linearization(NamedTuple):
    """A: (N-1, nx, nx), B: (N-1, nx, nu), r: (N-1, nr), Rx: (N-1, nr, nx), Ru: (N-1, nr, nu),
    rN: (nrN,), RNx: (nrN, nx)."""

    A: jax.Array
    B: jax.Array
    r: jax.Array
    Rx: jax.Array
    Ru: jax.Array
    rN: jax.Array
    RNx: jax.Array


def rollout(problem, data, x0, U):
    """Open-loop simulation. x0: (nx,), U: (N-1, nu) -> X: (N, nx)."""

    def step(x, ku):
        k, u = ku
        xn = problem.dynamics(data, k, x, u)
        return xn, xn

    _, Xs = lax.scan(step, x0, (jnp.arange(U.shape[0]), U))
    return jnp.concatenate([x0[None], Xs])


def objective(problem, data, X, U):
    """J = Σ ½‖r_k‖² + ½‖r_N‖² of a trajectory. -> ()."""
    k = jnp.arange(U.shape[0])
    r = jax.vmap(lambda k, x, u: problem.stage_residual(data, k, x, u))(k, X[:-1], U)
    rN = problem.terminal_residual(data, X[-1])
    J = 0.5 * jnp.sum(r**2) + 0.5 * jnp.sum(rN**2)
    constant = getattr(problem, "objective_constant", None)  # optional: Σλ²/2μ of AL terms
    return J if constant is None else J - constant(data)


def linearize(problem, data, X, U) -> Linearization:
    """Dynamics and residual Jacobians at every knot (forward-mode autodiff, vmapped)."""
    nx = X.shape[-1]

    def knot(k, x, u):
        def f(xu):
            xx, uu = xu[:nx], xu[nx:]
            return problem.dynamics(data, k, xx, uu), problem.stage_residual(data, k, xx, uu)

        xu = jnp.concatenate([x, u])
        (_, r) = f(xu)
        Jf, Jr = jax.jacfwd(f)(xu)
        return Jf[:, :nx], Jf[:, nx:], r, Jr[:, :nx], Jr[:, nx:]

    A, B, r, Rx, Ru = jax.vmap(knot)(jnp.arange(U.shape[0]), X[:-1], U)
    term = lambda x: problem.terminal_residual(data, x)
    return Linearization(A, B, r, Rx, Ru, term(X[-1]), jax.jacfwd(term)(X[-1]))


def backward_pass(lin: Linearization, rho):
    """Riccati recursion on the Gauss-Newton model with Quu + ρI.

    The residual terms JᵣᵀJᵣ and Jᵣᵀr are formed for all knots at once; inside the reverse scan
    each knot costs a handful of fused matrix products on F = [A B]:
    [Qxx Qxu; Qux Quu] = JᵣᵀJᵣ + Fᵀ Vxx F, [Qx; Qu] = Jᵣᵀr + Fᵀ Vx.
    Returns K: (N-1, nu, nx), d: (N-1, nu), expected decrease terms dV: (2,) with
    ΔJ(α) ≈ α dV[0] + α² dV[1], and ok: () whether every Quu + ρI was positive definite.
    """
    nx = lin.A.shape[-1]
    Jr = jnp.concatenate([lin.Rx, lin.Ru], axis=-1)  # (N-1, nr, nx+nu)
    H = jnp.einsum("kri,krj->kij", Jr, Jr)  # (N-1, nx+nu, nx+nu)
    g = jnp.einsum("kri,kr->ki", Jr, lin.r)  # (N-1, nx+nu)
    F = jnp.concatenate([lin.A, lin.B], axis=-1)  # (N-1, nx, nx+nu)
    V = jnp.concatenate([lin.RNx.T @ lin.RNx, (lin.RNx.T @ lin.rN)[:, None]], axis=1)

    def step(V, z):
        F, H, g = z
        Vxx, Vx = V[:, :nx], V[:, nx]
        Q = H + F.T @ (Vxx @ F)
        q = g + F.T @ Vx
        Q = 0.5 * (Q + Q.T)
        Qxx, Qux, Quu = Q[:nx, :nx], Q[nx:, :nx], Q[nx:, nx:]
        Qx, Qu = q[:nx], q[nx:]
        Lc = jnp.linalg.cholesky(Quu + rho * jnp.eye(Quu.shape[0], dtype=Quu.dtype))
        rhs = jnp.concatenate([Qux, Qu[:, None]], axis=1)  # (nu, nx+1)
        G = -jax.scipy.linalg.cho_solve((Lc, True), rhs)  # [K d]
        K, d = G[:, :nx], G[:, nx]
        T = Quu @ G + rhs
        V = jnp.concatenate([Qxx, Qx[:, None]], axis=1) + jnp.concatenate(
            [K.T, Qux.T], 1
        ) @ jnp.concatenate([T, G], 0)
        V = V.at[:, :nx].set(0.5 * (V[:, :nx] + V[:, :nx].T))
        dV = jnp.stack([d @ Qu, 0.5 * d @ (Quu @ d)])
        return V, (K, d, dV, jnp.all(jnp.isfinite(Lc)))

    _, (K, d, dV, ok) = lax.scan(step, V, (F, H, g), reverse=True)
    return K, d, jnp.sum(dV, axis=0), jnp.all(ok)


def closed_loop_rollout(problem, data, X, U, K, d, alpha):
    """u_k = ū_k + α d_k + K_k (x_k − x̄_k) from x̄_0. -> (X_new, U_new)."""

    def step(x, z):
        k, xbar, ubar, Kk, dk = z
        u = ubar + alpha * dk + Kk @ (x - xbar)
        xn = problem.dynamics(data, k, x, u)
        return xn, (xn, u)

    _, (Xs, Us) = lax.scan(step, X[0], (jnp.arange(U.shape[0]), X[:-1], U, K, d))
    return jnp.concatenate([X[:1], Xs]), Us


def take_declined_step(problem, data, sol: Solution) -> Solution:
    """The solution after the step a CONVERGED solve declined. Its last pass, at the returned
    (X, U) with ρ = 0, predicted a decrease within the tolerance and did not move; the step is
    the closed-loop rollout of that pass's gains (K, d) at α = 1 (the Gauss-Newton step; on a
    linear-quadratic problem the exact minimiser), taken where it does not raise J. Any other
    status (its last pass moved, or stopped at a regularised or failed step), or a step that
    raises J or is not finite: sol unchanged. Replaces X: (N, nx), U: (N-1, nu) and cost."""
    Xn, Un = closed_loop_rollout(problem, data, sol.X, sol.U, sol.K, sol.d, 1.0)
    Jn = objective(problem, data, Xn, Un)
    take = (sol.status == Status.CONVERGED) & (Jn <= sol.cost)
    pick = lambda new, old: jnp.where(take, new, old)
    return sol._replace(X=pick(Xn, sol.X), U=pick(Un, sol.U), cost=pick(Jn, sol.cost))


class _Iterate(NamedTuple):
    """The iLQR iterate: X: (N, nx), U: (N-1, nu), the last gains K: (N-1, nu, nx) and
    d: (N-1, nu), cost: () J(X, U), rho: () the regularisation of the next pass."""

    X: jax.Array
    U: jax.Array
    K: jax.Array
    d: jax.Array
    cost: jax.Array
    rho: jax.Array


def _step(problem, data, settings: Settings, s: _Iterate, i) -> loop.Step:
    """One linearise / backward / line-search pass. Converged: the expected decrease of the
    unregularised step (ρ = 0) is within the tolerance (the iterate is not moved); stalled: the
    expected decrease of a regularised step (ρ > 0), or the change of J after a shortened
    (α < 1) or regularised step, is within it; failed: no step size passed at ρ_max."""
    lin = linearize(problem, data, s.X, s.U)
    K, d, dV, ok = backward_pass(lin, s.rho)
    alphas = jnp.asarray(settings.alphas, dtype=s.X.dtype)

    def trial(alpha):
        Xn, Un = closed_loop_rollout(problem, data, s.X, s.U, K, d, alpha)
        return Xn, Un, objective(problem, data, Xn, Un)

    Xs, Us, Js = jax.vmap(trial)(alphas)
    expected = -(alphas * dV[0] + alphas**2 * dV[1])
    ratio = (s.cost - Js) / expected
    passes = (
        ok & jnp.isfinite(Js) & (ratio >= settings.accept_low) & (ratio <= settings.accept_high)
    )
    best = jnp.argmin(jnp.where(passes, Js, jnp.inf))
    accepted = jnp.any(passes)

    tol = settings.cost_tolerance * jnp.maximum(1.0, jnp.abs(s.cost))
    # the model predicts no decrease: stationary when the step is unregularised (ρ = 0, the
    # Gauss-Newton decrement gᵀH⁻¹g), otherwise only a stall (ρ shrinks the decrement)
    flat = ok & (jnp.abs(dV[0]) <= tol)
    stationary = flat & (s.rho == 0)
    new_cost = jnp.where(accepted, Js[best], s.cost)
    # a small change after the full unregularised step goes on (the next pass's decrement
    # decides); after a shortened or regularised step it is a stall
    full = accepted & (alphas[best] == 1) & (s.rho == 0)
    small_change = accepted & ~full & (jnp.abs(s.cost - new_cost) <= tol)
    stalled = ~stationary & (flat | small_change)

    rho_up = jnp.minimum(
        jnp.maximum(s.rho * settings.rho_increase, settings.rho_fail_minimum), settings.rho_max
    )
    rho_down = s.rho / settings.rho_decrease
    rho_down = jnp.where(rho_down < settings.rho_floor, 0.0, rho_down)
    rho = jnp.where(accepted, rho_down, rho_up)
    failed = ~accepted & ~flat & (s.rho >= settings.rho_max)

    take = accepted & ~flat
    pick = lambda new, old: jnp.where(take, new, old)
    new = _Iterate(
        X=pick(Xs[best], s.X),
        U=pick(Us[best], s.U),
        K=K,
        d=d,
        cost=jnp.where(take, new_cost, s.cost),
        rho=rho,
    )
    return loop.Step(new, new.cost, converged=stationary, failed=failed, stalled=stalled)


@functools.partial(jax.jit, static_argnames=("problem", "max_iterations"))
def solve(
    problem,
    data,
    x0,
    U0,
    settings: Settings = Settings(),
    max_iterations: int = 100,
    iteration_limit=None,
) -> Solution:
    """Minimise J from the warm start U0: (N-1, nu) at the fixed initial state x0: (nx,).

    max_iterations (static) sizes the history; iteration_limit (an array, ≤ max_iterations)
    lowers the cap without recompiling.

    Stops on convergence (CONVERGED: the unregularised Gauss-Newton step predicts a decrease
    within the tolerance), on a stall (STALLED: the cost stopped changing, or a regularised
    step predicts no decrease), on a failed line search at maximum regularisation, after
    `max_iterations`, or at once on a non-finite initial rollout (status NONFINITE). A trial
    rollout with a non-finite cost never passes the line search, so every iterate is finite.
    The iterations are `loop.iterate` over `_step`.
    """
    X0 = rollout(problem, data, x0, U0)
    J0 = objective(problem, data, X0, U0)
    nu, nx = U0.shape[-1], x0.shape[-1]
    dtype = X0.dtype
    init = _Iterate(
        X=X0,
        U=U0,
        K=jnp.zeros((U0.shape[0], nu, nx), dtype),
        d=jnp.zeros_like(U0),
        cost=J0,
        rho=jnp.asarray(settings.rho_initial, dtype),
    )
    out = loop.iterate(
        functools.partial(_step, problem, data, settings),
        init,
        record=jax.ShapeDtypeStruct((), dtype),
        max_iterations=max_iterations,
        limit=iteration_limit,
        finite=jnp.isfinite(J0) & jnp.all(jnp.isfinite(X0)),
        failure=Status.LINE_SEARCH_FAILED,
    )
    s = out.state
    return Solution(s.X, s.U, s.K, s.d, s.cost, out.iteration, out.status, s.rho, out.history)
