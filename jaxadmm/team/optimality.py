"""First-order optimality of a team plan, measured apart from the solver that found it.

The plan's model controls U = (UL: (N-1, nuL), UA: (b, N-1, nu)) fix every trajectory by the
joint rollout (`model.simulate`), so the team problem reads, in single-shooting form,

    min_U J(U)  s.t.  c(U) = 0 (every coupling, copy-free, and goal row of `duals`),
                      h(U) ≤ 0 (every inequality row).

At a KKT point there are multipliers y with ∇J + Gᵀy = 0, G the Jacobian of the equality
rows and of the active inequality rows (h ≥ −active_tolerance). The certificate takes the
least-squares multipliers y = argmin ‖∇J + Gᵀy‖₂ (singular values below `RCOND` relative
dropped), which exist for any plan, and reports the stationarity residual r = ∇J + Gᵀy
relative to the cost gradient: ‖r‖∞ / max(‖∇J‖∞, ε). It needs neither the solver's
multipliers (ADMM's converge more slowly than its plan) nor a reference optimum. The signs of
the inequality multipliers are not checked: it certifies stationarity, not complementarity,
and a plan with max violation above the constraint tolerance is judged by the primal test,
not here.
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp
from jax.flatten_util import ravel_pytree

from jaxadmm.team import model as tm
from jaxadmm.team.duals import constraint_values

# singular values of G below RCOND times the largest count as zero: dependent rows (the three
# rows of f × e = 0 have rank 2) stay dependent under rounding
RCOND = 1e-9


class Certificate(NamedTuple):
    """stationarity: () ‖∇J + Gᵀy‖∞ at the least-squares y; gradient: () ‖∇J‖∞;
    relative: () stationarity / max(gradient, ε); rows: () int32 rows in G (equalities and
    active inequalities); variables: () int32 entries of U."""

    stationarity: jax.Array
    gradient: jax.Array
    relative: jax.Array
    rows: jax.Array
    variables: jax.Array


def _values(team: tm.Team, data: tm.TeamData, UL, UA):
    """[J; equality rows; inequality rows] of the plan with model controls, and the number of
    equality rows m. -> ((1 + m + p,), m)."""
    UL, UA = jnp.asarray(UL), jnp.asarray(UA)
    XL, XA = tm.simulate(team, data, UL, UA)
    c = constraint_values(team, data, XL, UL, XA, UA)
    eq, ineq = ravel_pytree(c.eq)[0], ravel_pytree(c.ineq)[0]
    J = tm.team_cost(team, data, XL, UL, XA, UA)
    return jnp.concatenate([J[None], eq, ineq]), eq.size


def stationarity_rows(team: tm.Team, data: tm.TeamData, UL, UA, active_tolerance=1e-4):
    """∇J: (n,), and G: (m + p, n) the Jacobian of the rows, inactive inequality rows zeroed
    and every row scaled to unit length (the stationarity residual does not change), at the
    plan UL: (N-1, nuL), UA: (b, N-1, nu). -> (∇J, G, rows in G: () int32)."""
    v, unravel = ravel_pytree((jnp.asarray(UL), jnp.asarray(UA)))
    values = lambda v: _values(team, data, *unravel(v))[0]
    f, m = _values(team, data, UL, UA)
    D = jax.jacfwd(values)(v)  # (1 + m + p, n): ∇J and G, one forward pass per entry of U
    active = jnp.concatenate([jnp.ones((m,), bool), f[1 + m :] >= -active_tolerance])
    G = D[1:] * active[:, None]  # inactive rows zeroed: no multiplier
    norms = jnp.linalg.norm(G, axis=1, keepdims=True)
    return D[0], G / jnp.where(norms > 0, norms, 1.0), jnp.sum(active, dtype=jnp.int32)


def from_residual(g, r, rows) -> Certificate:
    """The certificate from ∇J: (n,), the residual r: (n,) and the row count (JAX or NumPy)."""
    stat, grad = jnp.max(jnp.abs(r), initial=0.0), jnp.max(jnp.abs(g), initial=0.0)
    tiny = jnp.finfo(jnp.result_type(g)).tiny
    return Certificate(stat, grad, stat / jnp.maximum(grad, tiny), rows, jnp.int32(g.size))


def certify(team: tm.Team, data: tm.TeamData, UL, UA, active_tolerance=1e-4) -> Certificate:
    """The stationarity certificate of the plan UL: (N-1, nuL), UA: (b, N-1, nu) (model
    controls, copies dropped). -> `Certificate`, NaN where the least-squares solve failed.

    Gᵀ = QR, R = U S Vᵀ: the columns of QU with s_i ≥ RCOND·s_0 span the rows' range, and
    r = g − B Bᵀ g with B those columns. LAPACK's SVD of the tall Gᵀ itself fails on some of
    these matrices and that of R rarely does (then NaN; `jaxadmm.app.solve.certificate` then
    redoes the least squares with NumPy)."""
    g, G, rows = stationarity_rows(team, data, UL, UA, active_tolerance)
    Q, R = jnp.linalg.qr(G.T)
    U, S, _ = jnp.linalg.svd(R)
    B = Q @ U
    r = g - B @ jnp.where(S > RCOND * S[0], B.T @ g, 0.0)
    return from_residual(g, r, rows)
