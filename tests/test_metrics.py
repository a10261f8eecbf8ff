"""Metrics known answers: reach, capture and cost of open-loop flights whose answer is known,
the capture time as the last entry into the band, and the lag measured from the true state."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from conftest import PAPER_X0
from helpers import orbit_reference

from dubins_jax import (
    Disturbance,
    Reference,
    SimParams,
    as_params,
    dummy_reference,
    rollout_batch,
    rollout_jit,
    sample_keys,
)


def test_on_the_orbit_the_open_loop_stays_captured():
    ref = orbit_reference(400)
    params = as_params(SimParams())
    out = rollout_jit("open_loop", params, ref.states[0], jax.random.PRNGKey(0), ref, 400)
    m = out.metrics
    assert float(m.t_reach) == 0.0 and bool(m.captured) and float(m.t_capture) == 0.0
    assert float(m.final_error) < 1e-4 and float(m.control_cost) == 0.0
    assert float(m.lag) < 1e-3


def test_never_reached_is_nan_and_costs_the_whole_horizon():
    ref = Reference(states=jnp.zeros((400, 3)), controls=jnp.zeros(400))
    params = as_params(SimParams())
    x0 = jnp.array([10.0, 0.0, 0.0])  # heading straight away from C
    out = rollout_jit("open_loop", params, x0, jax.random.PRNGKey(0), ref, 400)
    m = out.metrics
    assert not bool(m.reached) and np.isnan(float(m.t_reach))
    assert not bool(m.captured) and np.isnan(float(m.t_capture))
    # float32 positions near 30 m, summed over 400 steps: some 1e-4 of round-off
    assert float(m.final_error) == pytest.approx(10.0 + 400 * 0.05 - 2.0, abs=5e-4)
    assert float(m.control_cost) == 0.0

    # Same start, turning at +0.1 rad/s for the whole horizon: cost = u² · H · dt.
    ref = ref._replace(controls=jnp.full(400, 0.1))
    m = rollout_jit("open_loop", params, x0, jax.random.PRNGKey(0), ref, 400).metrics
    assert float(m.control_cost) == pytest.approx(0.01 * 400 * 0.05, rel=1e-5)


def test_reach_then_leave_is_reached_but_not_captured():
    # Straight through the band and out again: reached, never captured.
    ref = Reference(states=jnp.zeros((400, 3)), controls=jnp.zeros(400))
    params = as_params(SimParams())
    x0 = jnp.array([-10.0, 2.0, 0.0])  # passes tangent to C at (0, 2)
    m = rollout_jit("open_loop", params, x0, jax.random.PRNGKey(0), ref, 400).metrics
    assert bool(m.reached) and not bool(m.captured)
    # the band |‖p‖ − 2| ≤ 0.5 is entered at x = −sqrt(2.5² − 4) = −1.5
    assert float(m.t_reach) == pytest.approx(10.0 - 1.5, abs=0.051)


def test_capture_time_is_the_last_entry():
    params = as_params(SimParams())
    x0 = jnp.array(PAPER_X0, jnp.float32)
    m = rollout_jit("clf", params, x0, jax.random.PRNGKey(0), dummy_reference(), 1200, keep_trajectory=True)
    d = np.abs(np.hypot(m.states[:, 0], m.states[:, 1]) - 2.0)
    inside = d <= 0.5
    last_out = np.max(np.nonzero(~inside)[0])
    assert float(m.metrics.t_capture) == pytest.approx((last_out + 1) * 0.05)
    assert float(m.metrics.t_reach) == pytest.approx(np.argmax(inside) * 0.05)


STEPS = 400  # the horizon of the paper plan's rollouts, as in test_rollout.py


def test_the_lag_metric_is_measured_from_the_true_state_under_measurement_noise(paper_plan):
    """The controller sees the measured state; the metrics, the lag included, see the true one."""
    from dubins_jax.frames import error_coordinates

    ref = paper_plan.reference()
    params = as_params(SimParams(disturbance=Disturbance(measurement_sigma=(0.3, 0.3, 0.05))))
    x0s = jnp.tile(jnp.asarray(PAPER_X0, jnp.float32), (3, 1))
    keys = sample_keys(jax.random.PRNGKey(3), np.arange(3))
    for controller in ("open_loop", "mclf", "tvlqr"):
        out = rollout_batch(controller, params, x0s, keys, ref, STEPS, keep_trajectory=True)
        if controller == "mclf":  # the lookahead's synchronous point moves with j: check the others exactly
            assert np.all(np.isfinite(np.asarray(out.metrics.lag)))
            continue
        steps = np.arange(STEPS)
        last = steps + 1 > STEPS - STEPS // 4
        lag = jax.vmap(jax.vmap(lambda s, r: error_coordinates(s, r)[0]), in_axes=(0, None))(
            out.states[:, :-1], ref.states[:STEPS]
        )
        expected = np.mean(np.abs(np.asarray(lag))[:, last], axis=1)
        np.testing.assert_allclose(np.asarray(out.metrics.lag), expected, rtol=2e-5, err_msg=controller)


def test_the_band_taken_apart_accounts_as_metrics_update():
    # The rollout accounts for s_i's band at the start of step i (`band_update`) and for the cost
    # and lag apart (`step_update`): against `metrics_update` on a flight in, out and in again.
    from dubins_jax.frames import Orbit
    from dubins_jax.metrics import band_update, metrics_init, metrics_unseen, metrics_update, step_update

    orbit, delta, dt, n = Orbit(), 0.5, 0.05, 8
    xs = np.array([5.0, 2.2, 1.9, 4.0, 2.1, 2.0, 2.3, 9.0, 2.0], np.float32)
    states = [jnp.asarray([x, 0.0, 1.0], jnp.float32) for x in xs]
    us = jnp.linspace(-0.5, 0.5, n, dtype=jnp.float32)
    lags = jnp.linspace(0.1, 0.9, n, dtype=jnp.float32)
    a = metrics_init(states[0], orbit, delta)
    b = band_update(metrics_unseen(states[0]), 0, states[0], orbit, delta)
    assert all(np.array_equal(np.asarray(x), np.asarray(y)) for x, y in zip(a, b))
    for i in range(n):
        a = metrics_update(a, i, states[i + 1], us[i], lags[i], orbit, delta, dt, n)
        b = band_update(step_update(b, i, us[i], lags[i], dt, n), i + 1, states[i + 1], orbit, delta)
        assert all(np.array_equal(np.asarray(x), np.asarray(y)) for x, y in zip(a, b)), i
    assert int(a.reach_index) == 1 and int(a.last_out) == 7
