"""The vector-field law: its desired course and convergence to the orbit."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from conftest import PAPER_X0

from dubins_jax import Vehicle, dummy_reference, rollout_jit
from dubins_jax.controllers import VectorFieldGains, vector_field_law
from dubins_jax.controllers.vector_field import desired_course
from dubins_jax.frames import Orbit


def test_vector_field_converges_to_the_orbit_from_the_papers_start(plan_cfg):
    cfg, params, _ = plan_cfg
    m = rollout_jit(
        "vector_field",
        params,
        jnp.asarray(PAPER_X0, jnp.float32),
        jax.random.PRNGKey(0),
        dummy_reference(),
        cfg.n_steps,
        keep_trajectory=True,
    )
    assert bool(m.metrics.captured) and float(m.metrics.final_error) < 1e-3
    d = np.abs(np.hypot(*np.asarray(m.states[:, :2]).T) - 2.0)
    assert d[-200:].max() < 1e-3  # settled, not passing through


def test_vector_field_course_is_the_tangent_on_the_orbit_and_inward_far_away():
    orbit, g = Orbit((1.0, -2.0), 3.0), VectorFieldGains()
    for bearing in (0.3, 2.0, -2.5):
        p = np.array([1.0 + 3.0 * np.cos(bearing), -2.0 + 3.0 * np.sin(bearing), 0.0])
        chi = float(desired_course(jnp.asarray(p), orbit, g)[0])
        assert np.isclose(np.cos(chi - bearing - np.pi / 2), 1.0, atol=1e-6)
        far = np.array([1.0 + 1e4 * np.cos(bearing), -2.0 + 1e4 * np.sin(bearing), 0.0])
        chi = float(desired_course(jnp.asarray(far), orbit, g)[0])
        assert np.isclose(np.cos(chi - bearing - np.pi), 1.0, atol=1e-3)
    # on the orbit, heading along it: the feedforward is exactly the orbit's rate v/R
    p = jnp.array([4.0, -2.0, np.pi / 2])
    assert float(vector_field_law(g, p, orbit, Vehicle(1.0, 1.0))) == pytest.approx(1.0 / 3.0, abs=1e-6)
