"""Coordinate frames of Section III and the loiter circle C.

Notation: state s = (x, y, θ) shape (3,); orbit centre c = (c_x, c_y), radius R.

- body ("UAV-based") frame:  x̃ = R(θ)(p − c), R(θ) = [[cos θ, sin θ], [−sin θ, cos θ]];
- shifted frame:             (x̄, ȳ) = (x̃, ỹ + R), so that C is (x̄, ȳ) = (0, 0);
- error coordinates:         (x̃, ỹ) = R(θ)(p − p_ref), θe = wrap(θ − θ_ref)
                             (vehicle minus reference, expressed in the vehicle frame).

The counter-clockwise loiter circle C is the set of poses c + R(sin θ, −cos θ) with
heading θ.  The paper writes the shift with r because it uses R = r; for R ≠ r the
shift must use the circle radius R, which is what this module does.
"""

from __future__ import annotations

from typing import NamedTuple

import jax.numpy as jnp

from .dynamics import sincos, wrap_angle


class Orbit(NamedTuple):
    """The counter-clockwise loiter circle C.

    Attributes:
        center: (2,) centre c.
        radius: circle radius R (> 0).
    """

    center: tuple = (0.0, 0.0)
    radius: float = 2.0


def _rotate_into(theta, dx, dy):
    s, c = sincos(theta)
    return c * dx + s * dy, -s * dx + c * dy


def body_frame(state, orbit: Orbit):
    """Body-frame position of the vehicle relative to the centre.

    Args:
        state: (3,) state.
        orbit: the `Orbit`.

    Returns:
        (2,) array (x̃, ỹ).
    """
    c = jnp.asarray(orbit.center)
    return jnp.stack(_rotate_into(state[2], state[0] - c[0], state[1] - c[1]))


def shifted_frame(state, orbit: Orbit):
    """Shifted body frame (x̄, ȳ) = (x̃, ỹ + R), shape (2,); C is the origin."""
    xt = body_frame(state, orbit)
    return jnp.stack([xt[0], xt[1] + orbit.radius])


def from_shifted_frame(xbar, ybar, theta, orbit: Orbit):
    """Inverse of `shifted_frame`: the world state (3,) with heading θ at (x̄, ȳ)."""
    c = jnp.asarray(orbit.center)
    xt, yt = xbar, ybar - orbit.radius
    ct, st = jnp.cos(theta), jnp.sin(theta)
    return jnp.stack([c[0] + ct * xt - st * yt, c[1] + st * xt + ct * yt, jnp.asarray(theta) + 0.0 * xt])


def error_coordinates(state, ref_state):
    """Tracking errors of the vehicle against a reference pose.

    Args:
        state: (3,) vehicle state.
        ref_state: (3,) reference pose (x_ref, y_ref, θ_ref).

    Returns:
        (3,) array (x̃, ỹ, θe): x̃ is along the vehicle's heading (negative when
        the reference is ahead), ỹ to its left, θe = wrap(θ − θ_ref).
    """
    xt, yt = _rotate_into(state[2], state[0] - ref_state[0], state[1] - ref_state[1])
    return jnp.stack([xt, yt, wrap_angle(state[2] - ref_state[2])])


def orbit_distance(state, orbit: Orbit):
    """Signed radial distance ‖p − c‖ − R to the circle (scalar)."""
    c = jnp.asarray(orbit.center)
    dx, dy = state[0] - c[0], state[1] - c[1]
    return jnp.sqrt(dx * dx + dy * dy) - orbit.radius  # not hypot: no overflow below 1e19


def tangent_heading_error(state, orbit: Orbit):
    """wrap(θ − θ_tangent): heading error to the counter-clockwise tangent at p's bearing."""
    c = jnp.asarray(orbit.center)
    bearing = jnp.arctan2(state[1] - c[1], state[0] - c[0])
    return wrap_angle(state[2] - bearing - 0.5 * jnp.pi)


def orbit_pose(phase, orbit: Orbit):
    """The pose on C with heading `phase`: c + R(sin φ, −cos φ), heading φ. Shape (3,)."""
    c = jnp.asarray(orbit.center)
    return jnp.stack([c[0] + orbit.radius * jnp.sin(phase), c[1] - orbit.radius * jnp.cos(phase), phase])
