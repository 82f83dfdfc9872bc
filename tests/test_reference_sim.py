"""Checks of the independent reference simulator against analytic facts."""

import numpy as np
import pytest
from reference_sim import (
    INTEGRATORS,
    G,
    double_integrator_dynamics,
    load_dynamics,
    quad_dynamics,
    quat_mult,
    quat_to_rot,
    resimulate,
    rollout,
    step,
)

J = np.array([0.0023, 0.0023, 0.004])
ARM, KM, M = 0.175, 0.0245, 0.5


def quad_f(x, u, f_ext=np.zeros(3), mass=M):
    return quad_dynamics(x, u, f_ext, mass, J, ARM, KM)


def hover_state(r=(1.0, -2.0, 3.0)):
    return np.concatenate([r, [1.0, 0, 0, 0], np.zeros(6)])


def test_quaternion_algebra():
    rng = np.random.default_rng(0)
    q = rng.normal(size=4)
    q /= np.linalg.norm(q)
    v = rng.normal(size=3)
    conj = q * np.array([1, -1, -1, -1])
    rotated = quat_mult(quat_mult(q, np.concatenate([[0], v])), conj)[1:]
    np.testing.assert_allclose(quat_to_rot(q) @ v, rotated, atol=1e-13)
    R = quat_to_rot(q)
    np.testing.assert_allclose(R @ R.T, np.eye(3), atol=1e-13)
    assert np.isclose(np.linalg.det(R), 1.0)
    # z-rotation by 90 deg maps x to y
    qz = np.array([np.cos(np.pi / 4), 0, 0, np.sin(np.pi / 4)])
    np.testing.assert_allclose(quat_to_rot(qz) @ [1, 0, 0], [0, 1, 0], atol=1e-14)


def test_torque_map_signs():
    x = hover_state()
    base = np.full(4, 1.0)
    # u2 > u4: positive roll torque L(u2-u4)
    xd = quad_f(x, base + np.array([0, 0.1, 0, 0]))
    assert np.isclose(xd[10], ARM * 0.1 / J[0])
    xd = quad_f(x, base + np.array([0, 0, 0.1, 0]))
    assert np.isclose(xd[11], ARM * 0.1 / J[1])
    assert np.isclose(xd[12], KM * 0.1 / J[2])


@pytest.mark.parametrize("method", INTEGRATORS)
def test_hover_equilibrium_stays_put(method):
    x0 = hover_state()
    u = np.full(4, M * G / 4)
    xs = rollout(quad_f, x0, np.tile(u, (20, 1)), 0.1, method)
    np.testing.assert_allclose(xs, np.tile(x0, (21, 1)), atol=1e-12)
    # hover with a cable pulling down: thrust balances weight + pull
    f = np.array([0.0, 0.0, -3.0])
    u = np.full(4, (M * G + 3.0) / 4)
    xs = rollout(lambda x, u: quad_f(x, u, f), x0, np.tile(u, (20, 1)), 0.1, method)
    np.testing.assert_allclose(xs, np.tile(x0, (21, 1)), atol=1e-12)


@pytest.mark.parametrize("method", ["rk3", "midpoint", "rk4"])
def test_free_fall_exact_for_higher_order(method):
    # constant acceleration: any method of order >= 2 is exact
    dt, n = 0.1, 15
    x0 = hover_state((0.0, 0.0, 10.0))
    xs = rollout(quad_f, x0, np.zeros((n, 4)), dt, method)
    t = dt * np.arange(n + 1)
    np.testing.assert_allclose(xs[:, 2], 10.0 - 0.5 * G * t**2, atol=1e-12)
    np.testing.assert_allclose(xs[:, 9], -G * t, atol=1e-12)
    x0 = np.array([0.0, 0.0, 0.0, 1.0, 2.0, 0.0])
    xs = rollout(
        lambda x, u: load_dynamics(x, u, 1.0, [0, 0, -G]), x0, np.zeros((n, 3)), dt, method
    )
    np.testing.assert_allclose(xs[:, 2], -0.5 * G * t**2, atol=1e-12)
    np.testing.assert_allclose(xs[:, 1], 2.0 * t, atol=1e-12)
    np.testing.assert_allclose(xs[:, 0], t, atol=1e-12)


def test_free_fall_semi_implicit_euler():
    # v_k = -g k dt,  p_k = -g dt^2 k(k+1)/2
    dt, n = 0.1, 10
    k = np.arange(n + 1)
    x0 = np.array([0.0, 0.0, 0.0, 0.0])  # 2-D, gravity on the second axis
    xs = rollout(
        lambda x, u: load_dynamics(x, u, 1.0, [0, -G]),
        x0,
        np.zeros((n, 2)),
        dt,
        "semi_implicit_euler",
    )
    np.testing.assert_allclose(xs[:, 3], -G * dt * k, atol=1e-12)
    np.testing.assert_allclose(xs[:, 1], -G * dt**2 * k * (k + 1) / 2, atol=1e-12)
    np.testing.assert_allclose(xs[:, [0, 2]], 0.0)
    xq = rollout(quad_f, hover_state((0, 0, 0)), np.zeros((n, 4)), dt, "semi_implicit_euler")
    np.testing.assert_allclose(xq[:, 2], -G * dt**2 * k * (k + 1) / 2, atol=1e-12)


def test_semi_implicit_euler_quaternion_uses_new_rate():
    # from rest, a roll torque: omega+ = dt*wdot; q+ = q + dt/2 q⊗[0; omega+] (normalised)
    dt = 0.05
    u = np.full(4, M * G / 4) + np.array([0, 0.2, 0, 0])
    x1 = step(lambda x: quad_f(x, u), hover_state(), dt, "semi_implicit_euler")
    w1 = dt * np.array([ARM * 0.2 / J[0], 0.0, -KM * 0.2 / J[2]])  # roll and yaw torque
    q = np.concatenate([[1.0], dt * w1 / 2])
    np.testing.assert_allclose(x1[3:7], q / np.linalg.norm(q), atol=1e-14)
    np.testing.assert_allclose(x1[10:13], w1, atol=1e-14)


@pytest.mark.parametrize("axis", [0, 2])
def test_constant_rotation_rate(axis):
    # rotation about a principal axis with zero torque: omega constant, angle = w T
    w0, T, n = 1.3, 2.0, 400
    x0 = hover_state()
    x0[10 + axis] = w0
    u = np.full(4, M * G / 4)  # zero torque, thrust along body z
    # gravity off and no thrust so the translational part does not matter
    f = lambda x, u: quad_dynamics(x, np.zeros(4), np.zeros(3), M, J, ARM, KM, (0, 0, 0))
    xs = rollout(f, x0, np.tile(u, (n, 1)), T / n, "rk4")
    ang = w0 * T
    q_exp = np.zeros(4)
    q_exp[0] = np.cos(ang / 2)
    q_exp[1 + axis] = np.sin(ang / 2)
    np.testing.assert_allclose(xs[-1, 3:7], q_exp, atol=1e-10)
    np.testing.assert_allclose(xs[-1, 10 + axis], w0, atol=1e-12)


def _random_quad_problem(seed=1):
    rng = np.random.default_rng(seed)
    x = hover_state(rng.normal(size=3))
    q = rng.normal(size=4)
    x[3:7] = q / np.linalg.norm(q)
    x[7:10] = rng.normal(size=3)
    x[10:13] = rng.normal(size=3)
    u = M * G / 4 + 0.3 * rng.normal(size=4)
    f_ext = rng.normal(size=3)
    return x, u, f_ext


def test_rk4_matches_fine_solution_and_orders():
    x, u, f_ext = _random_quad_problem()
    f = lambda z: quad_dynamics(z, u, f_ext, M, J, ARM, KM)

    def fine(dt, n=200):
        z = x.copy()
        for _ in range(n):
            z = step(f, z, dt / n, "rk4")
        return z

    # rk4 against a fine-step rk4 solution (200 substeps: its own error far below the tested ones)
    # omega x J omega / J is fast for this small inertia: error ~2e-4 at dt = 0.1
    assert np.max(np.abs(step(f, x, 0.1, "rk4") - fine(0.1))) < 1e-3
    # over a horizon of 20 steps of 0.02 s the global error is small
    z = x.copy()
    for _ in range(20):
        z = step(f, z, 0.02, "rk4")
    assert np.max(np.abs(z - fine(0.4, 400))) < 1e-5
    # local error O(dt^(p+1)): halving dt divides it by about 2^(p+1)
    ref1, ref2 = fine(0.02), fine(0.01)
    for method, p in {"rk4": 4, "rk3": 3, "midpoint": 2}.items():
        e1 = np.linalg.norm(step(f, x, 0.02, method) - ref1)
        e2 = np.linalg.norm(step(f, x, 0.01, method) - ref2)
        ratio = e1 / e2
        assert 2 ** (p + 1) * 0.7 < ratio < 2 ** (p + 1) * 1.4, (method, ratio)


@pytest.mark.parametrize("method", ["rk3", "midpoint", "rk4"])
def test_double_integrator_energy_under_constant_force(method):
    # work-energy theorem: 1/2 m |v|^2 change = (F + m g)·Δp (exact for constant force)
    m, F = 2.0, np.array([1.5, -0.5, 30.0])
    g = np.array([0, 0, -G])
    x0 = np.array([0.0, 1.0, 2.0, 0.3, -0.2, 0.1])
    f_cable = np.array([0.2, 0.1, -0.4])
    xs = rollout(
        lambda x, u: double_integrator_dynamics(x, u, f_cable, m, g),
        x0,
        np.tile(F, (12, 1)),
        0.1,
        method,
    )
    ke = 0.5 * m * np.sum(xs[:, 3:] ** 2, axis=1)
    work = (F + f_cable + m * g) @ (xs[:, :3] - x0[:3]).T
    np.testing.assert_allclose(ke - ke[0], work, atol=1e-10)


# ------------------------------------------------------------------ exports it did not make
# The positive checks of ``resimulate`` below feed it trajectories that reference_sim did not
# produce: closed-form solutions (a static equilibrium of a tilted team, piecewise-constant
# accelerations) and a second simulator written separately here from the same equations
# (scipy's Rotation for R(q), Butcher tableaux for the Runge-Kutta methods).  If the reference
# simulator's physics or integrators were wrong, these tests would fail.

E3 = np.array([0.0, 0.0, 1.0])
TABLEAUX = {  # (A, b) of the explicit methods (Kutta's third order for rk3)
    "midpoint": ([[0, 0], [0.5, 0]], [0, 1]),
    "rk3": ([[0, 0, 0], [0.5, 0, 0], [-1, 2, 0]], [1 / 6, 2 / 3, 1 / 6]),
    "rk4": (
        [[0, 0, 0, 0], [0.5, 0, 0, 0], [0, 0.5, 0, 0], [0, 0, 1, 0]],
        [1 / 6, 1 / 3, 1 / 3, 1 / 6],
    ),
}


def _rotation(q):
    """Body-to-world rotation of a scalar-first quaternion (scipy normalises; it is scalar last)."""
    from scipy.spatial.transform import Rotation

    return Rotation.from_quat([q[1], q[2], q[3], q[0]]).as_matrix()


def _half_omega(w):
    """Matrix M with M q = ½ q ⊗ (0, w) for a scalar-first q."""
    wx, wy, wz = w
    return 0.5 * np.array(
        [[0, -wx, -wy, -wz], [wx, 0, wz, -wy], [wy, -wz, 0, wx], [wz, wy, -wx, 0]], dtype=float
    )


def _quad_field(u, f_ext, mass, g):
    """ẋ of the 13-state quadrotor with rotor forces u (1..4) and an external force."""
    Jm = np.diag(J)
    u1, u2, u3, u4 = u
    tau = np.array([ARM * (u2 - u4), ARM * (u3 - u1), KM * (u1 - u2 + u3 - u4)])
    thrust = np.array([0.0, 0.0, u1 + u2 + u3 + u4])

    def f(x):
        q, v, w = x[3:7], x[7:10], x[10:13]
        acc = g + (_rotation(q) @ thrust + f_ext) / mass
        wdot = np.linalg.solve(Jm, tau - np.cross(w, Jm @ w))
        return np.concatenate([v, _half_omega(w) @ q, acc, wdot])

    return f


def _point_field(force, mass, g):
    d = len(g)
    return lambda x: np.concatenate([x[d:], np.asarray(force) / mass + g])


def _independent_step(f, x, dt, method, quad):
    if method == "semi_implicit_euler":
        xd = f(x)
        if quad:
            v1, w1 = x[7:10] + dt * xd[7:10], x[10:13] + dt * xd[10:13]
            q1 = x[3:7] + dt * _half_omega(w1) @ x[3:7]
            xn = np.concatenate([x[0:3] + dt * v1, q1, v1, w1])
        else:
            d = len(x) // 2
            v1 = x[d:] + dt * xd[d:]
            xn = np.concatenate([x[:d] + dt * v1, v1])
    else:
        A, b = TABLEAUX[method]
        ks = []
        for i in range(len(b)):
            ks.append(f(x + dt * sum((A[i][j] * ks[j] for j in range(i)), np.zeros_like(x))))
        xn = x + dt * sum(bi * k for bi, k in zip(b, ks))
    if quad:
        xn[3:7] /= np.linalg.norm(xn[3:7])
    return xn


def _model(agent, cable_model, method, dim, b, N, dt, m_a, m_l, d, compat):
    return dict(
        dim=dim,
        agent=agent,
        num_agents=b,
        cable_model=cable_model,
        integrator=method,
        dt=dt,
        N=N,
        agent_mass=m_a,
        load_mass=m_l,
        cable_length=[d] * b,
        inertia=list(J),
        arm_length=ARM,
        km=KM,
        report_compat=compat,
    )


def _formation(dim, b, phi):
    """Unit cable directions e_i (load to agent) at elevation phi, azimuths evenly spread."""
    if dim == 2:
        return np.array([[np.cos(a), np.sin(a)] for a in np.linspace(phi, np.pi - phi, b)])
    th = 2 * np.pi * np.arange(b) / b
    return np.stack(
        [np.cos(phi) * np.cos(th), np.cos(phi) * np.sin(th), np.full(b, np.sin(phi))], 1
    )


def _independent_export(agent, cable_model, method, compat=False, dim=3, seed=0):
    """A small coupled system simulated by the separately written simulator above."""
    rng = np.random.default_rng(seed)
    quad = agent == "quadrotor"
    b = 3 if dim == 3 else 2
    N, dt, d = 8, 0.2, np.sqrt(8 / 3)
    m_a, m_l = (0.5 if quad else 1.0), 1.0
    model = _model(agent, cable_model, method, dim, b, N, dt, m_a, m_l, d, compat)
    g = np.zeros(dim)
    g[-1] = -G
    nrot = 4 if quad else dim
    ncab = dim if cable_model == "force" else 1
    nx = 13 if quad else 2 * dim
    XL = np.zeros((N, 2 * dim))
    XA = np.zeros((b, N, nx))
    XA[:, 0, :dim] = d * _formation(dim, b, np.arcsin(np.sqrt(2 / 3)))
    if quad:
        XA[:, 0, 3] = 1.0
    UL = np.zeros((N - 1, b * dim if cable_model == "force" else b))
    UA = np.zeros((b, N - 1, nrot + ncab))
    # report_compat: the 3-D double-integrator load ignores cable 3, the quadrotors' load has
    # no gravity (physically correct otherwise)
    mask = np.array([1.0, 1.0, 0.0]) if (compat and not quad and dim == 3) else np.ones(b)
    g_load = np.zeros(dim) if (compat and quad) else g
    for k in range(N - 1):
        f_total = np.zeros(dim)
        for i in range(b):
            e = XA[i, k, :dim] - XL[k, :dim]
            e /= np.linalg.norm(e)
            gam = 4.0 + rng.normal()
            if cable_model == "force":
                f_load = gam * e + 0.1 * rng.normal(size=dim)
                UL[k, i * dim : (i + 1) * dim] = f_load
                f_agent = -f_load
                UA[i, k, nrot:] = f_agent
            else:
                UL[k, i] = UA[i, k, nrot] = gam
                f_load, f_agent = gam * e, -gam * e
            f_total += mask[i] * f_load
            if quad:
                u = m_a * G / 4 + 1.0 + 0.1 * rng.normal(size=4)
                f = _quad_field(u, f_agent, m_a, g)
            else:
                u = rng.normal(size=dim) + 10.0
                f = _point_field(u + f_agent, m_a, g)
            UA[i, k, :nrot] = u
            XA[i, k + 1] = _independent_step(f, XA[i, k], dt, method, quad)
        XL[k + 1] = _independent_step(_point_field(f_total, m_l, g_load), XL[k], dt, method, False)
    res = dict(
        t=dt * np.arange(N), load_states=XL, load_controls=UL, agent_states=XA, agent_controls=UA
    )
    return res, model


def _quat_axis_angle(axis, angle):
    axis = np.asarray(axis, float) / np.linalg.norm(axis)
    return np.concatenate([[np.cos(angle / 2)], np.sin(angle / 2) * axis])


def _static_team(agent, cable_model, method, yaw=(0.3, -1.1, 2.0)):
    """Closed form: a load hanging at rest under three hovering agents, no integration.

    Load: Σ γ e_i + m_L g = 0 with e_i the unit cable directions, so γ = m_L G / (3 sin φ).
    Quadrotor i: thrust T R(q) e3 = m_a G e3 + γ e_i (tilted along the cable), equal rotor
    forces T/4 (no torque), ω = 0, and any yaw about the body z axis.  Double integrator:
    u = m_a G e3 + γ e_i.  Every state stays where it is, for every integrator.
    """
    quad = agent == "quadrotor"
    b, N, dt, d, phi = 3, 6, 0.1, 1.2, np.deg2rad(50.0)
    m_a, m_l = (0.5 if quad else 0.8), 1.3
    model = _model(agent, cable_model, method, 3, b, N, dt, m_a, m_l, d, False)
    r_load = np.array([0.3, -0.2, 1.0])
    e = _formation(3, b, phi)
    gam = m_l * G / (3 * np.sin(phi))
    XL = np.tile(np.concatenate([r_load, np.zeros(3)]), (N, 1))
    xa, ua = [], []
    for i in range(b):
        need = m_a * G * E3 + gam * e[i]  # what the rotors (or u) must supply
        if quad:
            tilt = np.arccos(need[2] / np.linalg.norm(need))
            q = quat_mult(_quat_axis_angle(np.cross(E3, need), tilt), _quat_axis_angle(E3, yaw[i]))
            x = np.concatenate([r_load + d * e[i], q, np.zeros(6)])
            u = np.full(4, np.linalg.norm(need) / 4)
        else:
            x = np.concatenate([r_load + d * e[i], np.zeros(3)])
            u = need
        cab = -gam * e[i] if cable_model == "force" else [gam]
        xa.append(np.tile(x, (N, 1)))
        ua.append(np.tile(np.concatenate([u, cab]), (N - 1, 1)))
    if cable_model == "force":
        UL = np.tile((gam * e).reshape(-1), (N - 1, 1))
    else:
        UL = np.full((N - 1, b), gam)
    res = dict(
        t=dt * np.arange(N),
        load_states=XL,
        load_controls=UL,
        agent_states=np.stack(xa),
        agent_controls=np.stack(ua),
    )
    return res, model


@pytest.mark.parametrize("method", INTEGRATORS)
@pytest.mark.parametrize("cable_model", ["force", "tension"])
@pytest.mark.parametrize("agent", ["quadrotor", "double_integrator"])
def test_resimulate_static_team_equilibrium(agent, cable_model, method):
    res, model = _static_team(agent, cable_model, method)
    out = resimulate(res, model)
    assert out["max_state_error"] < 1e-12
    assert out["cable_length_error"].max() < 1e-12
    if cable_model == "tension":
        assert resimulate(res, model, direction="coupled")["max_state_error"] < 1e-12
    # a heavier load no longer hangs still; with the quadrotors, a mirrored tilt (q -> q*)
    # points the thrust the wrong way
    assert resimulate(res, dict(model, load_mass=1.5))["load_state_error"] > 1e-3
    if agent == "quadrotor":
        bad = dict(res, agent_states=res["agent_states"].copy())
        bad["agent_states"][:, :, 4:7] *= -1
        assert resimulate(bad, model)["agent_state_error"] > 1e-3


@pytest.mark.parametrize("method", INTEGRATORS)
@pytest.mark.parametrize("dim", [2, 3])
def test_resimulate_piecewise_constant_acceleration(method, dim):
    # double integrators + load, force model, random controls: each step has a constant
    # acceleration a, so p+ = p + dt v + dt²/2 a (any order >= 2) or p + dt (v + dt a)
    # (semi-implicit Euler), v+ = v + dt a: the exact discrete solution in closed form
    rng = np.random.default_rng(7)
    b = 3 if dim == 3 else 2
    N, dt, m_a, m_l = 10, 0.15, 0.7, 1.9
    model = _model("double_integrator", "force", method, dim, b, N, dt, m_a, m_l, 1.0, False)
    g = np.zeros(dim)
    g[-1] = -G
    c = 1.0 if method == "semi_implicit_euler" else 0.5

    def advance(x, a):
        p, v = x[:dim], x[dim:]
        return np.concatenate([p + dt * v + c * dt**2 * a, v + dt * a])

    UL = rng.normal(size=(N - 1, b * dim))
    UA = rng.normal(size=(b, N - 1, 2 * dim))
    XL = np.zeros((N, 2 * dim))
    XA = np.zeros((b, N, 2 * dim))
    XL[0] = rng.normal(size=2 * dim)
    XA[:, 0] = rng.normal(size=(b, 2 * dim))
    for k in range(N - 1):
        XL[k + 1] = advance(XL[k], UL[k].reshape(b, dim).sum(0) / m_l + g)
        for i in range(b):
            XA[i, k + 1] = advance(XA[i, k], (UA[i, k, :dim] + UA[i, k, dim:]) / m_a + g)
    res = dict(
        t=dt * np.arange(N), load_states=XL, load_controls=UL, agent_states=XA, agent_controls=UA
    )
    assert resimulate(res, model)["max_state_error"] < 1e-12
    # gravity along the wrong axis is noticed
    if dim == 3:
        swapped = dict(res, load_states=XL[:, [0, 2, 1, 3, 5, 4]])
        assert resimulate(swapped, model)["load_state_error"] > 1e-2


@pytest.mark.parametrize("method", INTEGRATORS)
@pytest.mark.parametrize("agent", ["quadrotor", "double_integrator"])
@pytest.mark.parametrize("cable_model", ["force", "tension"])
@pytest.mark.parametrize("compat", [False, True])
def test_resimulate_reproduces_independent_export(agent, cable_model, compat, method):
    res, model = _independent_export(agent, cable_model, method, compat)
    out = resimulate(res, model)
    assert out["max_state_error"] < 1e-10
    assert out["cable_length_error"].shape == (3, model["N"])
    assert np.all(out["cable_length_error"][:, 0] < 1e-4)
    if cable_model == "tension":
        out2 = resimulate(res, model, direction="coupled")
        assert out2["max_state_error"] < 1e-10
    # the wrong physics is detected
    wrong = dict(model, report_compat=not compat)
    assert resimulate(res, wrong)["load_state_error"] > 1e-3
    # a perturbed control is detected
    bad = dict(res)
    bad["agent_controls"] = res["agent_controls"].copy()
    bad["agent_controls"][1, 2, 0] += 0.5
    assert resimulate(bad, model)["agent_state_error"] > 1e-4


@pytest.mark.parametrize("method", INTEGRATORS)
@pytest.mark.parametrize("cable_model", ["force", "tension"])
def test_resimulate_reproduces_independent_export_2d(cable_model, method):
    res, model = _independent_export("double_integrator", cable_model, method, dim=2)
    assert resimulate(res, model)["max_state_error"] < 1e-10
    # gravity on the second axis: the same export read with another integrator family fails
    other = "rk4" if method == "semi_implicit_euler" else "semi_implicit_euler"
    assert resimulate(res, dict(model, integrator=other))["max_state_error"] > 1e-3


def test_resimulate_explicit_flags_override_compat():
    res, model = _independent_export("double_integrator", "force", "rk4", compat=True)
    flagged = dict(model, report_compat=False, load_cable_mask=[1, 1, 0], load_gravity=True)
    assert resimulate(res, flagged)["max_state_error"] < 1e-10


def test_quat_modes_agree_on_unit_quaternions_only():
    x, u, f_ext = _random_quad_problem(3)
    outs = [
        quad_dynamics(x, u, f_ext, M, J, ARM, KM, quat_mode=m)
        for m in ("raw", "rotation", "normalised")
    ]
    np.testing.assert_allclose(outs[0], outs[1], atol=1e-13)
    np.testing.assert_allclose(outs[0], outs[2], atol=1e-13)
    x2 = x.copy()
    x2[3:7] *= 1.1  # non-unit, as at an intermediate RK stage
    raw = quad_dynamics(x2, u, f_ext, M, J, ARM, KM, quat_mode="raw")
    rot = quad_dynamics(x2, u, f_ext, M, J, ARM, KM, quat_mode="rotation")
    nrm = quad_dynamics(x2, u, f_ext, M, J, ARM, KM, quat_mode="normalised")
    np.testing.assert_allclose(rot[7:10], outs[0][7:10], atol=1e-12)  # R of q/|q|
    np.testing.assert_allclose(rot[3:7], 1.1 * outs[0][3:7], atol=1e-12)  # raw q̇
    np.testing.assert_allclose(nrm[3:7], outs[0][3:7], atol=1e-12)
    assert np.max(np.abs(raw[7:10] - rot[7:10])) > 1e-2
