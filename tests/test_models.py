"""Body models and integrators: autodiff Jacobians against central finite differences, and
physical sanity (hover, free fall, tension direction)."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxadmm.core import integrators
from jaxadmm.models import Quadrotor, double_integrator, load, point_mass_params, quadrotor_params


def central_jacobian(f, z, h=1e-6):
    z = np.asarray(z, float)
    cols = []
    for i in range(z.size):
        e = np.zeros_like(z)
        e[i] = h
        cols.append((np.asarray(f(z + e)) - np.asarray(f(z - e))) / (2 * h))
    return np.stack(cols, axis=-1)


def random_quad_state(rng):
    q = rng.normal(size=4)
    q /= np.linalg.norm(q)
    return np.concatenate([rng.normal(size=3), q, rng.normal(size=3), 0.5 * rng.normal(size=3)])


CASES = {
    "quadrotor-force": (Quadrotor(cable_model="force"), lambda: quadrotor_params(0.7)),
    "quadrotor-tension": (Quadrotor(cable_model="tension"), lambda: quadrotor_params(0.7)),
    "di2-force": (double_integrator(2), lambda: point_mass_params(2, 1.3)),
    "di3-tension": (double_integrator(3, "tension"), lambda: point_mass_params(3, 1.3)),
    "load3-force": (load(3, 3), lambda: point_mass_params(3, 0.9, 3)),
    "load3-tension": (load(3, 4, "tension"), lambda: point_mass_params(3, 0.9, 4)),
    "load2-force": (load(2, 2), lambda: point_mass_params(2, 1.0, 2)),
}


def sample(body, rng):
    x = random_quad_state(rng) if isinstance(body, Quadrotor) else rng.normal(size=body.nx)
    u = rng.normal(size=body.nu) + 1.0
    w = rng.normal(size=body.nw) + 3.0  # other cable ends, away from the body
    return x, u, w


@pytest.mark.parametrize("name", sorted(CASES))
def test_continuous_jacobians_match_finite_differences(name):
    body, params = CASES[name]
    p = params()
    x, u, w = sample(body, np.random.default_rng(0))
    nx, nu = body.nx, body.nu
    f = lambda z: body.continuous(p, z[:nx], z[nx : nx + nu], z[nx + nu :])
    z = np.concatenate([x, u, w])
    np.testing.assert_allclose(
        jax.jacfwd(f)(jnp.asarray(z)), central_jacobian(f, z), rtol=1e-6, atol=1e-6
    )


@pytest.mark.parametrize("method", integrators.INTEGRATORS)
@pytest.mark.parametrize(
    "name", ["quadrotor-force", "quadrotor-tension", "di3-tension", "load3-force"]
)
def test_discrete_step_jacobians_match_finite_differences(name, method):
    body, params = CASES[name]
    p = params()
    x, u, w = sample(body, np.random.default_rng(1))
    nx, nu = body.nx, body.nu
    f = lambda z: integrators.discrete_step(
        body, method, p, z[:nx], z[nx : nx + nu], z[nx + nu :], 0.05
    )
    z = np.concatenate([x, u, w])
    np.testing.assert_allclose(
        jax.jacfwd(f)(jnp.asarray(z)), central_jacobian(f, z), rtol=1e-6, atol=1e-7
    )


@pytest.mark.parametrize("method", integrators.INTEGRATORS)
def test_quaternion_stays_unit(method):
    body, p = Quadrotor(), quadrotor_params()
    x = random_quad_state(np.random.default_rng(2))
    u = jnp.array([1.5, 1.0, 1.3, 0.9, 0.1, 0.2, -0.3])
    for _ in range(20):
        x = integrators.discrete_step(body, method, p, x, u, jnp.zeros(0), 0.1)
    assert abs(float(jnp.linalg.norm(x[3:7])) - 1.0) < 1e-12


def test_hover_is_an_equilibrium():
    body, p = Quadrotor(), quadrotor_params(mass=0.5)
    x = jnp.zeros(13).at[3].set(1.0)
    u = jnp.array([0.5 * 9.81 / 4] * 4 + [0.0, 0.0, 0.0])
    np.testing.assert_allclose(body.continuous(p, x, u, jnp.zeros(0)), 0.0, atol=1e-14)


def test_free_fall_and_rk4_accuracy():
    body, p = load(3, 1), point_mass_params(3, 1.0, 1)
    x = jnp.zeros(6)
    for _ in range(10):
        x = integrators.discrete_step(body, "rk4", p, x, jnp.zeros(3), jnp.zeros(0), 0.1)
    np.testing.assert_allclose(x[2], -0.5 * 9.81 * 1.0**2, rtol=1e-12)
    np.testing.assert_allclose(x[5], -9.81, rtol=1e-12)


def test_semi_implicit_euler_uses_new_velocity():
    body, p = double_integrator(2), point_mass_params(2, 2.0)
    x = jnp.array([0.0, 0.0, 1.0, 0.0])
    u = jnp.array([2.0, 19.62, 0.0, 0.0])  # 1 m/s² in x, gravity cancelled
    xn = integrators.discrete_step(body, "semi_implicit_euler", p, x, u, jnp.zeros(0), 0.1)
    np.testing.assert_allclose(xn, [0.1 * 1.1, 0.0, 1.1, 0.0], atol=1e-14)


def test_tension_pulls_along_the_cable():
    body, p = double_integrator(3, "tension"), point_mass_params(3, 1.0)
    x = jnp.array([1.0, 2.0, 3.0, 0, 0, 0])
    w = jnp.array([1.0, 2.0 + 3.0, 3.0 + 4.0])  # the other end 5 m away along (0, 3, 4)
    u = jnp.array([0.0, 0.0, 0.0, 10.0])
    np.testing.assert_allclose(body.cable_force(p, x, u, w), [0.0, 6.0, 8.0], atol=1e-12)
