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
    if lim["taut_cables"] and p["cable_model"] == "tension":
        items["tension"] = max(float(np.max(-UL)), float(np.max(-UA[..., n_act])), 0.0)
    if p["load_terminal_goal"] or p["terminal_goal"]:
        goal = np.asarray(solution.config_goal())
        items["load_goal"] = float(np.max(np.abs(XL[-1, :d] - goal)))
    worst = max(items.values(), default=0.0)
    return {"ok": bool(worst <= tolerance), "worst": worst, "items": items}
