"""Hover trim: every body's acceleration vanishes (independent NumPy force balance), the RAL20
numbers for 3 quadrotors, any team size, and the trim as reference and initial guess."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from conftest import CONFIGS

import jaxadmm
from jaxadmm.app import build
from jaxadmm.models import Quadrotor, double_integrator, point_mass_params, quadrotor_params
from jaxadmm.team import model as tm
from jaxadmm.team import trim

G = np.array([0.0, 0.0, -9.81])


def rotation(q):
    w, x, y, z = q / np.linalg.norm(q)
    return np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
            [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
            [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
        ]
    )


def ral20_trim(L, cable_model="tension"):
    radius, length = (1.2, 1.55) if L <= 6 else (3.0, 3.875)
    offsets = tm.formation_offsets(3, L, radius, np.sqrt(length**2 - radius**2))
    team = tm.Team(Quadrotor(cable_model=cable_model), L, "midpoint")
    params = jax.tree.map(lambda *a: jnp.stack(a), *[quadrotor_params(1.0) for _ in range(L)])
    t = trim.hover_trim(team, params, point_mass_params(3, 0.9, L), offsets, np.ones(L), 0.9, G)
    return offsets, t


@pytest.mark.parametrize("L", [3, 4, 7, 15])
def test_forces_balance_at_hover(L):
    offsets, t = ral20_trim(L)
    arm, km = 0.175, 0.0245
    load_force = 0.9 * G
    for i in range(L):
        u, gamma, q = t.UA[i, :4], t.UA[i, 4], t.attitudes[i]
        to_load = -offsets[i] / np.linalg.norm(offsets[i])
        force = rotation(q) @ np.array([0, 0, u.sum()]) + gamma * to_load + 1.0 * G
        torque = np.array(
            [arm * (u[1] - u[3]), arm * (u[2] - u[0]), km * (u[0] - u[1] + u[2] - u[3])]
        )
        np.testing.assert_allclose(force, 0.0, atol=1e-8)
        np.testing.assert_allclose(torque, 0.0, atol=1e-8)
        assert t.UL[i] == pytest.approx(gamma, abs=1e-12)
        load_force = load_force - t.UL[i] * to_load
        assert np.all(u >= 0) and gamma > 0
    np.testing.assert_allclose(load_force, 0.0, atol=1e-8)


def test_ral20_three_quadrotor_numbers():
    _, t = ral20_trim(3)
    np.testing.assert_allclose(t.UA[:, 4], 4.64966, atol=1e-5)
    np.testing.assert_allclose(t.UA[:, :4], 3.3128, atol=1e-3)
    tilt = np.degrees(2 * np.arccos(t.attitudes[:, 0]))
    np.testing.assert_allclose(tilt, 15.76, atol=0.01)
    # tilted away from the load: the thrust has an outward horizontal component
    offsets, _ = ral20_trim(3)
    for i in range(3):
        thrust_dir = rotation(t.attitudes[i])[:, 2]
        assert thrust_dir[:2] @ offsets[i, :2] > 0


def test_force_model_and_double_integrators():
    offsets = tm.formation_offsets(3, 3, 0.9428, 4 / 3)
    team = tm.Team(double_integrator(3, "force"), 3)
    params = jax.tree.map(lambda *a: jnp.stack(a), *[point_mass_params(3, 1.0) for _ in range(3)])
    t = trim.hover_trim(team, params, point_mass_params(3, 1.0, 3), offsets, np.ones(3), 1.0, G)
    forces_on_load = t.UL.reshape(3, 3)
    np.testing.assert_allclose(forces_on_load.sum(0) + G, 0.0, atol=1e-10)
    np.testing.assert_allclose(t.UA[:, :3] + t.UA[:, 3:] + G, 0.0, atol=1e-10)
    for f, o in zip(forces_on_load, offsets):  # along the cables, pulling up
        assert np.linalg.norm(np.cross(f, o)) < 1e-10 and f @ o > 0


def test_trim_is_reference_start_and_guess():
    config = jaxadmm.load_config(CONFIGS / "ral20_p2p.toml", ["problem.knots=6"])
    team, data, guess = build.from_config(config)
    _, t = ral20_trim(3)
    np.testing.assert_allclose(data.agents.cost.u_ref[:, 0], t.UA, atol=1e-12)
    np.testing.assert_allclose(data.load.cost.u_ref[0], t.UL, atol=1e-12)
    np.testing.assert_allclose(data.x0_agents[:, 3:7], t.attitudes, atol=1e-12)
    np.testing.assert_allclose(guess.UA[:, -1], t.UA, atol=1e-12)
    # held at the trim, the team stays where it is
    XL, XA = tm.simulate(team, data, guess.UL, guess.UA)
    np.testing.assert_allclose(XL, np.broadcast_to(data.x0_load, XL.shape), atol=1e-9)
    np.testing.assert_allclose(XA, np.broadcast_to(data.x0_agents[:, None], XA.shape), atol=1e-9)
