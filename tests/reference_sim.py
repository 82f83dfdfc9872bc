"""Independent NumPy reference simulator for the jaxadmm benchmark problems.

Written only from ``shared/reference/benchmark_problems.md`` (section 1); it imports
nothing from ``jaxadmm``.  Everything is float64 and deliberately plain: it is meant to
re-simulate an exported solution (``result.npz`` + the ``model`` block of
``summary.json``) and say whether the exported states really follow from the exported
controls.

Conventions
-----------
* Quaternions are unit, scalar first, body to world.
* Quadrotor state (13): r (3), q (4), v (3, world), omega (3, body).
* Double-integrator agent / point-mass load state: [p; v] with p, v in R^d, d in {2, 3}.
  In 2-D gravity acts along the second axis.
* Controls and cable forces are held constant over a step (zero-order hold).  In the
  tension model the cable direction is the one at the step's starting knot.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping

import numpy as np

G = 9.81

__all__ = [
    "quat_mult",
    "quat_to_rot",
    "quad_dynamics",
    "double_integrator_dynamics",
    "load_dynamics",
    "step",
    "rollout",
    "gravity_vector",
    "resimulate",
    "INTEGRATORS",
    "QUAT_MODES",
]


# ----------------------------------------------------------------------------- quaternions
def quat_mult(p, q):
    """Hamilton product p ⊗ q, scalar first."""
    p = np.asarray(p, dtype=np.float64)
    q = np.asarray(q, dtype=np.float64)
    pw, pv = p[0], p[1:]
    qw, qv = q[0], q[1:]
    w = pw * qw - pv @ qv
    v = pw * qv + qw * pv + np.cross(pv, qv)
    return np.concatenate([[w], v])


def quat_to_rot(q, normalise=True):
    """Rotation matrix (body to world) of a scalar-first quaternion.

    normalise=False evaluates the unit-quaternion formula on q as it is (for a non-unit q,
    as met at intermediate Runge-Kutta stages, the result is then not a rotation).
    """
    q = np.asarray(q, dtype=np.float64)
    if normalise:
        q = q / np.linalg.norm(q)
    w, x, y, z = q
    return np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
            [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
            [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
        ]
    )


def gravity_vector(dim: int, g: float = G) -> np.ndarray:
    """Gravity in 2-D (second axis is up) or 3-D (z up)."""
    out = np.zeros(dim)
    out[-1] = -g
    return out


# ----------------------------------------------------------------------------- dynamics
QUAT_MODES = ("raw", "rotation", "normalised")


def quad_dynamics(
    x, rotor, f_ext, mass, inertia, arm, km, gravity=(0.0, 0.0, -G), quat_mode="rotation"
):
    """Continuous quadrotor dynamics xdot (13,).

    quat_mode only matters where |q| != 1 (the intermediate stages of an RK step):
      "raw" (default, the literal formulas): R(q) and q̇ = ½ q ⊗ [0; ω] with q as it is;
      "rotation": R(q/|q|), q̇ with q as it is;
      "normalised": q/|q| in both.
    """
    x = np.asarray(x, dtype=np.float64)
    u = np.asarray(rotor, dtype=np.float64)
    f_ext = np.asarray(f_ext, dtype=np.float64)
    J = np.asarray(inertia, dtype=np.float64)
    g = np.asarray(gravity, dtype=np.float64)
    q = x[3:7]
    v = x[7:10]
    w = x[10:13]
    if quat_mode not in QUAT_MODES:
        raise ValueError(f"unknown quat_mode {quat_mode!r}")
    if quat_mode == "normalised":
        q = q / np.linalg.norm(q)
    rot = quat_to_rot(q, normalise=(quat_mode != "raw"))
    F = np.array([0.0, 0.0, u.sum()])
    tau = np.array([arm * (u[1] - u[3]), arm * (u[2] - u[0]), km * (u[0] - u[1] + u[2] - u[3])])
    rdot = v
    qdot = 0.5 * quat_mult(q, np.concatenate([[0.0], w]))
    vdot = g + (rot @ F + f_ext) / mass
    wdot = (tau - np.cross(w, J * w)) / J
    return np.concatenate([rdot, qdot, vdot, wdot])


def double_integrator_dynamics(x, u, f_ext, mass, gravity):
    """p̈ = (u + f_ext)/m + g; x = [p; v]."""
    x = np.asarray(x, dtype=np.float64)
    d = x.shape[0] // 2
    a = (np.asarray(u, float) + np.asarray(f_ext, float)) / mass + np.asarray(gravity, float)
    return np.concatenate([x[d:], a])


def load_dynamics(x, f_total, mass, gravity):
    """Point-mass load: v̇ = g + f_total/m."""
    x = np.asarray(x, dtype=np.float64)
    d = x.shape[0] // 2
    a = np.asarray(gravity, float) + np.asarray(f_total, float) / mass
    return np.concatenate([x[d:], a])


# ----------------------------------------------------------------------------- integrators
def _normalise_quat(x, is_quad):
    if is_quad:
        x = x.copy()
        x[3:7] = x[3:7] / np.linalg.norm(x[3:7])
    return x


def step(f: Callable[[np.ndarray], np.ndarray], x, dt, method, is_quad=None):
    """One step of x' = f(x) (controls already bound into f, zero-order hold).

    method: "semi_implicit_euler" | "rk3" | "midpoint" | "rk4".
    is_quad: whether x is a 13-state quadrotor (quaternion renormalised after the step);
    default: inferred from len(x) == 13.
    """
    x = np.asarray(x, dtype=np.float64)
    if is_quad is None:
        is_quad = x.shape[0] == 13
    if method in ("semi_implicit_euler", "implicit_euler", "euler_semi_implicit"):
        xd = f(x)
        if is_quad:
            v_new = x[7:10] + dt * xd[7:10]
            w_new = x[10:13] + dt * xd[10:13]
            r_new = x[0:3] + dt * v_new
            q = x[3:7]
            q_new = q + dt * 0.5 * quat_mult(q, np.concatenate([[0.0], w_new]))
            xn = np.concatenate([r_new, q_new, v_new, w_new])
        else:
            d = x.shape[0] // 2
            v_new = x[d:] + dt * xd[d:]
            p_new = x[:d] + dt * v_new
            xn = np.concatenate([p_new, v_new])
    elif method == "rk3":
        k1 = dt * f(x)
        k2 = dt * f(x + k1 / 2)
        k3 = dt * f(x - k1 + 2 * k2)
        xn = x + (k1 + 4 * k2 + k3) / 6
    elif method == "midpoint":
        xm = x + dt / 2 * f(x)
        xn = x + dt * f(xm)
    elif method == "rk4":
        k1 = f(x)
        k2 = f(x + dt / 2 * k1)
        k3 = f(x + dt / 2 * k2)
        k4 = f(x + dt * k3)
        xn = x + dt / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
    else:
        raise ValueError(f"unknown integrator {method!r}")
    return _normalise_quat(xn, is_quad)


INTEGRATORS = ("semi_implicit_euler", "rk3", "midpoint", "rk4")


def rollout(f_of_xu: Callable, x0, controls, dt, method, is_quad=None):
    """Roll x_{k+1} = step(f(., u_k)) out over controls (N-1, nu); returns (N, nx)."""
    xs = [np.asarray(x0, dtype=np.float64)]
    for u in np.asarray(controls, dtype=np.float64):
        xs.append(step(lambda x, u=u: f_of_xu(x, u), xs[-1], dt, method, is_quad))
    return np.stack(xs)


# ----------------------------------------------------------------------------- resimulate
def _per_agent(value, b):
    arr = np.atleast_1d(np.asarray(value, dtype=np.float64))
    if arr.size == 1:
        return np.full(b, float(arr[0]))
    if arr.size != b:
        raise ValueError(f"expected 1 or {b} values, got {arr.size}")
    return arr


def _unit(vec):
    n = np.linalg.norm(vec)
    return vec / n


def resimulate(result: Mapping, model: Mapping, direction: str = "exported") -> dict:
    """Re-simulate every body of an exported solution from its exported controls.

    result: mapping with ``t``, ``load_states (N, 2d)``, ``load_controls``, ``agent_states
    (b, N, nx)``, ``agent_controls (b, N-1, nu)`` (the arrays of a result.npz).
    model: the ``model`` block of summary.json.  Optional keys: ``load_gravity`` (bool),
    ``load_cable_mask`` (0/1 per cable) override the ``report_compat`` defects;
    ``quat_mode`` ("raw" | "rotation" default | "normalised", see :func:`quad_dynamics`).

    Each body starts at its exported initial state.  Force model: the exported force
    vectors are applied as they are.  Tension model: the cable direction at step k is
    taken at knot k; with ``direction="exported"`` (default) from the exported states, so
    every body is re-simulated independently of the others' re-simulation; with
    ``direction="coupled"`` from the re-simulated states of all bodies (a joint
    simulation).

    Returns dict with ``load_states (N, 2d)``, ``agent_states (b, N, nx)`` (re-simulated),
    ``cable_length_error (b, N)`` = | ||r_i - r_load|| - d_i | on the EXPORTED states, and
    ``load_state_error``/``agent_state_error`` (max abs difference re-simulated vs exported)
    plus their maximum ``max_state_error``.
    """
    dim = int(model["dim"])
    agent = str(model["agent"])
    b = int(model["num_agents"])
    cable_model = str(model.get("cable_model", "force"))
    method = str(model["integrator"])
    dt = float(model["dt"])
    report_compat = bool(model.get("report_compat", False))

    XL = np.asarray(result["load_states"], dtype=np.float64)
    UL = np.asarray(result["load_controls"], dtype=np.float64)
    XA = np.asarray(result["agent_states"], dtype=np.float64)
    UA = np.asarray(result["agent_controls"], dtype=np.float64)
    N = XL.shape[0]
    if "N" in model and int(model["N"]) != N:
        raise ValueError(f"model N={model['N']} but load_states has {N} knots")

    m_agent = _per_agent(model.get("agent_mass", 1.0), b)
    m_load = float(model.get("load_mass", 1.0))
    d_cable = _per_agent(model["cable_length"], b)
    is_quad = agent == "quadrotor"
    if is_quad and dim != 3:
        raise ValueError("quadrotor agents need dim = 3")

    # report-compatibility defects (emulated; physically correct by default)
    load_gravity = True
    mask = np.ones(b)
    if report_compat:
        if is_quad:
            load_gravity = False
        elif dim == 3 and b >= 3:
            mask[2] = 0.0
    if "load_gravity" in model and model["load_gravity"] is not None:
        load_gravity = bool(model["load_gravity"])
    if "load_cable_mask" in model and model["load_cable_mask"] is not None:
        mask = np.asarray(model["load_cable_mask"], dtype=np.float64).reshape(b)

    g_vec = gravity_vector(dim)
    g_load = g_vec if load_gravity else np.zeros(dim)
    nrot = 4 if is_quad else dim

    if is_quad:
        inertia = np.asarray(model.get("inertia", (0.0023, 0.0023, 0.004)), dtype=np.float64)
        arm = float(model.get("arm_length", 0.175))
        km = float(model.get("km", 0.0245))
        quat_mode = str(model.get("quat_mode", "rotation"))

    def pos_agent(x):
        return x[:dim] if not is_quad else x[0:3]

    def agent_f(i, x, u_act, f_cable):
        if is_quad:
            return quad_dynamics(x, u_act, f_cable, m_agent[i], inertia, arm, km, g_vec, quat_mode)
        return double_integrator_dynamics(x, u_act, f_cable, m_agent[i], g_vec)

    xl = [XL[0].copy()]
    xa = [[XA[i, 0].copy()] for i in range(b)]
    for k in range(N - 1):
        # positions used for the tension directions at the step's starting knot
        if direction == "coupled":
            rl_k = xl[k][:dim]
            ra_k = [pos_agent(xa[i][k]) for i in range(b)]
        elif direction == "exported":
            rl_k = XL[k, :dim]
            ra_k = [pos_agent(XA[i, k]) for i in range(b)]
        else:
            raise ValueError("direction must be 'exported' or 'coupled'")

        # load
        if cable_model == "force":
            f_load = UL[k].reshape(b, dim)
        elif cable_model == "tension":
            f_load = np.stack([UL[k, i] * _unit(ra_k[i] - rl_k) for i in range(b)])
        else:
            raise ValueError(f"unknown cable model {cable_model!r}")
        f_tot = (mask[:, None] * f_load).sum(axis=0)
        xl.append(step(lambda x: load_dynamics(x, f_tot, m_load, g_load), xl[k], dt, method, False))

        # agents
        for i in range(b):
            u = UA[i, k]
            u_act = u[:nrot]
            if cable_model == "force":
                f_c = u[nrot : nrot + dim]
            else:
                f_c = u[nrot] * _unit(rl_k - ra_k[i])
            xa[i].append(step(lambda x: agent_f(i, x, u_act, f_c), xa[i][k], dt, method, is_quad))

    load_sim = np.stack(xl)
    agent_sim = np.stack([np.stack(xs) for xs in xa])
    rl = XL[:, :dim]
    cle = np.stack(
        [np.abs(np.linalg.norm(XA[i, :, :dim] - rl, axis=1) - d_cable[i]) for i in range(b)]
    )
    load_err = float(np.max(np.abs(load_sim - XL)))
    agent_err = float(np.max(np.abs(agent_sim - XA)))
    return {
        "load_states": load_sim,
        "agent_states": agent_sim,
        "cable_length_error": cle,
        "load_state_error": load_err,
        "agent_state_error": agent_err,
        "max_state_error": max(load_err, agent_err),
    }
