"""Position copies of the tension model (ADMM controls with copies appended).

In the tension model a body's dynamics depend on the other cable end's position. Solving
each body with the others' positions as fixed inputs would find a Nash point of the bodies,
not an optimum of the team: no body would account for how its motion changes the others'
dynamics. So with team.position_copies each body gets copies of the positions its dynamics
need as extra controls, w_A,i ≈ r_L (agent i) and w_L,i ≈ r_i (load), and the copies are
coupling constraints with their own multipliers: w_A,i,k − r_L,k = 0, w_L,i,k − r_i,k = 0.
At an ADMM fixed point these hold and the multipliers carry the missing cross-sensitivities.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

from jaxadmm.team import model as tm


def copy_width(team: tm.Team) -> int:
    """Copy entries appended to each agent's control (d with team.position_copies in the
    tension model, else 0)."""
    return team.dim if (team.cable_model == "tension" and team.position_copies) else 0


def extend_controls(team: tm.Team, UL, UA, XL, XA):
    """Model controls -> ADMM controls with the copies set to the current positions.
    -> UL_ext: (N-1, nuL + b·w), UA_ext: (b, N-1, nu + w)."""
    if not copy_width(team):
        return UL, UA
    d, n = team.dim, UL.shape[0]
    copies_load = jnp.transpose(XA[:, :n, :d], (1, 0, 2)).reshape(n, -1)
    copies_agents = jnp.broadcast_to(XL[None, :n, :d], (team.num_agents, n, d))
    return (jnp.concatenate([UL, copies_load], 1), jnp.concatenate([UA, copies_agents], 2))


def model_controls(team: tm.Team, UL, UA):
    """ADMM controls -> the bodies' own controls (copies dropped)."""
    return UL[..., : team.load.nu], UA[..., : team.agent.nu]


def copy_rows(team: tm.Team, i, x_agent, u_agent, x_load, u_load):
    """[w_A,i − r_L; w_L,i − r_i] of agent i at one stage knot (extended controls). -> (2w,)."""
    w = copy_width(team)
    if not w:
        return jnp.zeros((0,), x_agent.dtype)
    nuL, nu, d = team.load.nu, team.agent.nu, team.dim
    w_load = jax.lax.dynamic_slice_in_dim(u_load, nuL + i * d, d)
    return jnp.concatenate([u_agent[nu:] - x_load[:d], w_load - x_agent[:d]])
