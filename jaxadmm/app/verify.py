"""Checks of an exported solution against its config's local constraints, in plain NumPy
(written apart from the solver's `environment.py`): thrust bounds, floor and ceiling, cylinder
clearance with inflation, agent separation, taut cables, the load's goal.

`check_limits(solution)` -> {"ok": bool, "worst": largest violation (m or N), "items": {name:
violation}} with every violation ≥ 0 (0 = satisfied) and "ok" when all are ≤ tolerance.
"""

from __future__ import annotations

import numpy as np

from jaxadmm.app.config import body_models


def _clearance(ob, radius):
    return ob["inflation_scale"] * radius + ob["inflation_margin"]


def _cylinder_violation(P, rows, clearance, axes):
    """max over knots and cylinders of (ρ + c − distance of P[..., axes] to the axis)."""
    if not rows:
        return 0.0
    worst = 0.0
    for a, b, rho in rows:
        dist = np.hypot(P[..., axes[0]] - a, P[..., axes[1]] - b)
        worst = max(worst, float(np.max(rho + clearance - dist)))
    return max(worst, 0.0)


def check_limits(solution, tolerance: float = 1e-3) -> dict:
    """Violations of every configured local constraint on the solution's arrays (knots 1..N-1;
    the initial knot is given). See the module docstring."""
    c = solution.config
    lim, ob, p = c.limits, c.obstacles, c.problem
    XL, UL = solution.load_states, solution.load_controls
    XA, UA = solution.agent_states, solution.agent_controls
    d = p["dim"]
    PL, PA = XL[1:, :d], XA[:, 1:, :d]
    n_act = body_models(p)["agent"].n_act
    items = {}
    if lim["thrust_max"] is not None:
        items["thrust_max"] = max(float(np.max(UA[..., :n_act] - lim["thrust_max"])), 0.0)
    if lim["thrust_min"] is not None:
        items["thrust_min"] = max(float(np.max(lim["thrust_min"] - UA[..., :n_act])), 0.0)
    z = np.concatenate([PL[:, -1], PA[..., -1].ravel()])
    if lim["floor"] is not None:
        items["floor"] = max(float(np.max(lim["floor"] - z)), 0.0)
    if lim["ceiling"] is not None:
        items["ceiling"] = max(float(np.max(z - lim["ceiling"])), 0.0)
    if d == 3:
        ca, cl = _clearance(ob, c.agent["radius"]), _clearance(ob, c.load["radius"])
        for key, axes in (("vertical", (0, 1)), ("horizontal", (0, 2))):
            rows = ob[key] or []
            items[f"{key}_cylinders"] = max(
                _cylinder_violation(PA, rows, ca, axes), _cylinder_violation(PL, rows, cl, axes)
            )
    if lim["separation"] is not None and XA.shape[0] > 1:
        b = XA.shape[0]
        worst = 0.0
        for i in range(b):
            for j in range(i + 1, b):
                gap = np.hypot(*(PA[i, :, :2] - PA[j, :, :2]).T)
                worst = max(worst, float(np.max(lim["separation"] - gap)))
        items["separation"] = worst
    if c.taut_cables:
        from jaxadmm.app.results import model_summary  # summary.json's "model" block

        # the pulls at both ends (cable_forces; tensions in the tension model)
        pull, _, on_load = cable_forces(
            {"load_states": XL, "load_controls": UL, "agent_states": XA, "agent_controls": UA},
            model_summary(c),
        )
        ends = np.concatenate([pull[0].ravel(), pull[1][on_load].ravel()])
        items["tension"] = max(float(np.max(lim["tension_min"] - ends)), 0.0)
    if p["load_terminal_goal"] or p["terminal_goal"]:
        goal = np.asarray(solution.config_goal())
        items["load_goal"] = float(np.max(np.abs(XL[-1, :d] - goal)))
    worst = max(items.values(), default=0.0)
    return {"ok": bool(worst <= tolerance), "worst": worst, "items": items}


def cable_forces(arrays: dict, model: dict):
    """Each cable's pull along itself and its off-axis force at every stage knot, on both
    ends, from the result arrays alone.

    A cable (or a massless rod between ball joints) pulls along itself only: the force of cable
    i on the load is γ_i e_i with γ_i ≥ 0 and e_i the unit vector from the load to agent i, and
    on agent i it is −γ_i e_i. arrays: load_states (N, 2d), load_controls (N-1, nuL),
    agent_states (b, N, nx), agent_controls (b, N-1, nu) (result.npz); model: summary.json's
    "model" block (dim, agent, cable_model, load_cable_mask). With e_i,k from the positions
    at knot k, each end's force f (force model: the load's columns of cable i, the agent's
    cable input) splits into the pull p = f·(±e) and the off-axis part q = ‖f − (f·e)e‖; in
    the tension model the pulls are the tensions and q = 0.

    -> pull (2, b, N-1) and off (2, b, N-1), index 0 the agents' ends, 1 the load's; on_load:
    (b,) whether cable i acts on the load (`load_cable_mask`).
    """
    d = model["dim"]
    XL, UL = np.asarray(arrays["load_states"]), np.asarray(arrays["load_controls"])
    XA, UA = np.asarray(arrays["agent_states"]), np.asarray(arrays["agent_controls"])
    b, n = XA.shape[0], UL.shape[0]
    n_act = body_models(dict(model, num_agents=b))["agent"].n_act  # rotors or forces first
    on_load = np.asarray(model.get("load_cable_mask", [1.0] * b)) != 0
    if model["cable_model"] == "tension":
        pull = np.stack([UA[:, :, n_act], UL.T])
        return pull, np.zeros_like(pull), on_load
    delta = XA[:, :n, :d] - XL[None, :n, :d]  # (b, n, d) load -> agent
    e = delta / np.maximum(np.linalg.norm(delta, axis=-1, keepdims=True), 1e-12)
    forces = np.stack([UA[:, :, n_act : n_act + d], UL.reshape(n, b, d).transpose(1, 0, 2)])
    direction = np.stack([-e, e])  # an agent is pulled toward the load, the load toward it
    pull = np.sum(forces * direction, axis=-1)
    off = np.linalg.norm(forces - pull[..., None] * direction, axis=-1)
    return pull, off, on_load


def cable_tensions(arrays: dict, model: dict) -> np.ndarray:
    """The pull along each cable at its load end (its agent end for a cable that does not
    act on the load) per stage knot: (b, N-1) newtons (negative: a push). See
    `cable_forces`."""
    pull, _, on_load = cable_forces(arrays, model)
    return np.where(on_load[:, None], pull[1], pull[0])


def check_cables(arrays: dict, model: dict, tolerance: float = 1e-3) -> dict:
    """Whether an exported plan's cable forces can be flown (`cable_forces`; the load's end of
    a cable masked off the load is skipped), at every stage knot and cable:

    - it pulls: p ≥ −tolerance at both ends;
    - along itself: q ≤ tolerance·max(|p|, 1 N) (relative to the pull, or in newtons when the
      cable is slack, where a ratio would only measure rounding);
    - with one tension: the two ends' pulls agree, |p_agent − p_load| ≤ tolerance·max(|p|, 1 N)
      (Newton's third law along the cable).

    -> {"min_tension_n": least pull (negative: a push), "max_off_axis_ratio": largest
    q / max(|p|, 1e-9), "max_off_axis_n": largest q, "max_end_mismatch_n": largest
    |p_agent − p_load|, "realizable": all three hold, "tolerance": tolerance, "relaxed":
    whether the plan was made under R19's relaxation (model cable_direction "free", force
    model), whatever its numbers show}.
    """
    pull, off, on_load = cable_forces(arrays, model)
    judged = np.broadcast_to(np.stack([np.ones_like(on_load), on_load])[:, :, None], pull.shape)
    p, q = pull[judged], off[judged]  # the ends judged, flattened
    scale = np.maximum(np.abs(pull), 1.0)
    mismatch = np.where(on_load[:, None], np.abs(pull[0] - pull[1]), 0.0)
    least = float(np.min(p))
    realizable = (
        least >= -tolerance
        and bool(np.all(q <= tolerance * scale[judged]))
        and bool(np.all(mismatch <= tolerance * np.max(scale, axis=0)))
    )
    return {
        "min_tension_n": least,
        "max_off_axis_ratio": float(np.max(q / np.maximum(np.abs(p), 1e-9))),
        "max_off_axis_n": float(np.max(q)),
        "max_end_mismatch_n": float(np.max(mismatch, initial=0.0)),
        "realizable": bool(realizable),
        "tolerance": tolerance,
        "relaxed": model["cable_model"] == "force" and model.get("cable_direction") == "free",
    }
