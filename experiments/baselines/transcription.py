"""Direct transcription of any jaxadmm team problem as one NLP, for general NLP solvers
(experiments/gpu_bench.py hands it to jaxipm, the batched interior-point solver in JAX).

Written on the joint problem's protocol (`jaxadmm.team.joint.JointProblem`: the stacked state
z = [x_L; x_1; …; x_b], control v = [u_L; u_1; …; u_b]), so it covers every team the package
builds: both cable models, limits, obstacles, goals, the direction rows.

Variables w = [z_1 … z_{N-1}; v_0 … v_{N-2}] (flat; z_0 is the fixed initial state):

    f(w) = Σ_k ½‖r_k(z_k, v_k)‖² + ½‖r_N(z_{N-1})‖²       (the team's cost)
    c(w) = [z_{k+1} − step(z_k, v_k);  c_k(z_k, v_k);  c_N(z_{N-1})] = 0
           (without the cable-distance rows of k = 0: they depend on the fixed z_0 alone, and
           a row without variables would make the Jacobian rank deficient)
    d(w) = [h_k(z_k, v_k);  h_N(z_{N-1})] ≤ 0

The 3-D cable-alignment rows (f × e = 0, `model.direction_rows`) have rank 2 per cable: an
interior-point solver of IPOPT's kind regularises such a Jacobian, SciPy's SLSQP does not
(tests/test_experiments_batch.py solves the relaxation, which has no such rows, with SLSQP).

Shapes: Z: (N-1, nz), V: (N-1, nv), w: ((N-1)(nz + nv),).
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp

from jaxadmm.team import joint
from jaxadmm.team import model as tm


class Transcription(NamedTuple):
    """f(w, data) -> (), c(w, data) -> (ne,), d(w, data) -> (ni,); pack(XL, UL, XA, UA) -> w
    from trajectories XL: (N, nxL), UL: (N-1, nuL), XA: (b, N, nx), UA: (b, N-1, nu) (their
    first states dropped); unpack(w) -> (XL, UL, XA, UA) without the first states: XL
    (N-1, nxL), XA (b, N-1, nx)."""

    f: object
    c: object
    d: object
    pack: object
    unpack: object


def transcribe(team: tm.Team, knots: int) -> Transcription:
    """The NLP of `team` with `knots` knots (N)."""
    prob = joint.JointProblem(team)
    nz = team.load.nx + team.num_agents * team.agent.nx
    nv = team.load.nu + team.num_agents * team.agent.nu
    n1 = knots - 1
    ks = jnp.arange(n1)
    # the rows of stage_eq at k = 0 that hold variables: all but each cable's distance row,
    # the last of its team.stage_coupling_dim rows in the first block
    nc, b = team.stage_coupling_dim, team.num_agents
    distance = [i * nc + nc - 1 for i in range(b)]

    def split(w):
        return w[: n1 * nz].reshape(n1, nz), w[n1 * nz :].reshape(n1, nv)

    def path(w, data):
        """Z with the fixed initial state first: (N, nz); V: (N-1, nv)."""
        Z, V = split(w)
        z0 = prob.pack(data.x0_load, data.x0_agents)
        return jnp.concatenate([z0[None], Z]), V

    def f(w, data):
        Z, V = path(w, data)
        r = jax.vmap(lambda k, z, v: prob.stage_residual(data, k, z, v))(ks, Z[:-1], V)
        rN = prob.terminal_residual(data, Z[-1])
        return 0.5 * (jnp.sum(r**2) + jnp.sum(rN**2))

    def c(w, data):
        Z, V = path(w, data)
        step = jax.vmap(lambda k, z, v: prob.dynamics(data, k, z, v))(ks, Z[:-1], V)
        eq = jax.vmap(lambda k, z, v: prob.stage_eq(data, k, z, v))(ks, Z[:-1], V)
        first = jnp.delete(eq[0], jnp.array(distance), assume_unique_indices=True)
        return jnp.concatenate(
            [(Z[1:] - step).reshape(-1), first, eq[1:].reshape(-1), prob.terminal_eq(data, Z[-1])]
        )

    def d(w, data):
        Z, V = path(w, data)
        h = jax.vmap(lambda k, z, v: prob.stage_ineq(data, k, z, v))(ks, Z[:-1], V)
        return jnp.concatenate([h.reshape(-1), prob.terminal_ineq(data, Z[-1])])

    def pack(XL, UL, XA, UA):
        Z = prob.pack_trajectory(XL, XA)[1:]
        V = prob.pack_trajectory(UL, UA)
        return jnp.concatenate([Z.reshape(-1), V.reshape(-1)])

    def unpack(w):
        Z, V = split(w)
        XL, XA = prob.unpack_trajectory(Z, team.load.nx)
        UL, UA = prob.unpack_trajectory(V, team.load.nu)
        return XL, UL, XA, UA

    return Transcription(f, c, d, pack, unpack)
