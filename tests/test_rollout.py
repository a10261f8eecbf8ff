"""Rollouts and metrics: known answers, vmap = loop, seeds, chunk invariance."""
import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from dubins_jax import (Disturbance, Orbit, Reference, SimParams, Vehicle, as_params, dummy_reference,
                        orbit_pose, rollout_batch, rollout_jit, sample_keys, study_keys)
from dubins_jax.config import Config
from dubins_jax.study import run_samples

from conftest import PAPER_X0


def orbit_reference(n, orbit=Orbit(), dt=0.05, v=1.0):
    phase = jnp.arange(n) * dt * v / orbit.radius
    states = jax.vmap(lambda p: orbit_pose(p, orbit))(phase)
    return Reference(states=states, controls=jnp.full(n, v / orbit.radius))


# The three open-loop tests below fly one program: 400 steps along a reference of 400 points.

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
    m = rollout_jit("clf", params, x0, jax.random.PRNGKey(0), dummy_reference(), 1200,
                    keep_trajectory=True)
    d = np.abs(np.hypot(m.states[:, 0], m.states[:, 1]) - 2.0)
    inside = d <= 0.5
    last_out = np.max(np.nonzero(~inside)[0])
    assert float(m.metrics.t_capture) == pytest.approx((last_out + 1) * 0.05)
    assert float(m.metrics.t_reach) == pytest.approx(np.argmax(inside) * 0.05)


# The disturbance, horizon and batch size of test_vmap_equals_python_loop's programs, which the
# tests below reuse (a new shape or a new static switch is a new compilation, most of this
# file's time).
NOISE = Disturbance(control_sigma=0.02, process_sigma=(0.01, 0.01, 0.0))
STEPS = 400


@pytest.mark.parametrize("controller", ["clf", "open_loop", "mclf", "mclf_paper"])
def test_vmap_equals_python_loop(controller, paper_plan):
    params = as_params(SimParams(disturbance=NOISE))
    keys = study_keys(3)
    x0s = jnp.asarray(PAPER_X0, jnp.float32) + 0.5 * jax.random.normal(keys.start, (5, 3))
    nkeys = sample_keys(keys.noise, np.arange(5))
    ref = paper_plan.reference()
    batch = rollout_batch(controller, params, x0s, nkeys, ref, 400, noisy=True)
    for i in range(5):
        one = rollout_jit(controller, params, x0s[i], nkeys[i], ref, 400, noisy=True)
        for name in one.metrics._fields:
            np.testing.assert_allclose(np.asarray(getattr(batch.metrics, name))[i],
                                       np.asarray(getattr(one.metrics, name)), rtol=1e-5, atol=1e-6,
                                       err_msg=f"{controller}.{name}[{i}]")


def test_noise_depends_on_keys_only(paper_plan):
    params = as_params(SimParams(disturbance=NOISE))
    x0 = jnp.tile(jnp.asarray(PAPER_X0, jnp.float32), (5, 1))
    k = sample_keys(jax.random.PRNGKey(1), [0, 0, 1, 2, 3])
    out = rollout_batch("mclf", params, x0, k, paper_plan.reference(), STEPS, noisy=True)
    fe = np.asarray(out.metrics.control_cost)
    assert fe[0] == fe[1] and fe[0] != fe[2]


def _small_cfg(**kw):
    # 20 s and NOISE, as test_vmap_equals_python_loop's 400 steps, so that chunks of 5 are its
    # programs; the chunking does not depend on the controller: one without and one with a plan
    base = Config(samples=13, horizon=20.0, controllers=("clf", "mclf"))
    return dataclasses.replace(base, **kw)


def test_same_seed_same_results_and_chunk_invariance(paper_plan):
    cfg = _small_cfg(disturbance=dataclasses.replace(Config().disturbance, control_sigma=NOISE.control_sigma,
                                                     process_sigma=NOISE.process_sigma))
    ref = paper_plan.reference()
    a = run_samples(cfg, ref, study_keys(7), chunk=13)
    b = run_samples(cfg, ref, study_keys(7), chunk=5)  # 5 + 5 + 3, the last chunk padded
    c = run_samples(cfg, ref, study_keys(8), chunk=13)
    for name in cfg.controllers:
        np.testing.assert_array_equal(a[name].x0, b[name].x0)
        for m in a[name].metrics:
            np.testing.assert_array_equal(a[name].metrics[m], b[name].metrics[m], err_msg=f"{name}.{m}")
    assert not np.array_equal(a["clf"].x0, c["clf"].x0)
    # every controller saw the same starts
    np.testing.assert_array_equal(a["clf"].x0, a["mclf"].x0)


def test_second_call_with_new_numbers_does_not_recompile(paper_plan):
    ref = paper_plan.reference()
    x0s = jnp.tile(jnp.asarray(PAPER_X0, jnp.float32), (5, 1))
    keys = sample_keys(jax.random.PRNGKey(0), np.arange(5))
    p1 = as_params(SimParams(disturbance=NOISE))
    rollout_batch("mclf", p1, x0s, keys, ref, STEPS, noisy=True)
    size = rollout_batch._cache_size()
    p2 = as_params(SimParams(vehicle=Vehicle(1.0, 1.0), gains={**p1.gains, "mclf": p1.gains["mclf"]._replace(lookahead=2)},
                             disturbance=Disturbance(control_sigma=0.1, process_sigma=(0.02, 0.0, 0.01))))
    rollout_batch("mclf", p2, x0s, keys, ref, STEPS, noisy=True)
    assert rollout_batch._cache_size() == size
    # defaults spelled out, positionally or by name, are the same call
    from dubins_jax.rollout import DEFAULT_TILE, DEFAULT_UNROLL, DEFAULT_WINDOW
    rollout_batch("mclf", p2, x0s, keys, ref, STEPS, window=DEFAULT_WINDOW, noisy=True, keep_trajectory=False)
    rollout_batch("mclf", p2, x0s, keys, ref, n_steps=STEPS, window=DEFAULT_WINDOW, noisy=True,
                  noise_kind="gaussian", unroll=DEFAULT_UNROLL, tile=DEFAULT_TILE, z=None)
    assert rollout_batch._cache_size() == size


def test_small_batches_share_one_program_and_the_padding_changes_nothing(paper_plan):
    from dubins_jax.rollout import SMALL_BATCH, noise_flag, padded_rows
    assert padded_rows(3, STEPS) == padded_rows(5, STEPS) == SMALL_BATCH
    assert padded_rows(SMALL_BATCH + 1, STEPS) == SMALL_BATCH + 1 and padded_rows(5, 10 ** 6) == 5
    assert padded_rows(5, STEPS, keep_trajectory=True) == 5
    ref = paper_plan.reference()
    params = as_params(SimParams(disturbance=NOISE))
    x0s = jnp.tile(jnp.asarray(PAPER_X0, jnp.float32), (5, 1))
    keys = sample_keys(jax.random.PRNGKey(4), np.arange(5))
    five = rollout_batch("clf", params, x0s, keys, ref, STEPS, noisy=True)
    size = rollout_batch._cache_size()
    three = rollout_batch("clf", params, x0s[:3], keys[:3], ref, STEPS, noisy=True)
    assert rollout_batch._cache_size() == size  # 3 and 5 rows: one program of SMALL_BATCH rows
    # the 5 rows as they are, in a program of their own, without the padding
    alone = rollout_batch.jitted("clf", params, x0s, keys, ref, STEPS, noisy=noise_flag(params.disturbance, True))
    for m in five.metrics._fields:
        a = np.asarray(getattr(five.metrics, m))
        assert a.shape == (5,)
        np.testing.assert_array_equal(a, np.asarray(getattr(alone.metrics, m)), err_msg=m)
        np.testing.assert_array_equal(a[:3], np.asarray(getattr(three.metrics, m)), err_msg=m)
    assert len(set(np.asarray(five.metrics.control_cost).tolist())) == 5  # five different noises


def test_metrics_only_mode_returns_no_trajectory(paper_plan):
    x0s = jnp.tile(jnp.asarray(PAPER_X0, jnp.float32), (2, 1))
    keys = sample_keys(jax.random.PRNGKey(0), np.arange(2))
    # test_vmap_equals_python_loop's program (no compilation of its own)
    out = rollout_batch("clf", as_params(SimParams(disturbance=NOISE)), x0s, keys, paper_plan.reference(), STEPS,
                        noisy=True)
    assert out.states is None and out.controls is None
    # params built inside the trace are traced: noisy cannot follow them, so it is given
    jaxpr = jax.make_jaxpr(lambda x: rollout_batch("clf", as_params(SimParams()), x, keys,
                                                   paper_plan.reference(), 50, noisy=False).metrics)(x0s)
    shapes = [v.aval.shape for eqn in jaxpr.eqns for v in eqn.outvars]
    assert not any(len(s) >= 2 and 50 in s for s in shapes)


def test_drift_moves_the_vehicle_with_the_medium():
    ref = Reference(states=jnp.zeros((300, 3)), controls=jnp.zeros(300))
    params = as_params(SimParams(disturbance=Disturbance(drift=(0.2, -0.1))))
    out = rollout_jit("open_loop", params, jnp.array([20.0, 5.0, 0.0]), jax.random.PRNGKey(0), ref, 200,
                      keep_trajectory=True)
    np.testing.assert_allclose(out.states[-1], [20.0 + 1.2 * 10.0, 5.0 - 0.1 * 10.0, 0.0], atol=1e-3)


def test_process_noise_is_a_diffusion():
    # Straight flight with only process noise: Var(x_T) = σ² T whatever dt is.
    ref = Reference(states=jnp.zeros((300, 3)), controls=jnp.zeros(300))
    n = 4000
    keys = sample_keys(jax.random.PRNGKey(5), np.arange(n))
    x0s = jnp.tile(jnp.array([30.0, 0.0, 0.0]), (n, 1))
    for dt, steps in ((0.05, 100), (0.1, 50)):
        params = as_params(SimParams(dt=dt, disturbance=Disturbance(process_sigma=(0.3, 0.3, 0.0))))
        out = rollout_batch("open_loop", params, x0s, keys, ref, steps, noisy=True, keep_trajectory=True)
        var = float(jnp.var(out.states[:, -1, 1]))
        assert var == pytest.approx(0.09 * 5.0, rel=0.1)


@pytest.mark.parametrize("controller", ["clf", "mclf"])
def test_tiles_devices_and_search_skipping_change_nothing(controller, paper_plan):
    # 5 starts (not a multiple of tiles 2 and 3), some far from the plan so that some tiles stop
    # searching for the nearest point early and others never do: tile size is a speed knob only.
    # (The default tile and the single rollouts are test_vmap_equals_python_loop's programs.)
    keys = study_keys(5)
    x0s = jnp.asarray(PAPER_X0, jnp.float32) + jnp.array([3.0, 3.0, 1.0]) * jax.random.normal(keys.start, (5, 3))
    nkeys = sample_keys(keys.noise, np.arange(5))
    params, ref = as_params(SimParams(disturbance=NOISE)), paper_plan.reference()
    outs = [rollout_batch(controller, params, x0s, nkeys, ref, STEPS, noisy=True, tile=t).metrics
            for t in (2, 3, 4096)]
    for other in outs[1:]:
        for name in other._fields:
            np.testing.assert_array_equal(np.asarray(getattr(outs[0], name)), np.asarray(getattr(other, name)),
                                          err_msg=name)
    for i in (0, 2, 4):
        one = rollout_jit(controller, params, x0s[i], nkeys[i], ref, STEPS, noisy=True).metrics
        np.testing.assert_allclose(float(one.final_error), float(outs[0].final_error[i]), rtol=1e-5, atol=1e-6)


def test_metrics_only_rollout_allocates_no_samples_by_steps_array(paper_plan):
    s, n = 4096, 1000
    x0s = jnp.tile(jnp.asarray(PAPER_X0, jnp.float32), (s, 1))
    keys = sample_keys(jax.random.PRNGKey(0), np.arange(s))
    ref = paper_plan.reference()  # held at its last point to 2n + 2 points (rollout_batch checks the length)
    pad = 2 * n + 2 - ref.states.shape[0]
    ref = Reference(jnp.pad(ref.states, ((0, pad), (0, 0)), mode="edge"), jnp.pad(ref.controls, (0, pad), mode="edge"))
    params = as_params(SimParams())
    for controller in ("clf", "mclf"):
        temp = [rollout_batch.lower(controller, params, x0s, keys, ref, steps).compile()
                .memory_analysis().temp_size_in_bytes for steps in (n, 2 * n)]
        # scratch grows with the horizon only by the (N,) time index, not by S·N, and is far
        # below one (S, N) float32 array
        assert temp[1] - temp[0] <= 16 * n and temp[0] < s * n * 4 / 8, (controller, temp)


def test_a_non_finite_state_is_reported_not_raised(paper_plan):
    # test_vmap_equals_python_loop's program (no compilation of its own)
    params = as_params(SimParams(disturbance=NOISE))
    x0s = jnp.array([[5.0, 1.0, 0.0], [jnp.nan, 1.0, 0.0], [5.0, jnp.inf, 0.0]], jnp.float32)
    keys = sample_keys(jax.random.PRNGKey(0), np.arange(3))
    m = rollout_batch("clf", params, x0s, keys, paper_plan.reference(), STEPS, noisy=True).metrics
    assert np.asarray(m.finite).tolist() == [True, False, False]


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
            out.states[:, :-1], ref.states[:STEPS])
        expected = np.mean(np.abs(np.asarray(lag))[:, last], axis=1)
        np.testing.assert_allclose(np.asarray(out.metrics.lag), expected, rtol=2e-5, err_msg=controller)
