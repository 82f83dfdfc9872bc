"""Augmented-Lagrangian iLQR (ALTRO's outer loop) for constrained trajectory problems.

A constrained problem is an iLQR problem (see `ilqr.py`) that also has

    stage_eq(data, k, x, u) -> (ne,)      c(x, u) = 0,  knots 0..N-2
    stage_ineq(data, k, x, u) -> (ni,)    h(x, u) ≤ 0
    terminal_eq(data, x) -> (neN,),  terminal_ineq(data, x) -> (niN,)

(empty arrays where there are none). `Augmented(problem)` adds the PHR terms of
`constraints.py` to its residuals; the outer loop solves it by iLQR (warm-started, at most
`inner_max_iterations` passes), then updates λ ← λ + μc (λ ≥ 0 for h) and μ ← min(φμ, μ_max),
until max violation ≤ constraint_tolerance with a converged inner solve, or the outer cap.
The whole solve is one jit-compiled `lax.while_loop`.
"""

from __future__ import annotations

import dataclasses
import functools
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
from jax import lax

from jaxadmm.core import constraints as cons
from jaxadmm.core import ilqr
from jaxadmm.core.status import Status


class ALData(NamedTuple):
    """data: the base problem's data; lam, mu: `ConstraintValues` multipliers and penalties."""

    data: Any
    lam: cons.ConstraintValues
    mu: cons.ConstraintValues


@dataclasses.dataclass(frozen=True)
class Augmented:
    """The unconstrained iLQR problem min J + AL terms, for fixed multipliers (static)."""

    base: Any

    def dynamics(self, d: ALData, k, x, u):
        return self.base.dynamics(d.data, k, x, u)

    def stage_residual(self, d: ALData, k, x, u):
        b = self.base
        al = cons.stage_residual(
            b.stage_eq(d.data, k, x, u), b.stage_ineq(d.data, k, x, u), d.lam, d.mu, k
        )
        return jnp.concatenate([b.stage_residual(d.data, k, x, u), al])

    def terminal_residual(self, d: ALData, x):
        b = self.base
        al = cons.terminal_residual(
            b.terminal_eq(d.data, x), b.terminal_ineq(d.data, x), d.lam, d.mu
        )
        return jnp.concatenate([b.terminal_residual(d.data, x), al])

    def objective_constant(self, d: ALData):
        return cons.total_constant(d.lam, d.mu)


class Settings(NamedTuple):
    """Numbers of the outer loop (arrays: changing them does not recompile)."""

    constraint_tolerance: Any = 1e-6
    penalty_initial: Any = 1.0
    penalty_scaling: Any = 10.0
    penalty_max: Any = 1e8
    lambda_max: Any = 1e8
    inner: ilqr.Settings = ilqr.Settings(cost_tolerance=1e-6)


class Solution(NamedTuple):
    """X: (N, nx), U: (N-1, nu), K: (N-1, nu, nx) last gains, cost: () the problem's own cost
    (without AL terms), max_violation: (), status: (), outer_iterations: (),
    inner_iterations: () total iLQR passes, lam, mu: final multipliers and penalties,
    violation_history, cost_history: (max_outer_iterations,) (NaN past the end)."""

    X: jax.Array
    U: jax.Array
    K: jax.Array
    cost: jax.Array
    max_violation: jax.Array
    status: jax.Array
    outer_iterations: jax.Array
    inner_iterations: jax.Array
    lam: cons.ConstraintValues
    mu: cons.ConstraintValues
    violation_history: jax.Array
    cost_history: jax.Array


class _State(NamedTuple):
    X: jax.Array
    U: jax.Array
    K: jax.Array
    lam: cons.ConstraintValues
    mu: cons.ConstraintValues
    violation: jax.Array
    cost: jax.Array
    outer: jax.Array
    inner: jax.Array
    status: jax.Array
    violation_history: jax.Array
    cost_history: jax.Array


def base_cost(problem, data, X, U):
    """The objective of the base problem (its own cost, no AL terms)."""
    return ilqr.objective(problem, data, X, U)


@functools.partial(
    jax.jit, static_argnames=("problem", "max_outer_iterations", "inner_max_iterations")
)
def solve(
    problem,
    data,
    x0,
    U0,
    settings: Settings = Settings(),
    max_outer_iterations: int = 30,
    inner_max_iterations: int = 100,
    lam0: cons.ConstraintValues | None = None,
) -> Solution:
    """Solve min J s.t. the problem's constraints from the warm start U0: (N-1, nu)."""
    X0 = ilqr.rollout(problem, data, x0, U0)
    c0 = cons.evaluate(problem, data, X0, U0)
    dtype = X0.dtype
    lam = cons.like(c0, 0.0) if lam0 is None else lam0
    mu = cons.like(c0, settings.penalty_initial)
    nu, nx = U0.shape[-1], x0.shape[-1]
    hist = jnp.full((max_outer_iterations,), jnp.nan, dtype)
    aug = Augmented(problem)
    init = _State(
        X0,
        U0,
        jnp.zeros((U0.shape[0], nu, nx), dtype),
        lam,
        mu,
        cons.max_violation(c0),
        base_cost(problem, data, X0, U0),
        jnp.int32(0),
        jnp.int32(0),
        jnp.int32(Status.RUNNING),
        hist,
        hist,
    )

    def cond(s):
        return (s.status == Status.RUNNING) & (s.outer < max_outer_iterations)

    def body(s):
        inner = ilqr.solve(
            aug,
            ALData(data, s.lam, s.mu),
            x0,
            s.U,
            settings.inner,
            max_iterations=inner_max_iterations,
        )
        c = cons.evaluate(problem, data, inner.X, inner.U)
        violation = cons.max_violation(c)
        cost = base_cost(problem, data, inner.X, inner.U)
        lam = cons.update(s.lam, s.mu, c, settings.lambda_max)
        mu = jax.tree.map(
            lambda m: jnp.minimum(m * settings.penalty_scaling, settings.penalty_max), s.mu
        )
        finite = jnp.isfinite(cost) & jnp.isfinite(violation)
        done = (violation <= settings.constraint_tolerance) & (inner.status == Status.CONVERGED)
        status = jnp.where(done, Status.CONVERGED, Status.RUNNING)
        status = jnp.where(finite & (inner.status != Status.NONFINITE), status, Status.NONFINITE)
        keep = status != Status.NONFINITE  # keep the last finite iterate
        pick = lambda new, old: jax.tree.map(lambda a, b: jnp.where(keep, a, b), new, old)
        return _State(
            X=pick(inner.X, s.X),
            U=pick(inner.U, s.U),
            K=pick(inner.K, s.K),
            lam=pick(lam, s.lam),
            mu=pick(mu, s.mu),
            violation=jnp.where(keep, violation, s.violation),
            cost=jnp.where(keep, cost, s.cost),
            outer=s.outer + 1,
            inner=s.inner + inner.iterations,
            status=status.astype(jnp.int32),
            violation_history=s.violation_history.at[s.outer].set(violation),
            cost_history=s.cost_history.at[s.outer].set(cost),
        )

    s = lax.while_loop(cond, body, init)
    status = jnp.where(s.status == Status.RUNNING, Status.MAX_ITERATIONS, s.status)
    return Solution(
        s.X,
        s.U,
        s.K,
        s.cost,
        s.violation,
        status.astype(jnp.int32),
        s.outer,
        s.inner,
        s.lam,
        s.mu,
        s.violation_history,
        s.cost_history,
    )
