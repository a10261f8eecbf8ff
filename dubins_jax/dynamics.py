"""Vehicle model: the constant-speed Dubins car and its exact one-step map.

Notation used throughout the package:
    state  s = (x, y, θ), shape (3,): position (x, y) and heading θ (rad).
    u      yaw rate (rad/s), |u| ≤ u_max = v / r.
    dt     step length (s); time index i, state s_i at t = i·dt.
    A trajectory of N steps has states (N+1, 3) and controls (N,).

    ẋ = v cos θ,  ẏ = v sin θ,  θ̇ = u.

The two helpers every other module uses: `clip_rate` (the only clip to ±u_max)
and `wrap_angle` (the only angle wrap).
"""
from __future__ import annotations

from typing import NamedTuple

import jax.numpy as jnp


class Vehicle(NamedTuple):
    """Constant-speed Dubins vehicle.

    Attributes:
        speed: forward speed v (> 0).
        turn_radius: minimum turn radius r (> 0); u_max = v / r.
    """

    speed: float = 1.0
    turn_radius: float = 2.0

    @property
    def u_max(self):
        """Largest yaw rate v / r."""
        return self.speed / self.turn_radius


def clip_rate(u, vehicle: Vehicle):
    """Clip a yaw rate to the vehicle's limit [-u_max, u_max]. Shapes broadcast."""
    return jnp.clip(u, -vehicle.u_max, vehicle.u_max)


def wrap_angle(a):
    """Wrap an angle to [-π, π). Shapes broadcast."""
    return jnp.mod(a + jnp.pi, 2.0 * jnp.pi) - jnp.pi


def _sinc(z):
    """sin(z)/z with the value 1 at z = 0 and finite gradients there."""
    return jnp.sinc(z / jnp.pi)


def step(state, u, vehicle: Vehicle, dt):
    """Advance one step of length dt with the yaw rate u held constant.

    The motion is an exact circular arc: the chord has length v·dt·sinc(u·dt/2)
    and points along θ + u·dt/2, which reduces to the straight line as u → 0.
    There is no discretisation error.

    Args:
        state: (3,) state (x, y, θ).
        u: scalar yaw rate, used as given (clip it first with `clip_rate`).
        vehicle: the `Vehicle`.
        dt: scalar step length.

    Returns:
        (3,) next state; θ is not wrapped (it stays continuous).

    Example:
        >>> step(jnp.zeros(3), 0.0, Vehicle(), 1.0)   # -> [1, 0, 0]
    """
    x, y, th = state[0], state[1], state[2]
    half = 0.5 * u * dt
    chord = vehicle.speed * dt * _sinc(half)
    mid = th + half
    return jnp.stack([x + chord * jnp.cos(mid), y + chord * jnp.sin(mid), th + 2.0 * half])


def vector_field(state, u, vehicle: Vehicle):
    """Continuous-time right-hand side f(s, u), shape (3,) (for reference integrators)."""
    return jnp.stack([
        vehicle.speed * jnp.cos(state[2]),
        vehicle.speed * jnp.sin(state[2]),
        jnp.asarray(u, dtype=jnp.result_type(state)),
    ])
