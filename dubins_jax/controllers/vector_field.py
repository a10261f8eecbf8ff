"""Orbit vector field of Nelson, Barber, McLain and Beard (IEEE T-RO 23(3), 2007).

Notation: centre c, radius R, position p with distance d = ‖p − c‖ and bearing
γ = atan2(p_y − c_y, p_x − c_x) from the centre, heading (= course, no wind) θ.
λ = +1 for the counter-clockwise orbit in this package's x-y frame (the source's NED
frame measures angles clockwise from north, where λ = +1 is clockwise).

    χ_d = γ + λ (π/2 + atan(k_orbit (d − R) / R))

On C, χ_d is the tangent heading; far outside it points at the centre; at the centre it
points outward.  k_orbit sets how sharply the field turns onto C (the transition region
is about R / k_orbit wide).  The yaw-rate command

    u = clip(k_χ wrap(χ_d − θ) + χ̇_d),   χ̇_d = γ̇ + λ (k_orbit/R) ḋ / (1 + (k_orbit (d − R)/R)²)

with γ̇ = v sin(θ − γ)/d and ḋ = v cos(θ − γ), the derivative of χ_d along the motion (the
feedforward that makes the course error decay as χ̃' = −k_χ χ̃ while unsaturated, the
first-order course loop assumed by the source's convergence argument).  The law needs
no plan: it is a path-following law, not a trajectory tracker.
"""

from __future__ import annotations

from typing import NamedTuple

import jax.numpy as jnp

from ..dynamics import Vehicle, arctan, arctan2, clip_rate, sincos, wrap_angle
from ..frames import Orbit
from .contract import Controller


class VectorFieldGains(NamedTuple):
    """Attributes:
    k_orbit: field gain (> 0).
    k_chi: course-error gain (> 0, 1/s).
    """

    k_orbit: float = 2.0
    k_chi: float = 1.0


def desired_course(state, orbit: Orbit, gains: VectorFieldGains):
    """χ_d (scalar) and the quantities its derivative needs: (χ_d, d, γ)."""
    c = jnp.asarray(orbit.center)
    dx, dy = state[0] - c[0], state[1] - c[1]
    d = jnp.sqrt(dx * dx + dy * dy)
    gamma = arctan2(dy, dx)  # vectorised (XLA's CPU arctan2 and arctan run element by element)
    chi_d = gamma + (0.5 * jnp.pi + arctan(gains.k_orbit * (d - orbit.radius) / orbit.radius))
    return chi_d, d, gamma


def vector_field_law(gains: VectorFieldGains, state, orbit: Orbit, vehicle: Vehicle):
    """u = clip(k_χ wrap(χ_d − θ) + χ̇_d) (scalar)."""
    chi_d, d, gamma = desired_course(state, orbit, gains)
    s, c = sincos(state[2] - gamma)
    v = vehicle.speed
    d_safe = jnp.maximum(d, 1e-6 * orbit.radius)
    z = gains.k_orbit * (d - orbit.radius) / orbit.radius
    chi_dot = v * s / d_safe + (gains.k_orbit / orbit.radius) * v * c / (1.0 + z * z)
    return clip_rate(gains.k_chi * wrap_angle(chi_d - state[2]) + chi_dot, vehicle)


def _act(gains: VectorFieldGains, obs, carry):
    return vector_field_law(gains, obs.state, obs.orbit, obs.vehicle), carry


VECTOR_FIELD = Controller(act=_act, gains=VectorFieldGains(), name="vector_field", clipped=True)
"""The orbit vector field as a `Controller` (needs no plan)."""
