"""The field disturbances (see `disturbances`): known answers for each one.

Notation: state s = (x, y, θ); u the yaw rate; H steps of dt; S samples.  Most tests fly a
user `Controller` whose answer is known (u = 0, a replayed sequence, a saturated turn), so
that what the disturbance does is the only thing left to check.
"""
import dataclasses
import json
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import dubins_jax
from dubins_jax import (Config, ConfigError, Disturbance, Orbit, Reference, SimParams, as_params,
                        disturbed_starts, dummy_reference, orbit_pose, rollout_batch, sample_keys, study_keys)
from dubins_jax.config import from_dict, with_overrides
from dubins_jax.latent import latent_layout, rollout_z, z_from_keys
from dubins_jax.study import iter_chunks, run_samples, sim_params

DT = 0.05
OLD = Disturbance(start_sigma=(1.0, 1.0, 0.2), control_sigma=0.05, process_sigma=(0.02, 0.02, 0.01),
                  drift=(0.05, -0.02))
# Every field disturbance on at once (and the four of the paper's model).
ALL_ON = OLD._replace(measurement_sigma=(0.1, 0.1, 0.02), speed_bias=0.05, speed_sigma=0.05,
                      turn_radius_bias=0.1, turn_radius_sigma=0.05, actuator_delay=3.0, actuator_tau=0.2,
                      wind_mean=(0.05, 0.02), wind_sigma=(0.05, 0.05), gust_sigma=(0.1, 0.05), gust_tau=1.0)
X0 = (6.0, 1.0, np.pi - 0.2)


# ---------------------------------------------------------------- user controllers with known answers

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


def orbit_reference(n, orbit=Orbit(), dt=DT, v=1.0):
    phase = jnp.arange(n) * dt * v / orbit.radius
    states = jax.vmap(lambda p: orbit_pose(p, orbit))(phase)
    return Reference(states=states, controls=jnp.full(n, v / orbit.radius))


def _batch(dist, s, seed=3, x0=X0):
    keys = study_keys(seed)
    x0s = disturbed_starts(keys.start, np.arange(s), jnp.asarray(x0, jnp.float32), dist)
    return x0s, sample_keys(keys.noise, np.arange(s))


def _assert_metrics_equal(a, b):
    for name in a._fields:
        np.testing.assert_array_equal(np.asarray(getattr(a, name)), np.asarray(getattr(b, name)), err_msg=name)


# ---------------------------------------------------------------- (a) off means bitwise as before

# Metrics of `rollout_batch(c, as_params(SimParams(disturbance=OLD)), *_batch(OLD, 6), orbit_reference(160),
# 120, noisy=True)` recorded with the code of commit 83ea674, before the field disturbances existed
# (float32, x86-64 CPU, jax 0.8; bitwise equal there to today's).
RECORDED = {
    "clf": {"control_cost": [0.011490088887512684, 0.1292695254087448, 0.14191479980945587,
                             0.004628682974725962, 0.10287550836801529, 0.01562110148370266],
            "final_error": [0.5812621116638184, 0.9913623332977295, 0.9822137355804443,
                            0.7577877044677734, 0.9868898391723633, 0.07470166683197021]},
    "mclf": {"control_cost": [0.45781072974205017, 0.7481881976127625, 0.7497603297233582,
                              0.4397962689399719, 0.7751010060310364, 0.39590761065483093],
             "final_error": [0.0877758264541626, 0.5556067228317261, 0.7290788888931274,
                             1.2143864631652832, 0.3312511444091797, 0.37332725524902344],
             "lag": [0.9335530996322632, 0.14498142898082733, 0.17915233969688416,
                     0.5734733939170837, 0.1500260978937149, 2.137941598892212]},
}


@pytest.mark.parametrize("controller", ["clf", "mclf"])
def test_new_disturbances_at_zero_are_bitwise_the_old_rollout(controller):
    ref = orbit_reference(160)
    x0s, keys = _batch(OLD, 6)
    old = rollout_batch(controller, as_params(SimParams(disturbance=OLD)), x0s, keys, ref, 120, noisy=True).metrics
    zero = OLD._replace(measurement_sigma=(0.0, 0.0, 0.0), speed_bias=0.0, speed_sigma=0.0, turn_radius_bias=0.0,
                        turn_radius_sigma=0.0, actuator_delay=0.0, actuator_tau=0.0, wind_mean=(0.0, 0.0),
                        wind_sigma=(0.0, 0.0), gust_sigma=(0.0, 0.0), gust_tau=3.0)
    new = rollout_batch(controller, as_params(SimParams(disturbance=zero)), x0s, keys, ref, 120, noisy=True).metrics
    _assert_metrics_equal(old, new)
    for name, values in RECORDED[controller].items():
        np.testing.assert_allclose(np.asarray(getattr(new, name)), values, rtol=2e-6, err_msg=name)


def test_a_study_with_the_new_keys_at_zero_is_bitwise_the_old_one():
    # run_samples/iter_chunks build the Disturbance through sim_params: explicit zeros (and a gust_tau
    # that no gust uses) must give the same program and the same numbers as the four old fields.
    d = Config().disturbance
    base = Config(samples=7, horizon=3.0, controllers=("clf",),
                  disturbance=dataclasses.replace(d, control_sigma=0.05, process_sigma=(0.02, 0.02, 0.01),
                                                  drift=(0.05, -0.02)))
    zeros = from_dict({"disturbance": {"measurement_sigma": [0, 0, 0], "speed_bias": 0, "speed_sigma": 0,
                                       "turn_radius_bias": 0, "turn_radius_sigma": 0, "actuator_delay": 0,
                                       "actuator_tau": 0, "wind": {"mean": [0, 0], "sigma": [0, 0],
                                                                   "gust_sigma": [0, 0], "gust_tau": 5.0}}},
                      base=base)
    keys = study_keys(11)
    a = run_samples(zeros, dummy_reference(), keys, chunk=7)["clf"]
    # the same samples by hand, with a Disturbance of the four old fields only
    p = sim_params(base)
    old = Disturbance(*(p.disturbance[:4]))
    params = p._replace(disturbance=old)
    x0s = disturbed_starts(keys.start, np.arange(7), jnp.asarray(Config().start.nominal, jnp.float32), old)
    m = rollout_batch("clf", params, x0s, sample_keys(keys.noise, np.arange(7)), dummy_reference(),
                      base.n_steps, window=base.tracker.window, noisy=True).metrics
    np.testing.assert_array_equal(a.x0, np.asarray(x0s, np.float64))
    for name in m._fields:
        np.testing.assert_array_equal(a.metrics[name], np.asarray(getattr(m, name)), err_msg=name)
    first = next(iter_chunks(zeros, dummy_reference(), keys, chunk=7))
    np.testing.assert_array_equal(first.metrics["clf"]["final_error"], a.metrics["final_error"])


# ---------------------------------------------------------------- (b) gusts: an exact OU process

def _gusts(s, h, tau, sigma, seed):
    """The gust velocities g_i (S, H, 2) read from a u = 0 flight along θ = 0: each position
    increment is v·dt (x only) + (w̄ + g_i)·dt."""
    mean = (0.1, -0.05)
    dist = Disturbance(wind_mean=mean, gust_sigma=sigma, gust_tau=tau)
    x0s = jnp.zeros((s, 3), jnp.float32)
    keys = sample_keys(jax.random.PRNGKey(seed), np.arange(s))
    out = rollout_batch(ZERO, as_params(SimParams(disturbance=dist)), x0s, keys, dummy_reference(), h,
                        keep_trajectory=True)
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
    out = rollout_batch(ZERO, as_params(SimParams(disturbance=dist)), jnp.zeros((s, 3), jnp.float32),
                        sample_keys(jax.random.PRNGKey(4), np.arange(s)), dummy_reference(), h,
                        keep_trajectory=True)
    w = (np.asarray(out.states[:, -1, :2], np.float64) - [h * DT, 0.0]) / (h * DT)
    # per sample the wind is constant: every step moved it by the same amount
    steps = np.diff(np.asarray(out.states[:, :, 1], np.float64), axis=1) / DT
    np.testing.assert_allclose(steps, np.repeat(w[:, 1:], h, axis=1), atol=2e-4)
    np.testing.assert_allclose(w.mean(axis=0), [0.12, -0.19], atol=4 * 0.15 / np.sqrt(s))
    np.testing.assert_allclose(w.std(axis=0), [0.05, 0.15], rtol=0.06)


# ---------------------------------------------------------------- (c), (d) the actuator: delay, lag

def test_a_delayed_rollout_is_the_undelayed_rollout_of_the_delayed_commands():
    d, h = 5, 150
    x0s, keys = _batch(OLD, 4)
    params = as_params(SimParams(disturbance=Disturbance(actuator_delay=d)))
    delayed = rollout_batch("clf", params, x0s, keys, dummy_reference(), h, keep_trajectory=True)
    applied = np.asarray(delayed.controls)
    assert np.all(applied[:, :d] == 0.0)  # nothing commanded yet
    # the rate applied at step i is the command of step i − d: the CLF's at the state of step i − d
    # (it is memoryless; its law clips to the nominal limit, which the true vehicle shares here)
    clf_u = jax.jit(jax.vmap(jax.vmap(lambda s: dubins_jax.loiter_clf(params.gains["clf"], s, params.orbit, params.vehicle))))
    commanded = np.asarray(clf_u(delayed.states[:, :-1]))
    np.testing.assert_allclose(applied[:, d:], commanded[:, :-d], rtol=1e-5, atol=1e-6)
    # replayed without delay, the applied sequence flies the same states, bit for bit
    for i in range(2):
        again = rollout_batch(replay(applied[i]), as_params(SimParams()), x0s[i:i + 1], keys[i:i + 1],
                              dummy_reference(), h, keep_trajectory=True)
        np.testing.assert_array_equal(np.asarray(again.states[0]), np.asarray(delayed.states[i]))
        np.testing.assert_array_equal(np.asarray(again.controls[0]), applied[i])


def test_the_actuator_lag_follows_the_exact_first_order_recursion():
    # Delay then lag, as the model orders them: u_d = u_cmd(i − d), u ← u + (1 − e^(−dt/τ))(u_d − u).
    d, tau, h = 3, 0.3, 120
    rng = np.random.default_rng(0)
    cmd = np.repeat(rng.uniform(-0.5, 0.5, h // 10), 10)  # held steps, within the ±0.5 limit
    params = as_params(SimParams(disturbance=Disturbance(actuator_delay=d, actuator_tau=tau)))
    out = rollout_batch(replay(cmd), params, jnp.asarray([X0], jnp.float32), sample_keys(jax.random.PRNGKey(0), [0]),
                        dummy_reference(), h, keep_trajectory=True)
    a = 1 - np.exp(-DT / tau)
    u, expect = 0.0, []
    for i in range(h):
        u_d = cmd[i - d] if i >= d else 0.0
        u = u + a * (u_d - u)
        expect.append(u)
    np.testing.assert_allclose(np.asarray(out.controls[0], np.float64), expect, rtol=1e-5, atol=1e-7)


# ---------------------------------------------------------------- (e) the vehicle is not the model; sensors lie

def test_a_saturated_turn_flies_the_true_radius_at_the_true_speed():
    b, b_r, h = 0.25, 0.5, 200
    v_true, r_true = 1.0 * (1 + b), 2.0 * (1 + b_r)
    n = 512  # both calls of one shape: one compilation
    starts = jnp.tile(jnp.asarray(X0, jnp.float32), (n, 1))
    params = as_params(SimParams(disturbance=Disturbance(speed_bias=b, turn_radius_bias=b_r)))
    out = rollout_batch(FULL, params, starts, sample_keys(jax.random.PRNGKey(0), np.arange(n)),
                        dummy_reference(), h, keep_trajectory=True)
    s = np.asarray(out.states[0], np.float64)
    np.testing.assert_allclose(np.asarray(out.controls[0]), v_true / r_true, rtol=1e-6)  # the true limit
    np.testing.assert_allclose(s[-1, 2] - s[0, 2], h * DT * v_true / r_true, rtol=1e-5)
    centre = s[0, :2] + r_true * np.array([-np.sin(s[0, 2]), np.cos(s[0, 2])])
    np.testing.assert_allclose(np.hypot(*(s[:, :2] - centre).T), r_true, atol=1e-4)
    chord = 2 * r_true * np.sin(0.5 * DT * v_true / r_true)  # each step an arc of length v'·dt
    np.testing.assert_allclose(np.hypot(*np.diff(s[:, :2], axis=0).T), chord, rtol=1e-4)
    # random mismatch: the radius of sample n is r(1 + b_r + σ_r ξ_n), constant over its run
    params = as_params(SimParams(disturbance=Disturbance(speed_bias=b, turn_radius_bias=b_r, turn_radius_sigma=0.1)))
    out = rollout_batch(FULL, params, starts,
                        sample_keys(jax.random.PRNGKey(1), np.arange(n)), dummy_reference(), h, keep_trajectory=True)
    radius = v_true / np.asarray(out.controls[:, 0], np.float64)
    np.testing.assert_allclose(radius.mean(), r_true, atol=4 * 0.2 / np.sqrt(n))
    assert radius.std() == pytest.approx(0.2, rel=0.15)
    np.testing.assert_array_equal(np.asarray(out.controls[:, -1]), np.asarray(out.controls[:, 0]))


def test_measurement_noise_changes_what_the_controller_sees_not_the_truth():
    sigma = (0.1, 0.2, 0.05)
    s, h = 64, 100
    x0s, keys = _batch(OLD, s)
    noisy = as_params(SimParams(disturbance=Disturbance(measurement_sigma=sigma)))
    # u = 0 whatever it sees: the truth is the undisturbed straight line of length v·t
    a = rollout_batch(ZERO, noisy, x0s, keys, dummy_reference(), h, keep_trajectory=True)
    assert np.all(np.asarray(a.controls) == 0.0)
    x0 = np.asarray(x0s, np.float64)[:, None, :]
    t = DT * np.arange(h + 1)
    line = np.stack([x0[..., 0] + np.cos(x0[..., 2]) * t, x0[..., 1] + np.sin(x0[..., 2]) * t,
                     np.broadcast_to(x0[..., 2], (s, h + 1))], axis=-1)
    np.testing.assert_allclose(np.asarray(a.states, np.float64), line, atol=1e-4)
    np.testing.assert_array_equal(np.asarray(a.states[:, :, 2]), np.asarray(x0s[:, None, 2].repeat(h + 1, 1)))
    # what it sees is the truth plus N(0, σ²): u_i = c·ŷ_i gives ŷ_i − y_i back from the rates
    spy = rollout_batch(SPY, noisy, x0s, keys, dummy_reference(), h, keep_trajectory=True)
    err = np.asarray(spy.controls, np.float64) / 1e-3 - np.asarray(spy.states[:, :-1, 1], np.float64)
    assert abs(err.mean()) < 4 * 0.2 / np.sqrt(s * h)
    assert err.std() == pytest.approx(0.2, rel=0.05)  # 6,400 draws: 0.9% standard error


# ---------------------------------------------------------------- (f) chunk invariance, all on
# (and device invariance: tests/test_study_cli.py, whose four-device process runs ALL_ON_CFG)

ALL_ON_CFG = dict(samples=16, horizon=4.0, controllers=["clf", "mclf"],
                  disturbance={"control_sigma": 0.05, "process_sigma": [0.02, 0.02, 0.01], "drift": [0.05, -0.02],
                               "measurement_sigma": [0.1, 0.1, 0.02], "speed_bias": 0.05, "speed_sigma": 0.05,
                               "turn_radius_bias": 0.1, "turn_radius_sigma": 0.05, "actuator_delay": 3,
                               "actuator_tau": 0.2,
                               "wind": {"mean": [0.05, 0.02], "sigma": [0.05, 0.05], "gust_sigma": [0.1, 0.05],
                                        "gust_tau": 1.0}})


def all_on_reference(cfg):
    """The orbit as the reference of a study of `ALL_ON_CFG`."""
    from dubins_jax.study import reference_steps
    return orbit_reference(reference_steps(cfg))


def run_all_on():
    """Samples 0–15 of `ALL_ON_CFG` in two chunks of 8, on this process's devices (also the
    run that tests/test_study_cli.py compares across device counts)."""
    cfg = from_dict(ALL_ON_CFG)
    return run_samples(cfg, all_on_reference(cfg), study_keys(7), chunk=8)


@pytest.fixture(scope="module")
def all_on_study():
    """`run_all_on` on one device."""
    return run_all_on()


def test_chunk_invariance_with_every_disturbance_on(all_on_study):
    # Samples 4–11 as one chunk of the same size (one program, no new compilation): sample n's
    # result is that of sample n in the chunks 0–7 and 8–15, wherever its chunk starts.
    a = all_on_study
    cfg = from_dict(ALL_ON_CFG)
    b = next(iter_chunks(cfg, all_on_reference(cfg), study_keys(7), n_samples=8, chunk=8, first=4))
    assert b.start == 4 and b.n == 8
    for c in a:
        np.testing.assert_array_equal(a[c].x0[4:12], b.x0)
        for k in a[c].metrics:
            np.testing.assert_array_equal(a[c].metrics[k][4:12], b.metrics[c][k], err_msg=f"{c}.{k}")
    # the disturbances did something: not the undisturbed clf
    assert np.all(np.isfinite(a["clf"].metrics["final_error"]))


# ---------------------------------------------------------------- (g) z-space

@pytest.mark.fusion_emitters  # one ulp apart in control_cost with the older emitters
def test_z_space_equals_the_keys_with_every_disturbance_on_and_is_differentiable():
    # ALL_ON_CFG's horizon and reference (with XLA's default emitters this runs in a subprocess of
    # its own, so it shares no program with the chunk-invariance test any more)
    cfg = from_dict(ALL_ON_CFG)
    h, s, ref = cfg.n_steps, 6, all_on_reference(cfg)
    params = as_params(SimParams(disturbance=ALL_ON))
    keys = study_keys(5)
    idx = np.arange(s)
    x0 = jnp.asarray(X0, jnp.float32)
    x0s = disturbed_starts(keys.start, idx, x0, ALL_ON)
    by_keys = rollout_batch("clf", params, x0s, sample_keys(keys.noise, idx), ref, h).metrics
    layout = latent_layout(params, h)
    f = layout.features
    assert (f.step_noise, f.measurement, f.gusts, f.mismatch, f.wind, f.delay, f.lag) == (
        True, True, True, True, True, 3, True)
    assert layout.dim == 3 + 6 + h * 9
    z = z_from_keys(layout, keys.start, keys.noise, idx)
    by_z = rollout_z("clf", params, x0, z, ref, h).metrics
    _assert_metrics_equal(by_keys, by_z)
    grad = jax.grad(lambda z: rollout_z("clf", params, x0, z, ref, h).metrics.final_error.sum())(z)
    grad = np.asarray(grad)
    assert grad.shape == z.shape and np.all(np.isfinite(grad))
    # every kind of draw reaches the result: start, per-sample (mismatch, wind, gust start), per step
    assert np.abs(grad[:, :3]).sum() > 0 and np.abs(grad[:, 3:9]).sum() > 0 and np.abs(grad[:, 9:]).sum() > 0


# ---------------------------------------------------------------- (h) configuration

BAD = [
    ("disturbance.measurement_sigma", "[0.1, -0.1, 0]"),
    ("disturbance.measurement_sigma", "[0.1, 0.1]"),
    ("disturbance.speed_bias", "-1.0"),
    ("disturbance.speed_bias", "inf"),
    ("disturbance.speed_sigma", "-0.1"),
    ("disturbance.turn_radius_bias", "-2"),
    ("disturbance.turn_radius_sigma", "nan"),
    ("disturbance.actuator_delay", "-1"),
    ("disturbance.actuator_delay", "2.5"),
    ("disturbance.actuator_delay", "1200"),  # the whole horizon (60 s / 0.05)
    ("disturbance.actuator_tau", "-0.1"),
    ("disturbance.actuator_tau", "inf"),
    ("disturbance.wind.mean", "[0.1]"),
    ("disturbance.wind.mean", "[inf, 0]"),
    ("disturbance.wind.sigma", "[-0.1, 0]"),
    ("disturbance.wind.gust_sigma", "[0, -1]"),
    ("disturbance.wind.gust_tau", "0"),
    ("disturbance.wind.gust_tau", "-1"),
    ("disturbance.wind.gusts", "1"),  # no such key
]


@pytest.mark.parametrize("key,value", BAD)
def test_a_bad_field_disturbance_value_is_refused_naming_its_key(key, value):
    with pytest.raises(ConfigError) as err:
        with_overrides(Config(), [f"{key}={value}"])
    assert str(err.value).startswith(key), str(err.value)


def test_the_new_keys_reach_the_rollout_parameters():
    cfg = with_overrides(Config(), ["disturbance.wind.mean=[0.1,0]", "disturbance.scale=2",
                                    "disturbance.wind.sigma=[0.1,0.2]", "disturbance.wind.gust_sigma=[0.3,0.4]",
                                    "disturbance.wind.gust_tau=2.5", "disturbance.measurement_sigma=[0.1,0.2,0.3]",
                                    "disturbance.speed_bias=0.1", "disturbance.speed_sigma=0.05",
                                    "disturbance.turn_radius_bias=-0.1", "disturbance.turn_radius_sigma=0.02",
                                    "disturbance.actuator_delay=4", "disturbance.actuator_tau=0.5"])
    assert cfg.disturbance.wind.mean == (0.1, 0.0)
    d = jax.tree_util.tree_map(lambda v: np.asarray(v).tolist(), sim_params(cfg, jnp.float64).disturbance)
    # scale multiplies the σ's only: not the biases, the delay, τ or the mean wind
    np.testing.assert_allclose(d.wind_mean, [0.1, 0.0])
    np.testing.assert_allclose(d.wind_sigma, [0.2, 0.4])
    np.testing.assert_allclose(d.gust_sigma, [0.6, 0.8])
    np.testing.assert_allclose(d.measurement_sigma, [0.2, 0.4, 0.6])
    np.testing.assert_allclose([d.speed_bias, d.speed_sigma, d.turn_radius_bias, d.turn_radius_sigma],
                               [0.1, 0.1, -0.1, 0.04])
    np.testing.assert_allclose([d.actuator_delay, d.actuator_tau, d.gust_tau], [4, 0.5, 2.5])
    # and a results file's config carries them
    assert json.loads(cfg.to_json())["disturbance"]["wind"]["mean"] == [0.1, 0.0]


def test_study_f_and_each_of_its_sweeps_validate():
    # studies/f_field_disturbances.sh's seven sweeps: every cell's config is valid (no rollout)
    import shlex
    from pathlib import Path

    from dubins_jax.config import load_toml
    from dubins_jax.sweep import cell_configs, make_grid
    studies = Path(__file__).resolve().parents[1] / "studies"
    base, file_grid = load_toml(studies / "f_field_disturbances.toml", allow_grid=True)
    g0 = "disturbance.measurement_sigma=[0,0,0]"
    runs = [shlex.split(line.replace('"$G0"', g0))[2:] for line in
            (studies / "f_field_disturbances.sh").read_text().splitlines() if line.startswith("run ")]
    assert len(runs) == 7
    n_cells = 0
    for args in runs:
        flags = [args[i + 1] for i, a in enumerate(args) if a == "--grid"]
        cells = cell_configs(base, make_grid(file_grid, flags))
        n_cells += len(cells)
        assert all(set(c.controllers) == set(dubins_jax.CONTROLLERS) for c in cells)
    assert n_cells == 23
