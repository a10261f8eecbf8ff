"""The field disturbances (see `disturbances`): known answers for each one.

Notation: state s = (x, y, θ); u the yaw rate; H steps of dt; S samples.  Most tests fly a
user `Controller` whose answer is known (u = 0, a replayed sequence, a saturated turn), so
that what the disturbance does is the only thing left to check.
"""

from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from helpers import DT, PAPER_FIELDS, X0, _assert_metrics_equal, orbit_reference

import dubins_jax
from dubins_jax import (
    Disturbance,
    Reference,
    SimParams,
    as_params,
    disturbed_starts,
    dummy_reference,
    rollout_batch,
    rollout_jit,
    sample_keys,
    study_keys,
)


def _zero(gains, obs, carry):
    return 0.0 * obs.state[0], carry


def _replay(gains, obs, carry):
    return gains.u[obs.i], carry


class Replayed(NamedTuple):
    u: jnp.ndarray  # (H,) the rates to command, step by step


class Spy(NamedTuple):
    c: float = 1e-3


def _spy(gains, obs, carry):
    # u_i = c · ŷ_i: the measured y, read back from the applied rates
    return gains.c * obs.state[1], carry


def _full(gains, obs, carry):
    return 10.0 + 0.0 * obs.state[0], carry  # far above any limit: the harness clips it


ZERO = dubins_jax.Controller(act=_zero, name="zero")


SPY = dubins_jax.Controller(act=_spy, gains=Spy(), name="spy")


FULL = dubins_jax.Controller(act=_full, name="full")


def replay(u):
    return dubins_jax.Controller(act=_replay, gains=Replayed(jnp.asarray(u, jnp.float32)), name="replay")


def _batch(dist, s, seed=3, x0=X0):
    keys = study_keys(seed)
    x0s = disturbed_starts(keys.start, np.arange(s), jnp.asarray(x0, jnp.float32), dist)
    return x0s, sample_keys(keys.noise, np.arange(s))


# Metrics of `rollout_batch(c, as_params(SimParams(disturbance=PAPER_FIELDS)), *_batch(PAPER_FIELDS, 6),
# orbit_reference(160), 120, noisy=True)` of the paper model alone, with no field disturbance in
# the program (float32, x86-64 CPU, jax 0.8): the known answer the field disturbances at zero give.
RECORDED = {
    "clf": {
        "control_cost": [
            0.011490088887512684,
            0.1292695254087448,
            0.14191479980945587,
            0.004628682974725962,
            0.10287550836801529,
            0.01562110148370266,
        ],
        "final_error": [
            0.5812621116638184,
            0.9913623332977295,
            0.9822137355804443,
            0.7577877044677734,
            0.9868898391723633,
            0.07470166683197021,
        ],
    },
    "mclf": {
        "control_cost": [
            0.45781072974205017,
            0.7481881976127625,
            0.7497603297233582,
            0.4397962689399719,
            0.7751010060310364,
            0.39590761065483093,
        ],
        "final_error": [
            0.0877758264541626,
            0.5556067228317261,
            0.7290788888931274,
            1.2143864631652832,
            0.3312511444091797,
            0.37332725524902344,
        ],
        "lag": [
            0.9335530996322632,
            0.14498142898082733,
            0.17915233969688416,
            0.5734733939170837,
            0.1500260978937149,
            2.137941598892212,
        ],
    },
}


@pytest.mark.parametrize("controller", ["clf", "mclf"])
def test_field_disturbances_at_zero_are_bitwise_the_paper_model_rollout(controller):
    ref = orbit_reference(160)
    x0s, keys = _batch(PAPER_FIELDS, 6)
    old = rollout_batch(
        controller, as_params(SimParams(disturbance=PAPER_FIELDS)), x0s, keys, ref, 120, noisy=True
    ).metrics
    zero = PAPER_FIELDS._replace(
        measurement_sigma=(0.0, 0.0, 0.0),
        speed_bias=0.0,
        speed_sigma=0.0,
        turn_radius_bias=0.0,
        turn_radius_sigma=0.0,
        actuator_delay=0.0,
        actuator_tau=0.0,
        wind_mean=(0.0, 0.0),
        wind_sigma=(0.0, 0.0),
        gust_sigma=(0.0, 0.0),
        gust_tau=3.0,
    )
    new = rollout_batch(controller, as_params(SimParams(disturbance=zero)), x0s, keys, ref, 120, noisy=True).metrics
    _assert_metrics_equal(old, new)
    for name, values in RECORDED[controller].items():
        np.testing.assert_allclose(np.asarray(getattr(new, name)), values, rtol=2e-6, err_msg=name)


def _gusts(s, h, tau, sigma, seed):
    """The gust velocities g_i (S, H, 2) read from a u = 0 flight along θ = 0: each position
    increment is v·dt (x only) + (w̄ + g_i)·dt."""
    mean = (0.1, -0.05)
    dist = Disturbance(wind_mean=mean, gust_sigma=sigma, gust_tau=tau)
    x0s = jnp.zeros((s, 3), jnp.float32)
    keys = sample_keys(jax.random.PRNGKey(seed), np.arange(s))
    out = rollout_batch(
        ZERO, as_params(SimParams(disturbance=dist)), x0s, keys, dummy_reference(), h, keep_trajectory=True
    )
    inc = np.diff(np.asarray(out.states, np.float64)[:, :, :2], axis=1) / DT  # (S, H, 2)
    assert np.all(np.asarray(out.controls) == 0.0)
    return inc - np.array([1.0, 0.0]) - np.array(mean)


def _check_ou(g, tau, sigma, tol_var, tol_rho):
    lag_tau = int(round(tau / DT))
    for axis in (0, 1):
        x = g[:, :, axis]
        var = np.mean(x * x)  # the process has zero mean: E[g] = 0 is known, not estimated
        assert var == pytest.approx(sigma[axis] ** 2, rel=tol_var), (axis, var)
        # started stationary: the first step has the stationary spread already
        for lag, rho in ((1, np.exp(-DT / tau)), (lag_tau, np.exp(-1.0))):
            r = np.mean(x[:, lag:] * x[:, :-lag]) / var
            assert abs(r - rho) < tol_rho, (axis, lag, r, rho)


def test_gusts_have_the_ou_variance_and_autocorrelation():
    # S = 256 runs of T = 50 s with τ = 0.5 s: the sample variance's relative standard error is
    # √(2τ/(S·T)) ≈ 0.9% and an autocorrelation's ≤ 0.01; the tolerances are about 4–6 of them.
    tau, sigma = 0.5, (0.3, 0.1)
    g = _gusts(256, 1000, tau, sigma, seed=0)
    _check_ou(g, tau, sigma, tol_var=0.05, tol_rho=0.04)
    # stationary from the start: the spread of g_0 over the 256 samples is already σ (±4.4% s.e.)
    np.testing.assert_allclose(g[:, 0].std(axis=0), sigma, rtol=0.18)


@pytest.mark.slow
def test_gusts_have_the_ou_statistics_on_a_long_run():
    tau, sigma = 1.0, (0.2, 0.4)
    g = _gusts(1024, 4000, tau, sigma, seed=2)  # s.e. √(2τ/(S·T)) ≈ 0.3%: tolerances ≈ 5 of them
    _check_ou(g, tau, sigma, tol_var=0.015, tol_rho=0.012)


def test_random_wind_is_drawn_around_its_mean_per_sample():
    # u = 0 along θ = 0: y_H − y_0 = w̄_y·H·dt, w̄ ~ N(drift + mean, σ²) constant per sample.
    dist = Disturbance(drift=(0.02, 0.01), wind_mean=(0.1, -0.2), wind_sigma=(0.05, 0.15))
    s, h = 4000, 10
    out = rollout_batch(
        ZERO,
        as_params(SimParams(disturbance=dist)),
        jnp.zeros((s, 3), jnp.float32),
        sample_keys(jax.random.PRNGKey(4), np.arange(s)),
        dummy_reference(),
        h,
        keep_trajectory=True,
    )
    w = (np.asarray(out.states[:, -1, :2], np.float64) - [h * DT, 0.0]) / (h * DT)
    # per sample the wind is constant: every step moved it by the same amount
    steps = np.diff(np.asarray(out.states[:, :, 1], np.float64), axis=1) / DT
    np.testing.assert_allclose(steps, np.repeat(w[:, 1:], h, axis=1), atol=2e-4)
    np.testing.assert_allclose(w.mean(axis=0), [0.12, -0.19], atol=4 * 0.15 / np.sqrt(s))
    np.testing.assert_allclose(w.std(axis=0), [0.05, 0.15], rtol=0.06)


def test_a_delayed_rollout_is_the_undelayed_rollout_of_the_delayed_commands():
    d, h = 5, 150
    x0s, keys = _batch(PAPER_FIELDS, 4)
    params = as_params(SimParams(disturbance=Disturbance(actuator_delay=d)))
    delayed = rollout_batch("clf", params, x0s, keys, dummy_reference(), h, keep_trajectory=True)
    applied = np.asarray(delayed.controls)
    assert np.all(applied[:, :d] == 0.0)  # nothing commanded yet
    # the rate applied at step i is the command of step i − d: the CLF's at the state of step i − d
    # (it is memoryless; its law clips to the nominal limit, which the true vehicle shares here)
    clf_u = jax.jit(
        jax.vmap(jax.vmap(lambda s: dubins_jax.loiter_clf(params.gains["clf"], s, params.orbit, params.vehicle)))
    )
    commanded = np.asarray(clf_u(delayed.states[:, :-1]))
    np.testing.assert_allclose(applied[:, d:], commanded[:, :-d], rtol=1e-5, atol=1e-6)
    # replayed without delay, the applied sequence flies the same states, bit for bit
    for i in range(2):
        again = rollout_batch(
            replay(applied[i]),
            as_params(SimParams()),
            x0s[i : i + 1],
            keys[i : i + 1],
            dummy_reference(),
            h,
            keep_trajectory=True,
        )
        np.testing.assert_array_equal(np.asarray(again.states[0]), np.asarray(delayed.states[i]))
        np.testing.assert_array_equal(np.asarray(again.controls[0]), applied[i])


def test_the_actuator_lag_follows_the_exact_first_order_recursion():
    # Delay then lag, as the model orders them: u_d = u_cmd(i − d), u ← u + (1 − e^(−dt/τ))(u_d − u).
    d, tau, h = 3, 0.3, 120
    rng = np.random.default_rng(0)
    cmd = np.repeat(rng.uniform(-0.5, 0.5, h // 10), 10)  # held steps, within the ±0.5 limit
    params = as_params(SimParams(disturbance=Disturbance(actuator_delay=d, actuator_tau=tau)))
    out = rollout_batch(
        replay(cmd),
        params,
        jnp.asarray([X0], jnp.float32),
        sample_keys(jax.random.PRNGKey(0), [0]),
        dummy_reference(),
        h,
        keep_trajectory=True,
    )
    a = 1 - np.exp(-DT / tau)
    u, expect = 0.0, []
    for i in range(h):
        u_d = cmd[i - d] if i >= d else 0.0
        u = u + a * (u_d - u)
        expect.append(u)
    np.testing.assert_allclose(np.asarray(out.controls[0], np.float64), expect, rtol=1e-5, atol=1e-7)


def test_a_saturated_turn_flies_the_true_radius_at_the_true_speed():
    b, b_r, h = 0.25, 0.5, 200
    v_true, r_true = 1.0 * (1 + b), 2.0 * (1 + b_r)
    n = 512  # both calls of one shape: one compilation
    starts = jnp.tile(jnp.asarray(X0, jnp.float32), (n, 1))
    params = as_params(SimParams(disturbance=Disturbance(speed_bias=b, turn_radius_bias=b_r)))
    out = rollout_batch(
        FULL,
        params,
        starts,
        sample_keys(jax.random.PRNGKey(0), np.arange(n)),
        dummy_reference(),
        h,
        keep_trajectory=True,
    )
    s = np.asarray(out.states[0], np.float64)
    np.testing.assert_allclose(np.asarray(out.controls[0]), v_true / r_true, rtol=1e-6)  # the true limit
    np.testing.assert_allclose(s[-1, 2] - s[0, 2], h * DT * v_true / r_true, rtol=1e-5)
    centre = s[0, :2] + r_true * np.array([-np.sin(s[0, 2]), np.cos(s[0, 2])])
    np.testing.assert_allclose(np.hypot(*(s[:, :2] - centre).T), r_true, atol=1e-4)
    chord = 2 * r_true * np.sin(0.5 * DT * v_true / r_true)  # each step an arc of length v'·dt
    np.testing.assert_allclose(np.hypot(*np.diff(s[:, :2], axis=0).T), chord, rtol=1e-4)
    # random mismatch: the radius of sample n is r(1 + b_r + σ_r ξ_n), constant over its run
    params = as_params(SimParams(disturbance=Disturbance(speed_bias=b, turn_radius_bias=b_r, turn_radius_sigma=0.1)))
    out = rollout_batch(
        FULL,
        params,
        starts,
        sample_keys(jax.random.PRNGKey(1), np.arange(n)),
        dummy_reference(),
        h,
        keep_trajectory=True,
    )
    radius = v_true / np.asarray(out.controls[:, 0], np.float64)
    np.testing.assert_allclose(radius.mean(), r_true, atol=4 * 0.2 / np.sqrt(n))
    assert radius.std() == pytest.approx(0.2, rel=0.15)
    np.testing.assert_array_equal(np.asarray(out.controls[:, -1]), np.asarray(out.controls[:, 0]))


def test_measurement_noise_changes_what_the_controller_sees_not_the_truth():
    sigma = (0.1, 0.2, 0.05)
    s, h = 64, 100
    x0s, keys = _batch(PAPER_FIELDS, s)
    noisy = as_params(SimParams(disturbance=Disturbance(measurement_sigma=sigma)))
    # u = 0 whatever it sees: the truth is the undisturbed straight line of length v·t
    a = rollout_batch(ZERO, noisy, x0s, keys, dummy_reference(), h, keep_trajectory=True)
    assert np.all(np.asarray(a.controls) == 0.0)
    x0 = np.asarray(x0s, np.float64)[:, None, :]
    t = DT * np.arange(h + 1)
    line = np.stack(
        [
            x0[..., 0] + np.cos(x0[..., 2]) * t,
            x0[..., 1] + np.sin(x0[..., 2]) * t,
            np.broadcast_to(x0[..., 2], (s, h + 1)),
        ],
        axis=-1,
    )
    np.testing.assert_allclose(np.asarray(a.states, np.float64), line, atol=1e-4)
    np.testing.assert_array_equal(np.asarray(a.states[:, :, 2]), np.asarray(x0s[:, None, 2].repeat(h + 1, 1)))
    # what it sees is the truth plus N(0, σ²): u_i = c·ŷ_i gives ŷ_i − y_i back from the rates
    spy = rollout_batch(SPY, noisy, x0s, keys, dummy_reference(), h, keep_trajectory=True)
    err = np.asarray(spy.controls, np.float64) / 1e-3 - np.asarray(spy.states[:, :-1, 1], np.float64)
    assert abs(err.mean()) < 4 * 0.2 / np.sqrt(s * h)
    assert err.std() == pytest.approx(0.2, rel=0.05)  # 6,400 draws: 0.9% standard error


def test_drift_moves_the_vehicle_with_the_medium():
    ref = Reference(states=jnp.zeros((300, 3)), controls=jnp.zeros(300))
    params = as_params(SimParams(disturbance=Disturbance(drift=(0.2, -0.1))))
    out = rollout_jit(
        "open_loop", params, jnp.array([20.0, 5.0, 0.0]), jax.random.PRNGKey(0), ref, 200, keep_trajectory=True
    )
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
