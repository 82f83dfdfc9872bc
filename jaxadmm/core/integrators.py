"""Explicit one-step integrators with zero-order-hold controls.

Each integrator maps a continuous vector field `f: x -> ẋ` (controls and cable forces already
frozen over the step) and a state `x: (nx,)` to the next state. The body then projects the
result back to its manifold (quaternion renormalisation), see `discrete_step`.
"""

from __future__ import annotations

import jax.numpy as jnp

INTEGRATORS = ("semi_implicit_euler", "rk3", "midpoint", "rk4")


def semi_implicit_euler(f, x, dt, velocity_mask):
    """v⁺ = v + dt·a(x); p⁺ = p + dt·ṗ(p, v⁺). velocity_mask: (nx,) bool marks v."""
    x_vel = jnp.where(velocity_mask, x + dt * f(x), x)
    return jnp.where(velocity_mask, x_vel, x + dt * f(x_vel))


def rk3(f, x, dt, velocity_mask=None):
    """Kutta's third order: k1 = f(x), k2 = f(x + k1/2), k3 = f(x − k1 + 2 k2) (k's × dt)."""
    k1 = dt * f(x)
    k2 = dt * f(x + k1 / 2)
    k3 = dt * f(x - k1 + 2 * k2)
    return x + (k1 + 4 * k2 + k3) / 6


def midpoint(f, x, dt, velocity_mask=None):
    """Explicit midpoint: x⁺ = x + dt·f(x + dt/2·f(x))."""
    return x + dt * f(x + 0.5 * dt * f(x))


def rk4(f, x, dt, velocity_mask=None):
    """Classical fourth-order Runge-Kutta."""
    k1 = f(x)
    k2 = f(x + 0.5 * dt * k1)
    k3 = f(x + 0.5 * dt * k2)
    k4 = f(x + dt * k3)
    return x + dt / 6 * (k1 + 2 * k2 + 2 * k3 + k4)


_METHODS = {
    "semi_implicit_euler": semi_implicit_euler,
    "rk3": rk3,
    "midpoint": midpoint,
    "rk4": rk4,
}


def get(name: str):
    """The integrator called `name` (one of INTEGRATORS)."""
    try:
        return _METHODS[name]
    except KeyError:
        raise ValueError(f"integrator must be one of {INTEGRATORS}, got {name!r}") from None


def discrete_step(body, method: str, params, x, u, w, dt):
    """x_{k+1} = F(x_k, u_k) for one body.

    The cable force is evaluated once at the step's starting state (zero-order hold, so in the
    tension model the cable direction is that of knot k), then the body's continuous dynamics
    are integrated with it and the result renormalised.
    x: (nx,), u: (nu,), w: (nw,) other cable ends (tension model), dt: () -> (nx,).
    """
    f_ext = body.cable_force(params, x, u, w)
    u_act = u[: body.n_act]
    field = lambda z: body.derivative(params, z, u_act, f_ext)
    return body.normalize(get(method)(field, x, dt, body.velocity_mask()))
