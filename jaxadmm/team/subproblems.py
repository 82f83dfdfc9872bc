"""The ADMM subproblems: agent i (the load fixed) and the load (the agents fixed), each an
iLQR problem whose residuals carry the augmented-Lagrangian terms of its coupling rows."""

from __future__ import annotations

import dataclasses
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp

from jaxadmm.core import constraints as cons
from jaxadmm.core import ilqr, integrators
from jaxadmm.models.body_problem import BodyData
from jaxadmm.team import environment as envm
from jaxadmm.team import model as tm
from jaxadmm.team.copies import copy_rows, copy_width
from jaxadmm.team.duals import AgentDuals, Duals, agent_duals


class AgentData(NamedTuple):
    """One agent's subproblem. body: its BodyData; index: (); length: (); XL: (N, nxL),
    UL: (N-1, nuL) the load's latest trajectory; others: (b, N, d) every agent's positions of
    the previous outer iteration (separation); env: the Environment; lam, mu: its slice of
    the Duals (`AgentDuals`: stage (N-1, nc), terminal (1,), goal (nx,) or (0,),
    copies (N-1, 2w), ineq (N-1, na), ineq_N (naN,)). Controls are the ADMM controls (with
    copies)."""

    body: BodyData
    index: jax.Array
    length: jax.Array
    XL: jax.Array
    UL: jax.Array
    others: jax.Array
    env: Any
    lam: AgentDuals
    mu: AgentDuals


@dataclasses.dataclass(frozen=True)
class AgentSubproblem:
    """min J_i + AL terms of agent i's coupling (and goal) constraints, the load fixed."""

    team: tm.Team

    def dynamics(self, d: AgentData, k, x, v):
        t = self.team
        # w: the load position, the agent's own copy of it or the load's latest trajectory
        u = v[: t.agent.nu]
        w = v[t.agent.nu :] if copy_width(t) else tm.agent_exogenous(t, d.XL[k])
        return integrators.discrete_step(t.agent, t.integrator, d.body.params, x, u, w, d.body.dt)

    def stage_residual(self, d: AgentData, k, x, v):
        t = self.team
        u = v[: t.agent.nu]
        c = tm.stage_coupling(t, d.length, d.index, x, u, d.XL[k], d.UL[k, : t.load.nu])
        parts = [
            t.agent_problem.stage_residual(d.body, k, x, u),
            cons.eq_residual(c, d.lam.stage[k], d.mu.stage[k]),
        ]
        if t.along:
            al, pl = tm.direction_rows(
                t, d.index, x, d.XL[k], d.UL[k, : t.load.nu], tm.tension_min(d.env)
            )
            parts.append(cons.eq_residual(al, d.lam.align[k], d.mu.align[k]))
            parts.append(cons.ineq_residual(pl, d.lam.pull[k], d.mu.pull[k]))
        if copy_width(t):
            cp = copy_rows(t, d.index, x, v, d.XL[k], d.UL[k])
            parts.append(cons.eq_residual(cp, d.lam.copies[k], d.mu.copies[k]))
        if t.limits.any:
            h = envm.agent_stage(t.limits, d.env, t.agent, k, x, u, d.index, d.others[:, k])
            parts.append(cons.ineq_residual(h, d.lam.ineq[k], d.mu.ineq[k]))
        return jnp.concatenate(parts)

    def terminal_residual(self, d: AgentData, x):
        t = self.team
        c = tm.terminal_coupling(t, d.length, x, d.XL[-1])
        goal = x - d.body.cost.x_ref[-1] if t.terminal_goal else jnp.zeros((0,), x.dtype)
        parts = [
            t.agent_problem.terminal_residual(d.body, x),
            cons.eq_residual(c, d.lam.terminal, d.mu.terminal),
            cons.eq_residual(goal, d.lam.goal, d.mu.goal),
        ]
        if t.limits.any:
            h = envm.agent_terminal(t.limits, d.env, t.agent, x, d.index, d.others[:, -1])
            parts.append(cons.ineq_residual(h, d.lam.ineq_N, d.mu.ineq_N))
        return jnp.concatenate(parts)

    def objective_constant(self, d: AgentData):
        # Σ λ²/2μ; the order of the terms fixes the rounding of the sum
        terms = lambda a: (a.stage, a.terminal, a.goal, a.ineq, a.ineq_N, a.copies, a.align, a.pull)
        return sum(cons.residual_constant(l, m) for l, m in zip(terms(d.lam), terms(d.mu)))


class LoadData(NamedTuple):
    """The load's subproblem. body: its BodyData; lengths: (b,); XA: (b, N, nx),
    UA: (b, N-1, nu) the agents' latest trajectories; env: the Environment; lam, mu: Duals."""

    body: BodyData
    lengths: jax.Array
    XA: jax.Array
    UA: jax.Array
    env: Any
    lam: Duals
    mu: Duals


@dataclasses.dataclass(frozen=True)
class LoadSubproblem:
    """min J_L + AL terms of every coupling constraint (and its goal), the agents fixed."""

    team: tm.Team

    def dynamics(self, d: LoadData, k, x, v):
        t = self.team
        # w: the agents' positions, the load's copies of them or their latest trajectories
        u = v[: t.load.nu]
        w = v[t.load.nu :] if copy_width(t) else tm.load_exogenous(t, d.XA[:, k])
        return integrators.discrete_step(t.load, t.integrator, d.body.params, x, u, w, d.body.dt)

    def stage_residual(self, d: LoadData, k, x, v):
        t = self.team
        u = v[: t.load.nu]
        idx = jnp.arange(t.num_agents)
        c = jax.vmap(lambda i, ell, xa, ua: tm.stage_coupling(t, ell, i, xa, ua, x, u))(
            idx, d.lengths, d.XA[:, k], d.UA[:, k, : t.agent.nu]
        )
        al = cons.eq_residual(c, d.lam.eq.stage[:, k], d.mu.eq.stage[:, k])
        parts = [t.load_problem.stage_residual(d.body, k, x, u), al.reshape(-1)]
        if t.along:
            least = tm.tension_min(d.env)
            ar, pr = jax.vmap(lambda i, xa: tm.direction_rows(t, i, xa, x, u, least))(
                idx, d.XA[:, k]
            )
            parts.append(
                cons.eq_residual(ar, d.lam.eq.align[:, k], d.mu.eq.align[:, k]).reshape(-1)
            )
            parts.append(
                cons.ineq_residual(pr, d.lam.ineq.pull[:, k], d.mu.ineq.pull[:, k]).reshape(-1)
            )
        if copy_width(t):
            cp = jax.vmap(lambda i, xa, ua: copy_rows(t, i, xa, ua, x, v))(
                idx, d.XA[:, k], d.UA[:, k]
            )
            parts.append(
                cons.eq_residual(cp, d.lam.eq.copies[:, k], d.mu.eq.copies[:, k]).reshape(-1)
            )
        if t.limits.any:
            h = envm.load_stage(t.limits, d.env, t.load, k, x, u)
            parts.append(cons.ineq_residual(h, d.lam.ineq.load[k], d.mu.ineq.load[k]))
        return jnp.concatenate(parts)

    def terminal_residual(self, d: LoadData, x):
        t = self.team
        c = jax.vmap(lambda ell, xa: tm.terminal_coupling(t, ell, xa, x))(d.lengths, d.XA[:, -1])
        goal = x - d.body.cost.x_ref[-1] if t.load_has_goal else jnp.zeros((0,), x.dtype)
        parts = [
            t.load_problem.terminal_residual(d.body, x),
            cons.eq_residual(c, d.lam.eq.terminal, d.mu.eq.terminal).reshape(-1),
            cons.eq_residual(goal, d.lam.eq.goal_load, d.mu.eq.goal_load),
        ]
        if t.limits.any:
            h = envm.load_terminal(t.limits, d.env, t.load, x)
            parts.append(cons.ineq_residual(h, d.lam.ineq.load_N, d.mu.ineq.load_N))
        return jnp.concatenate(parts)

    def objective_constant(self, d: LoadData):
        # Σ λ²/2μ over the load's rows; the order of the terms fixes the rounding of the sum
        terms = lambda a: (
            a.eq.stage,
            a.eq.terminal,
            a.eq.goal_load,
            a.eq.copies,
            a.ineq.load,
            a.ineq.load_N,
            a.eq.align,
            a.ineq.pull,
        )
        return sum(cons.residual_constant(l, m) for l, m in zip(terms(d.lam), terms(d.mu)))


def _agent_data(team: tm.Team, data: tm.TeamData, XL, UL, XA, lam: Duals, mu: Duals) -> AgentData:
    """Every agent's subproblem data (leading axis b; the env and others shared)."""
    b = data.cable_length.shape[0]
    bcast = lambda a: jnp.broadcast_to(a, (b,) + a.shape)
    return AgentData(
        data.agents,
        jnp.arange(b),
        data.cable_length,
        bcast(XL),
        bcast(UL),
        bcast(XA[:, :, : team.dim]),
        jax.tree.map(bcast, data.env),
        agent_duals(lam),
        agent_duals(mu),
    )


AGENT_AXIS = "agents"


def solve_agents(
    team,
    data,
    XL,
    UL,
    XA,
    lam,
    mu,
    UA,
    settings,
    cap,
    inner_max_iterations,
    mesh=None,
    problem=None,
    extra=(),
    declined_step=False,
):
    """All agent subproblems as one vmapped iLQR call (XA: the agents' previous trajectories,
    seen by the separation constraints). -> ilqr.Solution with a leading b.

    problem, extra: None and () (`AgentSubproblem` on `AgentData`), or a variant of it whose
    data is (AgentData, *extra), every leaf of extra with the leading b
    (`sensitivity.CoordinatedAgent`).

    mesh: None, or a 1-D `jax.sharding.Mesh` with axis `AGENT_AXIS` ("agents") over D devices
    (b a multiple of D): each device solves its b/D agents (`jax.shard_map`, no collective
    inside, so a device's iLQR loops stop when its own agents' do).

    declined_step: True: each converged solve takes the step it declined
    (`ilqr.take_declined_step`)."""
    problem = AgentSubproblem(team) if problem is None else problem

    def one(d, x0, U0):
        sol = ilqr.solve(problem, d, x0, U0, settings.inner, inner_max_iterations, cap)
        return ilqr.take_declined_step(problem, d, sol) if declined_step else sol

    agents = jax.vmap(one)
    if mesh is not None:
        split = jax.sharding.PartitionSpec(AGENT_AXIS)
        sharded = jax.shard_map(agents, mesh=mesh, in_specs=split, out_specs=split, check_vma=False)
        # inputs and result replicated, so that nothing around the call (the load's solve,
        # the duals, the loop's carry) is partitioned: one all-gather per call
        whole = jax.sharding.NamedSharding(mesh, jax.sharding.PartitionSpec())
        pin = lambda tree: jax.lax.with_sharding_constraint(tree, whole)
        agents = lambda *a: pin(sharded(*pin(a)))
    d = _agent_data(team, data, XL, UL, XA, lam, mu)
    return agents((d, *extra) if extra else d, data.x0_agents, UA)


def solve_load(
    team,
    data,
    XA,
    UA,
    lam,
    mu,
    UL,
    settings,
    cap,
    inner_max_iterations,
    problem=None,
    extra=(),
    declined_step=False,
):
    """The load subproblem. -> ilqr.Solution. problem, extra: None and () (`LoadSubproblem`
    on `LoadData`), or a variant whose data is (LoadData, *extra). declined_step: as in
    `solve_agents`."""
    d = LoadData(data.load, data.cable_length, XA, UA, data.env, lam, mu)
    problem = LoadSubproblem(team) if problem is None else problem
    d = (d, *extra) if extra else d
    sol = ilqr.solve(problem, d, data.x0_load, UL, settings.inner, inner_max_iterations, cap)
    return ilqr.take_declined_step(problem, d, sol) if declined_step else sol
