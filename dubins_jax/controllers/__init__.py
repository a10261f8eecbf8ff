"""Controllers, one file per law, and the registry the rollout dispatches on.

Every policy returns an already clipped yaw rate.  The registry wraps each law in the
internal `Law` interface (`contract.py`; a user's `Controller` is wrapped into one too):
  * `init()` gives the controller's own carry (the lookahead state for trackers, the
    nearest index for pure pursuit, nothing otherwise);
  * `prepare(params, ref)` (optional) computes, once per batch and not per sample, what
    the law needs from the reference (the TVLQR gains);
  * `act(params, carry, state, ref, i, window, batch_axis, data)` returns
    (u, carry, lag_error): u the clipped rate, or (rate, speed) when `commands_speed`;
    lag_error the along-track error x̃ against the synchronous reference point (NaN for
    controllers without a reference).  `batch_axis` names the vmap axis of a batched
    rollout (None unbatched); a controller may use it only to skip work, never to change
    a result.

    name          law                                            file
    clf           loiter CLF k̄(x̄)                                loiter_clf.py
    open_loop     replay of the plan                              open_loop.py
    mclf          Kanayama tracking + lookahead (corrected sign)  tracking.py
    mclf_paper    the same with the paper's printed sign          tracking.py
    tvlqr         time-varying LQR about the plan                 tvlqr.py
    vector_field  Nelson et al. orbit vector field (no plan)      vector_field.py
    pure_pursuit  pure pursuit of the plan at distance L          pure_pursuit.py
    kanayama_v    Kanayama's full law v, ω on the time-indexed    tracking.py
                  plan (needs speed authority to use v)
"""
from __future__ import annotations

import jax.numpy as jnp

from ..frames import error_coordinates
from ..reference import lookahead_init, lookahead_target, pose_at, time_index
from .loiter_clf import ClfGains, kbar, loiter_clf, lyapunov, lyapunov_rate, escape_time, top_rate
from .contract import Controller, Law, Observation, check_gains, law_of
from .open_loop import open_loop
from .pure_pursuit import PurePursuitGains, pure_pursuit_law, pursuit_target
from .tracking import CORRECTED, PAPER, KanayamaGains, TrackerGains, kanayama_speed, tracking_law
from .tvlqr import TvlqrGains, riccati_gains, tvlqr_gains, tvlqr_law
from .vector_field import VectorFieldGains, vector_field_law


def _no_carry():
    return ()


def _nan(state):
    return jnp.asarray(jnp.nan, state.dtype)


def _time_lag(state, ref, i):
    """x̃ against the time-synchronous reference point states[i]."""
    return error_coordinates(state, ref.states[time_index(ref, i)])[0]


def _clf_act(params, carry, state, ref, i, window, batch_axis=None, data=None):
    u = loiter_clf(params.clf, state, params.orbit, params.vehicle)
    return u, carry, _nan(state)


def _open_loop_act(params, carry, state, ref, i, window, batch_axis=None, data=None):
    return open_loop(ref, i, params.vehicle), carry, _time_lag(state, ref, i)


def _tracker_act(sign_override):
    def act(params, carry, state, ref, i, window, batch_axis=None, data=None):
        gains = params.tracker
        if sign_override is not None:
            gains = gains._replace(heading_sign=sign_override)
        target, carry = lookahead_target(ref, carry, state, i, gains.lookahead, gains.closeness,
                                         window, batch_axis)
        lag = error_coordinates(state, pose_at(ref, target.sync_index))[0]
        return tracking_law(gains, state, target.pose, target.u_ref, params.vehicle), carry, lag
    return act


def _kanayama_v_act(params, carry, state, ref, i, window, batch_axis=None, data=None):
    # Kanayama's full law on the time-indexed reference (no lookahead rule: the speed law
    # is what removes the along-track error, so the schedule is not re-based at a switch).
    k = time_index(ref, i)
    gains = params.tracker._replace(heading_sign=CORRECTED)
    v = kanayama_speed(params.kanayama, state, ref.states[k], params.vehicle)
    u = tracking_law(gains, state, ref.states[k], ref.controls[k], params.vehicle, speed=v)
    return (u, v), carry, _time_lag(state, ref, i)


def _tvlqr_prepare(params, ref):
    return tvlqr_gains(params.tvlqr, ref.states, ref.controls, params.vehicle, params.dt)


def _tvlqr_act(params, carry, state, ref, i, window, batch_axis=None, data=None):
    k = time_index(ref, i)
    u = tvlqr_law(data[k], state, ref.states[k], ref.controls[k], params.vehicle)
    return u, carry, _time_lag(state, ref, i)


def _vector_field_act(params, carry, state, ref, i, window, batch_axis=None, data=None):
    return vector_field_law(params.vector_field, state, params.orbit, params.vehicle), carry, _nan(state)


def _pure_pursuit_init():
    return jnp.asarray(0, jnp.int32)


def _pure_pursuit_act(params, carry, state, ref, i, window, batch_axis=None, data=None):
    aim, j = pursuit_target(ref, carry, state, params.pure_pursuit.distance, window)
    u = pure_pursuit_law(params.pure_pursuit, state, ref.states[aim], params.vehicle)
    return u, j.astype(jnp.int32), _time_lag(state, ref, i)


CONTROLLERS = {
    "clf": Law(init=_no_carry, act=_clf_act, uses_reference=False),
    "open_loop": Law(init=_no_carry, act=_open_loop_act, uses_reference=True),
    "mclf": Law(init=lookahead_init, act=_tracker_act(None), uses_reference=True),
    "mclf_paper": Law(init=lookahead_init, act=_tracker_act(PAPER), uses_reference=True),
    "tvlqr": Law(init=_no_carry, act=_tvlqr_act, uses_reference=True, prepare=_tvlqr_prepare),
    "vector_field": Law(init=_no_carry, act=_vector_field_act, uses_reference=False),
    "pure_pursuit": Law(init=_pure_pursuit_init, act=_pure_pursuit_act, uses_reference=True),
    "kanayama_v": Law(init=_no_carry, act=_kanayama_v_act, uses_reference=True,
                             commands_speed=True),
}

def lookup(controller):
    """The `Law` of a built-in name, a user's `Controller`, or a `Law` (returned as is)."""
    if isinstance(controller, Law):
        return controller
    if isinstance(controller, Controller):
        return law_of(controller)
    if isinstance(controller, str) and controller in CONTROLLERS:
        return CONTROLLERS[controller]
    raise ValueError(f"controller = {controller!r}: must be one of {sorted(CONTROLLERS)} or a "
                     "dubins_jax.Controller")


__all__ = [
    "CONTROLLERS", "Controller", "Law", "Observation", "check_gains", "law_of", "lookup", "ClfGains", "TrackerGains", "CORRECTED", "PAPER", "kbar",
    "loiter_clf", "lyapunov", "lyapunov_rate", "escape_time", "top_rate", "open_loop",
    "tracking_law", "KanayamaGains", "kanayama_speed", "TvlqrGains", "riccati_gains", "tvlqr_gains",
    "tvlqr_law", "VectorFieldGains", "vector_field_law", "PurePursuitGains", "pure_pursuit_law",
    "pursuit_target",
]
