"""Augmented-Lagrangian terms for equality and inequality constraints (PHR form).

For c(x, u) = 0 with multiplier λ and penalty μ > 0 the term is
    λ c + ½ μ c² = ½ ‖√μ (c + λ/μ)‖² − λ²/(2μ),
and for h(x, u) ≤ 0 (Powell-Hestenes-Rockafellar)
    (max(0, λ + μ h)² − λ²) / (2μ) = ½ ‖√μ max(0, h + λ/μ)‖² − λ²/(2μ).
Both are least-squares residuals plus a constant, so they join a body's cost residual and the
iLQR Gauss-Newton expansion gives the ALTRO-style JᵀIμJ Hessian and Jᵀ(λ + μc) gradient.
Updates: λ ← λ + μ c (equality), λ ← max(0, λ + μ h) (inequality), clipped to ±lambda_max.
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp


def eq_residual(c, lam, mu):
    """√μ (c + λ/μ); all arguments of one shape."""
    return jnp.sqrt(mu) * (c + lam / mu)


def ineq_residual(h, lam, mu):
    """√μ max(0, h + λ/μ) for h ≤ 0."""
    return jnp.sqrt(mu) * jnp.maximum(0.0, h + lam / mu)


def residual_constant(lam, mu):
    """Σ λ²/(2μ), the constant the residual form adds to λc + ½μc² (and to the PHR term)."""
    return jnp.sum(lam**2 / (2.0 * mu))


def update_eq(lam, mu, c, lambda_max=1e8):
    return jnp.clip(lam + mu * c, -lambda_max, lambda_max)


def update_ineq(lam, mu, h, lambda_max=1e8):
    return jnp.clip(lam + mu * h, 0.0, lambda_max)


def violation_eq(c):
    """max |c| (0 for an empty c)."""
    return jnp.max(jnp.abs(c), initial=0.0)


def violation_ineq(h):
    """max(0, max h) (0 for an empty h)."""
    return jnp.max(jnp.maximum(h, 0.0), initial=0.0)


class ConstraintValues(NamedTuple):
    """Constraint values of a whole trajectory.

    eq: (N-1, ne) stage equalities, ineq: (N-1, ni) stage inequalities (≤ 0),
    eq_N: (neN,) terminal equalities, ineq_N: (niN,) terminal inequalities.
    Multipliers and penalties use the same structure.
    """

    eq: jax.Array
    ineq: jax.Array
    eq_N: jax.Array
    ineq_N: jax.Array


def evaluate(problem, data, X, U) -> ConstraintValues:
    """All constraint values of a problem with stage_eq/stage_ineq/terminal_eq/terminal_ineq."""
    k = jnp.arange(U.shape[0])
    stage = lambda fn: jax.vmap(lambda k, x, u: fn(data, k, x, u))(k, X[:-1], U)
    return ConstraintValues(
        eq=stage(problem.stage_eq),
        ineq=stage(problem.stage_ineq),
        eq_N=problem.terminal_eq(data, X[-1]),
        ineq_N=problem.terminal_ineq(data, X[-1]),
    )


def max_violation(c: ConstraintValues):
    """max over every equality |c| and inequality max(h, 0). -> ()."""
    return jnp.max(
        jnp.stack(
            [
                violation_eq(c.eq),
                violation_ineq(c.ineq),
                violation_eq(c.eq_N),
                violation_ineq(c.ineq_N),
            ]
        )
    )


def like(c: ConstraintValues, value) -> ConstraintValues:
    """A multiplier/penalty structure shaped like c, filled with value."""
    return jax.tree.map(lambda a: jnp.full_like(a, value), c)


def update(lam: ConstraintValues, mu: ConstraintValues, c: ConstraintValues, lambda_max=1e8):
    """Multiplier update for every block."""
    return ConstraintValues(
        eq=update_eq(lam.eq, mu.eq, c.eq, lambda_max),
        ineq=update_ineq(lam.ineq, mu.ineq, c.ineq, lambda_max),
        eq_N=update_eq(lam.eq_N, mu.eq_N, c.eq_N, lambda_max),
        ineq_N=update_ineq(lam.ineq_N, mu.ineq_N, c.ineq_N, lambda_max),
    )


def stage_residual(c_eq, c_ineq, lam: ConstraintValues, mu: ConstraintValues, k):
    """AL residual of knot k's constraints. -> (ne + ni,)."""
    return jnp.concatenate(
        [eq_residual(c_eq, lam.eq[k], mu.eq[k]), ineq_residual(c_ineq, lam.ineq[k], mu.ineq[k])]
    )


def terminal_residual(c_eq, c_ineq, lam: ConstraintValues, mu: ConstraintValues):
    """AL residual of the terminal constraints. -> (neN + niN,)."""
    return jnp.concatenate(
        [eq_residual(c_eq, lam.eq_N, mu.eq_N), ineq_residual(c_ineq, lam.ineq_N, mu.ineq_N)]
    )


def total_constant(lam: ConstraintValues, mu: ConstraintValues):
    """Σ λ²/(2μ) over every block."""
    return sum(residual_constant(l, m) for l, m in zip(lam, mu))
