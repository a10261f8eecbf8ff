"""Frames: the error coordinates of a pose against a reference pose."""

import jax.numpy as jnp
import numpy as np
import pytest

from dubins_jax import TrackerGains, Vehicle, error_coordinates, tracking_law


def test_error_coordinates_signs():
    # Vehicle 1 behind the reference on the x axis, heading +x: x̃ = −1.
    e = error_coordinates(jnp.array([0.0, 0.0, 0.0]), jnp.array([1.0, 0.0, 0.0]))
    np.testing.assert_allclose(e, [-1.0, 0.0, 0.0], atol=1e-7)
    # Vehicle left of the reference: ỹ > 0, the law turns right (u < 0).
    s = jnp.array([0.0, 0.3, 0.0])
    u = tracking_law(TrackerGains(), s, jnp.array([0.0, 0.0, 0.0]), 0.0, Vehicle(1.0, 0.5))
    assert float(u) == pytest.approx(-0.6)
