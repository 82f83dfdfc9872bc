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


def _make_result(agent, cable_model, method, compat=False, seed=0):
    """Simulate a small coupled system forward and export it in result.npz format."""
    rng = np.random.default_rng(seed)
    dim = 3
    b, N, dt = 3, 8, 0.2
    d = np.sqrt(8 / 3)
    m_a, m_l = (0.5 if agent == "quadrotor" else 1.0), 1.0
    model = dict(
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
    g = np.array([0, 0, -G])
    nrot = 4 if agent == "quadrotor" else dim
    ncab = dim if cable_model == "force" else 1
    XL = np.zeros((N, 2 * dim))
    nx = 13 if agent == "quadrotor" else 2 * dim
    XA = np.zeros((b, N, nx))
    for i in range(b):
        th = 2 * np.pi * i / b
        XA[i, 0, :3] = [0.9428 * np.cos(th), 0.9428 * np.sin(th), 4 / 3]
        if agent == "quadrotor":
            XA[i, 0, 3] = 1.0
    UL = np.zeros((N - 1, b * dim if cable_model == "force" else b))
    UA = np.zeros((b, N - 1, nrot + ncab))
    mask = np.array([1, 1, 0.0]) if (compat and agent != "quadrotor") else np.ones(b)
    gl = np.zeros(3) if (compat and agent == "quadrotor") else g
    for k in range(N - 1):
        ftot = np.zeros(3)
        for i in range(b):
            dvec = XA[i, k, :3] - XL[k, :3]
            dvec /= np.linalg.norm(dvec)
            gam = 4.0 + rng.normal()
            if cable_model == "force":
                fl = gam * dvec + 0.1 * rng.normal(size=3)
                UL[k, i * 3 : (i + 1) * 3] = fl
                fa = -fl
                UA[i, k, nrot:] = fa
            else:
                UL[k, i] = gam
                UA[i, k, nrot] = gam
                fl, fa = gam * dvec, -gam * dvec
            ftot += mask[i] * fl
            ua = (
                (M * G / 4 + 1.0 + 0.1 * rng.normal(size=4))
                if agent == "quadrotor"
                else rng.normal(size=3) + 10.0
            )
            UA[i, k, :nrot] = ua
            if agent == "quadrotor":
                fx = lambda x: quad_dynamics(x, ua, fa, m_a, J, ARM, KM)
            else:
                fx = lambda x: double_integrator_dynamics(x, ua, fa, m_a, g)
            XA[i, k + 1] = step(fx, XA[i, k], dt, method)
        XL[k + 1] = step(lambda x: load_dynamics(x, ftot, m_l, gl), XL[k], dt, method)
    res = dict(
        t=dt * np.arange(N), load_states=XL, load_controls=UL, agent_states=XA, agent_controls=UA
    )
    return res, model


@pytest.mark.parametrize("agent", ["quadrotor", "double_integrator"])
@pytest.mark.parametrize("cable_model", ["force", "tension"])
@pytest.mark.parametrize("compat", [False, True])
def test_resimulate_reproduces_consistent_export(agent, cable_model, compat):
    method = "rk3" if agent == "quadrotor" else "semi_implicit_euler"
    res, model = _make_result(agent, cable_model, method, compat)
    out = resimulate(res, model)
    assert out["max_state_error"] < 1e-12
    assert out["cable_length_error"].shape == (3, model["N"])
    assert np.all(out["cable_length_error"][:, 0] < 1e-4)
    if cable_model == "tension":
        out2 = resimulate(res, model, direction="coupled")
        assert out2["max_state_error"] < 1e-12
    # the wrong physics is detected
    wrong = dict(model, report_compat=not compat)
    assert resimulate(res, wrong)["load_state_error"] > 1e-3
    # a perturbed control is detected
    bad = dict(res)
    bad["agent_controls"] = res["agent_controls"].copy()
    bad["agent_controls"][1, 2, 0] += 0.5
    assert resimulate(bad, model)["agent_state_error"] > 1e-4


def test_resimulate_explicit_flags_override_compat():
    res, model = _make_result("double_integrator", "force", "rk4", compat=True)
    flagged = dict(model, report_compat=False, load_cable_mask=[1, 1, 0], load_gravity=True)
    assert resimulate(res, flagged)["max_state_error"] < 1e-12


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
