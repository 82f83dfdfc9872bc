"""The centralized baseline: the whole team as one trajectory problem, solved by AL-iLQR.

Joint state z = [x_L; x_1; …; x_b] (nxL + b·nx), control v = [u_L; u_1; …; u_b]
(nuL + b·nu). Dynamics are the bodies' own (cable directions from knot k in the tension model),
the cost is the sum of the bodies' costs, and the coupling constraints of `model.py` (plus the
optional terminal goals) are handled by the augmented Lagrangian of `auglag.py`.
"""

from __future__ import annotations

import dataclasses
import functools

import jax
import jax.numpy as jnp

from jaxadmm.core import auglag, integrators
from jaxadmm.core import constraints as cons
from jaxadmm.team import environment as envm
from jaxadmm.team import model as tm
from jaxadmm.team.duals import Duals


@dataclasses.dataclass(frozen=True)
class JointProblem:
    """The stacked team problem (static); its data is a `team.TeamData`."""

    team: tm.Team

    # --- packing ------------------------------------------------------------------------
    def split_state(self, z):
        t = self.team
        nxL = t.load.nx
        return z[:nxL], z[nxL:].reshape(t.num_agents, t.agent.nx)

    def split_control(self, v):
        t = self.team
        nuL = t.load.nu
        return v[:nuL], v[nuL:].reshape(t.num_agents, t.agent.nu)

    @staticmethod
    def pack(xl, xa):
        """[x_L; x_1; …; x_b] from x_L: (nxL,) and x_A: (b, nx) (also for controls)."""
        return jnp.concatenate([xl, xa.reshape(-1)])

    def pack_trajectory(self, XL, XA):
        """(N, nxL), (b, N, nx) -> (N, nxL + b·nx)."""
        return jnp.concatenate([XL, jnp.transpose(XA, (1, 0, 2)).reshape(XL.shape[0], -1)], 1)

    def unpack_trajectory(self, Z, width_load):
        """(N, nxL + b·n) -> (N, nxL), (b, N, n)."""
        b = self.team.num_agents
        ZA = Z[:, width_load:].reshape(Z.shape[0], b, -1)
        return Z[:, :width_load], jnp.transpose(ZA, (1, 0, 2))

    # --- problem protocol --------------------------------------------------------------
    def dynamics(self, data: tm.TeamData, k, z, v):
        t = self.team
        xl, xa = self.split_state(z)
        ul, ua = self.split_control(v)
        xl_n = integrators.discrete_step(
            t.load, t.integrator, data.load.params, xl, ul, tm.load_exogenous(t, xa), data.load.dt
        )
        wa = tm.agent_exogenous(t, xl)
        xa_n = jax.vmap(
            lambda p, x, u, dt: integrators.discrete_step(t.agent, t.integrator, p, x, u, wa, dt)
        )(data.agents.params, xa, ua, data.agents.dt)
        return self.pack(xl_n, xa_n)

    def stage_residual(self, data: tm.TeamData, k, z, v):
        t = self.team
        xl, xa = self.split_state(z)
        ul, ua = self.split_control(v)
        rl = t.load_problem.stage_residual(data.load, k, xl, ul)
        ra = jax.vmap(lambda d, x, u: t.agent_problem.stage_residual(d, k, x, u))(
            data.agents, xa, ua
        )
        return jnp.concatenate([rl, ra.reshape(-1)])

    def terminal_residual(self, data: tm.TeamData, z):
        t = self.team
        xl, xa = self.split_state(z)
        rl = t.load_problem.terminal_residual(data.load, xl)
        ra = jax.vmap(lambda d, x: t.agent_problem.terminal_residual(d, x))(data.agents, xa)
        return jnp.concatenate([rl, ra.reshape(-1)])

    def stage_eq(self, data: tm.TeamData, k, z, v):
        t = self.team
        xl, xa = self.split_state(z)
        ul, ua = self.split_control(v)
        c = jax.vmap(lambda i, ell, x, u: tm.stage_coupling(t, ell, i, x, u, xl, ul))(
            jnp.arange(t.num_agents), data.cable_length, xa, ua
        )
        if not t.along:
            return c.reshape(-1)
        al, _ = jax.vmap(lambda i, x: tm.direction_rows(t, i, x, xl, ul, tm.tension_min(data.env)))(
            jnp.arange(t.num_agents), xa
        )
        return jnp.concatenate([c.reshape(-1), al.reshape(-1)])

    def _pull(self, data, z, v):
        t = self.team
        if not t.along:
            return jnp.zeros((0,), z.dtype)
        xl, xa = self.split_state(z)
        ul, ua = self.split_control(v)
        _, pl = jax.vmap(lambda i, x: tm.direction_rows(t, i, x, xl, ul, tm.tension_min(data.env)))(
            jnp.arange(t.num_agents), xa
        )
        return pl.reshape(-1)

    def stage_ineq(self, data: tm.TeamData, k, z, v):
        t = self.team
        if not t.limits.any:
            return self._pull(data, z, v)
        xl, xa = self.split_state(z)
        ul, ua = self.split_control(v)
        lim, env = t.limits, data.env
        others = xa[:, : t.dim]
        ha = jax.vmap(lambda i, x, u: envm.agent_stage(lim, env, t.agent, k, x, u, i, others))(
            jnp.arange(t.num_agents), xa, ua
        )
        return jnp.concatenate(
            [envm.load_stage(lim, env, t.load, k, xl, ul), ha.reshape(-1), self._pull(data, z, v)]
        )

    def terminal_eq(self, data: tm.TeamData, z):
        t = self.team
        xl, xa = self.split_state(z)
        c = jax.vmap(lambda ell, x: tm.terminal_coupling(t, ell, x, xl))(data.cable_length, xa)
        parts = [c.reshape(-1)]
        if t.load_has_goal:
            parts.append(xl - data.load.cost.x_ref[-1])
        if t.terminal_goal:
            parts.append((xa - data.agents.cost.x_ref[:, -1]).reshape(-1))
        return jnp.concatenate(parts)

    def terminal_ineq(self, data: tm.TeamData, z):
        t = self.team
        if not t.limits.any:
            return jnp.zeros((0,), z.dtype)
        xl, xa = self.split_state(z)
        lim, env = t.limits, data.env
        others = xa[:, : t.dim]
        ha = jax.vmap(lambda i, x: envm.agent_terminal(lim, env, t.agent, x, i, others))(
            jnp.arange(t.num_agents), xa
        )
        return jnp.concatenate([envm.load_terminal(lim, env, t.load, xl), ha.reshape(-1)])


def joint_rows(team: tm.Team, d: Duals) -> cons.ConstraintValues:
    """The team's rows in the `Duals` layout (values, multipliers or penalties) in the joint
    problem's layout, knot by knot as `JointProblem` stacks them:

        eq: (N-1, b·nc + b·na)       [coupling of agent 1..b; alignment of agent 1..b]
        ineq: (N-1, nl + b·nh + b·p) [load limits; agent limits of 1..b; pull of 1..b]
                                     (limits only when the team has any)
        eq_N: (b + g + b·ga)         [terminal distances; load goal (g = nxL, or 0
                                     without one); agent goals (ga = nx, or 0)]
        ineq_N: (nlN + b·nhN)        [load limits; agent limits] (empty without limits)

    The position copies of the tension model (`copies.py`) have no joint rows and are left
    out."""
    e, h = d.eq, d.ineq
    K = e.stage.shape[1]
    knots = lambda a: jnp.transpose(a, (1, 0, 2)).reshape(K, -1)  # (b, K, w) -> (K, b·w)
    eq = [knots(e.stage)] + ([knots(e.align)] if team.along else [])
    if team.limits.any:
        ineq = [h.load, knots(h.agents), knots(h.pull)]
        ineq_N = jnp.concatenate([h.load_N, h.agents_N.reshape(-1)])
    else:
        ineq = [knots(h.pull)]
        ineq_N = jnp.zeros((0,), e.stage.dtype)
    eq_N = jnp.concatenate([e.terminal.reshape(-1), e.goal_load, e.goal_agents.reshape(-1)])
    return cons.ConstraintValues(
        jnp.concatenate(eq, axis=1), jnp.concatenate(ineq, axis=1), eq_N, ineq_N
    )


@functools.partial(
    jax.jit, static_argnames=("team", "max_outer_iterations", "inner_max_iterations")
)
def solve(
    team: tm.Team,
    data: tm.TeamData,
    UL0,
    UA0,
    settings: auglag.Settings = auglag.Settings(),
    max_outer_iterations: int = 30,
    inner_max_iterations: int = 100,
    lam0: Duals | None = None,
):
    """Joint AL-iLQR from the initial controls UL0: (N-1, nuL), UA0: (b, N-1, nu) and the
    multipliers lam0 (a `Duals`, for example an ADMM solve's, mapped by `joint_rows`; None:
    zero).

    -> (auglag.Solution on the stacked system, XL, UL, XA, UA unpacked).
    """
    prob = JointProblem(team)
    z0 = prob.pack(data.x0_load, data.x0_agents)
    V0 = prob.pack_trajectory(UL0, UA0)
    lam = None if lam0 is None else joint_rows(team, lam0)
    sol = auglag.solve(
        prob, data, z0, V0, settings, max_outer_iterations, inner_max_iterations, lam
    )
    XL, XA = prob.unpack_trajectory(sol.X, team.load.nx)
    UL, UA = prob.unpack_trajectory(sol.U, team.load.nu)
    return sol, XL, UL, XA, UA
