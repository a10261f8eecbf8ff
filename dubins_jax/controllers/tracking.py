"""Kanayama-style trajectory-tracking law (Section V, "modified CLF").

Notation: vehicle state s = (x, y, θ), reference pose s_ref = (x_r, y_r, θ_r), both (3,);
error coordinates (x̃, ỹ, θe) = (R(θ)(p − p_ref), wrap(θ − θ_r)) (vehicle minus reference).

    u = clip(u_ref − v (K_y ỹ + σ K_θ sin θe))

σ = +1 is Kanayama's law (Kanayama et al., "A stable tracking control method for an
autonomous mobile robot", ICRA 1990) rewritten in these coordinates; at v = 1 it is
u = u_ref − 2ỹ − sin θe with the default gains.  The paper prints + sin θe, i.e.
σ = −1 ("paper"): linearised on a straight reference that is stable only when
K_θ > K_y·x̃, so only while the aim point is at least K_θ/K_y ahead.
With V = ½(x̃² + ỹ²) + (1 − cos θe)/K_y one gets
V̇ = −x_e(1 − cos θe) − (K_θ/K_y) sin² θe (x_e = −x̃): the along-track error is
uncontrolled at constant speed, hence the lookahead rule in `reference`.

`kanayama_speed` is the other half of Kanayama's law, for a vehicle with speed authority
(the relaxed model): v = v_ref cos θe + K_x x_e, which controls the along-track error.
"""

from __future__ import annotations

from typing import NamedTuple

import jax.numpy as jnp

from ..dynamics import Vehicle, clip_rate, sincos
from ..frames import error_coordinates
from ..reference import lookahead_init, lookahead_target, pose_at, time_index
from .contract import Controller

CORRECTED = 1.0
PAPER = -1.0


class TrackerGains(NamedTuple):
    """Gains of the tracking law and of the lookahead rule.

    Attributes:
        k_y: cross-track gain K_y > 0.
        k_theta: heading gain K_θ > 0.
        heading_sign: σ, +1 corrected (default) or −1 as printed in the paper.
        lookahead: k ≥ 0, reference steps to look ahead until "close" (int).
        closeness: distance to the nearest reference point that counts as close (> 0).
    """

    k_y: float = 2.0
    k_theta: float = 1.0
    heading_sign: float = CORRECTED
    lookahead: int = 5
    closeness: float = 0.25


class KanayamaGains(NamedTuple):
    """Gains of Kanayama's full law (`kanayama_v`: the speed law and the rate law).

    Attributes:
        k_x: along-track gain K_x > 0 of the speed law.
        k_y: cross-track gain K_y > 0 of the rate law.
        k_theta: heading gain K_θ > 0 of the rate law.
    """

    k_x: float = 1.0
    k_y: float = 2.0
    k_theta: float = 1.0


def tracking_law(gains: TrackerGains, state, ref_pose, u_ref, vehicle: Vehicle, speed=None):
    """u = clip(u_ref − v (K_y ỹ + σ K_θ sin θe)).

    Args:
        gains: `TrackerGains`.
        state: (3,) vehicle state.
        ref_pose: (3,) reference pose to aim at.
        u_ref: scalar feed-forward yaw rate.
        vehicle: the vehicle (v = its nominal speed, the reference's speed).
        speed: the commanded speed, which sets the turn limit speed/r (default v).

    Returns:
        scalar yaw rate in [−u_max, u_max].
    """
    e = error_coordinates(state, ref_pose)
    sin_e = sincos(state[2] - ref_pose[2])[0]  # = sin θe: sin is 2π-periodic, no wrap needed
    fb = gains.k_y * e[1] + gains.heading_sign * gains.k_theta * sin_e
    return clip_rate(u_ref - vehicle.speed * fb, vehicle, speed)


def kanayama_speed(gains: KanayamaGains, state, ref_pose, vehicle: Vehicle):
    """Kanayama's speed law v = clip(v_ref cos θe + K_x x_e, v_min, v_max) (scalar).

    x_e = −x̃ is the along-track error, reference minus vehicle (positive when the
    reference is ahead); v_ref is the nominal speed the reference was planned at.
    Without speed authority the range is [v, v] and the law returns v.
    """
    e = error_coordinates(state, ref_pose)
    cos_e = sincos(state[2] - ref_pose[2])[1]
    lo, hi = vehicle.speed_range()
    return jnp.clip(vehicle.speed * cos_e - gains.k_x * e[0], lo, hi)


def _tracker(sign):
    """The lookahead tracker's `act` with the heading sign σ = `sign` (None: the gains')."""

    def act(gains: TrackerGains, obs, carry):
        if sign is not None:
            gains = gains._replace(heading_sign=sign)
        target, carry = lookahead_target(
            obs.ref, carry, obs.state, obs.i, gains.lookahead, gains.closeness, obs.window, obs.batch_axis
        )
        return tracking_law(gains, obs.state, target.pose, target.u_ref, obs.vehicle), carry

    return act


def _tracker_lag(gains, obs, carry):
    """x̃ against the synchronous point: states[i] before the switch, states[j] after it (the
    carry `act` returned holds j + 1 once close)."""
    m = obs.ref.states.shape[0]
    sync = jnp.clip(jnp.where(carry.close, carry.j - 1, obs.i), 0, m - 1)
    return error_coordinates(obs.state, pose_at(obs.ref, sync))[0]


def _kanayama_v_act(gains: KanayamaGains, obs, carry):
    # Kanayama's full law on the time-indexed reference (no lookahead rule: the speed law
    # is what removes the along-track error, so the schedule is not re-based at a switch).
    k = time_index(obs.ref, obs.i)
    rate_gains = TrackerGains(gains.k_y, gains.k_theta, CORRECTED)
    v = kanayama_speed(gains, obs.state, obs.ref.states[k], obs.vehicle)
    u = tracking_law(rate_gains, obs.state, obs.ref.states[k], obs.ref.controls[k], obs.vehicle, speed=v)
    return (u, v), carry


MCLF = Controller(
    act=_tracker(None),
    gains=TrackerGains(),
    init=lookahead_init,
    name="mclf",
    uses_reference=True,
    clipped=True,
    lag=_tracker_lag,
)
"""The Robust mCLF: Kanayama tracking of the plan with the lookahead rule (corrected sign)."""

MCLF_PAPER = Controller(
    act=_tracker(PAPER),
    gains=TrackerGains(heading_sign=PAPER),
    init=lookahead_init,
    name="mclf_paper",
    uses_reference=True,
    clipped=True,
    lag=_tracker_lag,
)
"""The same tracker with the heading sign as printed in the paper (σ = −1, always)."""

KANAYAMA_V = Controller(
    act=_kanayama_v_act,
    gains=KanayamaGains(),
    name="kanayama_v",
    uses_reference=True,
    commands_speed=True,
    clipped=True,
    carry_command=True,  # its law costs more than the step: 1.4x faster carried, the same bits
)
"""Kanayama's full law (v, ω) on the time-indexed plan: needs speed authority to use v."""
