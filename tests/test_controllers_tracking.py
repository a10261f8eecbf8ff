"""Tracking law and the lookahead rule of Algorithm 1."""

import jax
import jax.numpy as jnp
import numpy as np
from conftest import PAPER_X0
from helpers import _relaxed

from dubins_jax import (
    Reference,
    SimParams,
    TrackerGains,
    Vehicle,
    as_params,
    lookahead_init,
    rollout_batch,
    rollout_jit,
)
from dubins_jax import lookahead_target as _lookahead_target
from dubins_jax.controllers import CORRECTED, PAPER
from dubins_jax.disturbances import sample_keys

# jitted (the window a static size): one program per reference length, not one per primitive
lookahead_target = jax.jit(_lookahead_target, static_argnames=("window", "batch_axis"))


def straight_reference(n, dt=0.05, v=1.0):
    t = jnp.arange(n) * dt
    states = jnp.stack([v * t, jnp.zeros(n), jnp.zeros(n)], axis=1)
    return Reference(states=states, controls=jnp.zeros(n))


def _straight_run(sign, lookahead, x0=(0.0, 0.4, 0.3), n=1200):
    ref = straight_reference(n + 50)
    name = "mclf" if sign == CORRECTED else "mclf_paper"
    params = as_params(
        SimParams(vehicle=Vehicle(1.0, 0.5), gains={name: TrackerGains(heading_sign=sign, lookahead=lookahead)})
    )
    x0 = jnp.array(x0)
    return rollout_jit(name, params, x0, jax.random.PRNGKey(0), ref, n, keep_trajectory=True)


def test_corrected_law_is_stable_on_a_straight_reference_with_k0():
    out = _straight_run(CORRECTED, 0)
    s = np.asarray(out.states)
    assert abs(s[-1, 1]) < 1e-3 and abs(s[-1, 2]) < 1e-3
    # cross-track error decays: the last quarter is far smaller than the start
    assert np.max(np.abs(s[-300:, 1])) < 0.01 * 0.4


def test_paper_sign_needs_the_aim_point_half_a_unit_ahead():
    # Linearised, the printed law (σ = −1) is stable iff −K_θ > K_y x̃, i.e. only with the
    # aim point more than K_θ/K_y = 0.5 ahead.  Started close to the reference it aims one
    # step (0.05) ahead: the cross-track error grows until the vehicle has fallen more than
    # 0.5 behind, and only then decays.  The corrected law decays from the start.
    x0 = (0.0, 0.1, 0.0)
    paper = np.asarray(_straight_run(PAPER, 5, x0).states)
    corrected = np.asarray(_straight_run(CORRECTED, 5, x0).states)
    assert np.max(np.abs(paper[:, 1])) > 3 * 0.1
    assert 60.0 - paper[-1, 0] > 0.5
    assert np.max(np.abs(corrected[:, 1])) <= 0.1 + 1e-6
    assert abs(60.0 - corrected[-1, 0]) < 0.05 and np.max(np.abs(corrected[-300:, 1])) < 1e-3


def test_lookahead_rule_reading():
    ref = straight_reference(200)
    la = lookahead_init()
    far = jnp.array([0.0, 2.0, 0.0])  # 2 away from the reference: not close
    tgt, la = lookahead_target(ref, la, far, 10, 5, 0.25, window=20)
    np.testing.assert_allclose(tgt.pose, ref.states[15])  # aims at i + k
    assert int(tgt.sync_index) == 10 and not bool(la.close)
    # Becomes close near reference index 30 while the time index is 12.
    near = jnp.array([30 * 0.05 + 0.01, 0.1, 0.0])
    la = la._replace(j=jnp.asarray(25, jnp.int32))
    tgt, la = lookahead_target(ref, la, near, 12, 5, 0.25, window=20)
    assert bool(la.close)
    np.testing.assert_allclose(tgt.pose, ref.states[31])  # nearest + 1
    assert int(tgt.sync_index) == 30 and int(la.j) == 31
    # Latched: from then on aims at j + 1 and advances by one each step, wherever it is.
    tgt, la = lookahead_target(ref, la, far, 13, 5, 0.25, window=20)
    np.testing.assert_allclose(tgt.pose, ref.states[32])
    assert bool(la.close) and int(la.j) == 32


def test_nearest_search_is_windowed():
    ref = straight_reference(400)
    la = lookahead_init()  # j = 0
    # The true nearest point is index 300; the search only sees [0, 2W] around j = 0.
    _, la = lookahead_target(ref, la, jnp.array([15.0, 0.0, 0.0]), 0, 5, 0.25, window=20)
    assert int(la.j) == 40 and not bool(la.close)


def test_kanayama_v_with_speed_authority_drives_the_along_track_lag_to_zero():
    # r = 1 < R = 2: the turn limit leaves room on both sides of the orbit's rate
    x0s = jnp.asarray(PAPER_X0, jnp.float32) + jnp.array([[0.0, 0.0, 0.0], [0.8, -0.6, 0.3], [-0.7, 0.9, -0.4]])
    keys = sample_keys(jax.random.PRNGKey(0), np.arange(3))
    lags = {}
    for authority in (False, True):
        cfg, params, ref = _relaxed(authority)
        out = rollout_batch("kanayama_v", params, x0s, keys, ref, cfg.n_steps, keep_trajectory=True)
        states = np.asarray(out.states)

        # along-track error against the schedule at the start of the last quarter and at the end
        def along(i, states=states, ref=ref):
            d = states[:, i, :2] - np.asarray(ref.states[i, :2])
            th = states[:, i, 2]
            return np.abs(np.cos(th) * d[:, 0] + np.sin(th) * d[:, 1])

        lags[authority] = (along(cfg.n_steps // 2), along(cfg.n_steps), np.asarray(out.metrics.lag))
    early, late, lag = lags[True]
    assert np.all(late < 1e-3) and np.all(lag < 1e-2)
    assert np.all(late <= early + 1e-6)
    # without speed authority the disturbed starts keep a lag (the constant-speed limit)
    assert np.all(lags[False][1][1:] > 10 * lags[True][1][1:])
