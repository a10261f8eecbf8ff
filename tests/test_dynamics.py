"""Known answers for the exact arc step."""

import jax
import jax.numpy as jnp
import numpy as np
from conftest import rk4
from hypothesis import given, settings
from hypothesis import strategies as st

from dubins_jax import Vehicle, clip_rate, step, wrap_angle
from dubins_jax.dynamics import sincos, vector_field
from dubins_jax.reference import simulate_controls


def test_zero_control_is_a_straight_line_of_length_vt(x64):
    veh = Vehicle(speed=1.5, turn_radius=2.0)
    x0 = jnp.array([1.0, -2.0, 0.7])
    states = simulate_controls(x0, jnp.zeros(200), veh, 0.05)
    t = np.arange(201) * 0.05
    np.testing.assert_allclose(states[:, 0], 1.0 + 1.5 * t * np.cos(0.7), atol=1e-12)
    np.testing.assert_allclose(states[:, 1], -2.0 + 1.5 * t * np.sin(0.7), atol=1e-12)
    np.testing.assert_allclose(states[:, 2], 0.7, atol=1e-12)


def test_saturated_turn_traces_a_circle_of_radius_r(x64):
    veh = Vehicle(speed=1.0, turn_radius=2.5)
    x0 = jnp.array([3.0, 4.0, 1.1])
    for sign in (1.0, -1.0):
        states = np.asarray(simulate_controls(x0, jnp.full(500, sign * veh.u_max), veh, 0.05))
        centre = np.array([3.0, 4.0]) + sign * 2.5 * np.array([-np.sin(1.1), np.cos(1.1)])
        radius = np.hypot(states[:, 0] - centre[0], states[:, 1] - centre[1])
        np.testing.assert_allclose(radius, 2.5, atol=1e-10)
        np.testing.assert_allclose(states[-1, 2] - 1.1, sign * 500 * 0.05 / 2.5, atol=1e-10)


@jax.jit
def _fine_rk4(s, u, veh, dt):
    return rk4(lambda x, w: vector_field(x, w, veh), s, u, dt, 200)


@settings(max_examples=30, deadline=None)
@given(st.floats(-1.0, 1.0), st.floats(-np.pi, np.pi), st.floats(0.01, 1.0))
def test_exact_step_agrees_with_fine_rk4(frac, theta, dt):
    with jax.enable_x64(True):
        veh = Vehicle(speed=1.3, turn_radius=1.7)
        u = frac * veh.u_max
        s = jnp.array([0.3, -0.4, theta])
        exact = step(s, u, veh, dt)
        ref = _fine_rk4(s, jnp.float64(u), veh, jnp.float64(dt))
        assert ref.dtype == jnp.float64
        np.testing.assert_allclose(exact, ref, atol=1e-10)


def test_step_is_smooth_at_zero_rate(x64):
    veh = Vehicle()
    s = jnp.array([0.0, 0.0, 0.3])
    g = jax.jit(jax.jacfwd(lambda u: step(s, u, veh, 0.1)))(0.0)  # one program, not one per primitive
    # d/du at u = 0: position moves by -v dt²/2 sin θ, v dt²/2 cos θ; heading by dt.
    np.testing.assert_allclose(g, [-0.005 * np.sin(0.3), 0.005 * np.cos(0.3), 0.1], atol=1e-12)


def test_clip_and_wrap():
    veh = Vehicle(1.0, 2.0)
    np.testing.assert_allclose(clip_rate(jnp.array([-3.0, 0.2, 3.0]), veh), [-0.5, 0.2, 0.5])
    a = wrap_angle(jnp.array([np.pi, -np.pi, 3 * np.pi + 0.1, -0.1]))
    np.testing.assert_allclose(a, [-np.pi, -np.pi, -np.pi + 0.1, -0.1], atol=1e-6)


def test_sincos_matches_numpy_to_a_few_ulp():
    rng = np.random.default_rng(0)
    for scale in (1.0, 100.0, 1e4):
        x = rng.uniform(-scale, scale, 100_000).astype(np.float32)
        s, c = jax.jit(sincos)(x)
        ref = x.astype(np.float64)
        assert np.abs(np.asarray(s, np.float64) - np.sin(ref)).max() < 2e-7, scale
        assert np.abs(np.asarray(c, np.float64) - np.cos(ref)).max() < 2e-7, scale
    with jax.enable_x64(True):
        x = rng.uniform(-1e4, 1e4, 100_000)
        s, c = jax.jit(sincos)(x)
        assert np.abs(np.asarray(s) - np.sin(x)).max() < 1e-12
        assert np.abs(np.asarray(c) - np.cos(x)).max() < 1e-12
        # exact at the quadrant points, and differentiable with the right derivative
        np.testing.assert_allclose(
            jax.jit(sincos)(jnp.array([0.0, np.pi / 2, np.pi, -np.pi / 2]))[0], [0, 1, 0, -1], atol=1e-15
        )
        ds = jax.jit(jax.vmap(jax.grad(lambda a: sincos(a)[0])))(jnp.array([0.3, 2.0, -7.0]))
        np.testing.assert_allclose(ds, np.cos([0.3, 2.0, -7.0]), rtol=1e-12)


def test_arctan2_matches_numpy_to_a_few_ulp_and_its_edge_cases():
    from dubins_jax.dynamics import arctan, arctan2

    rng = np.random.default_rng(0)
    n = 100_000
    y = (rng.normal(size=n) * 10 ** rng.uniform(-6, 6, n)).astype(np.float32)
    x = (rng.normal(size=n) * 10 ** rng.uniform(-6, 6, n)).astype(np.float32)
    ref = np.arctan2(y.astype(np.float64), x.astype(np.float64))
    ulp = np.abs(np.asarray(arctan2(y, x)) - ref) / np.spacing(np.abs(ref).astype(np.float32))
    assert ulp.max() <= 3.0, ulp.max()
    edge_y = np.array([0.0, -0.0, 0.0, -0.0, 1.0, -1.0, 0.0, 0.0, np.inf, 1.0, np.nan], np.float32)
    edge_x = np.array([0.0, 0.0, -0.0, -0.0, 0.0, 0.0, 1.0, -1.0, 1.0, np.nan, 1.0], np.float32)
    np.testing.assert_array_equal(np.asarray(arctan2(edge_y, edge_x)), np.arctan2(edge_y, edge_x))
    a = (rng.normal(size=n) * 100).astype(np.float32)
    assert np.max(np.abs(np.asarray(arctan(a)) - np.arctan(a.astype(np.float64)))) <= 2.4e-7
    with jax.enable_x64(True):  # float64 is XLA's own function
        y64, x64_ = jnp.asarray(y[:100], jnp.float64), jnp.asarray(x[:100], jnp.float64)
        np.testing.assert_array_equal(np.asarray(arctan2(y64, x64_)), np.asarray(jnp.arctan2(y64, x64_)))
