"""Metrics accumulated inside the rollout's scan (no (samples × steps) array).

Notation: H steps of length dt, states s_0..s_H; band B = {| ‖p − c‖ − R | ≤ δ}.

    t_reach      first t = i·dt with s_i ∈ B, NaN if never;            reached = t_reach finite
    control_cost Σ u_i² dt over steps i < i_reach (the whole horizon if never reached)
    t_capture    time from which s stays in B up to s_H, NaN if s_H ∉ B;  captured
    final_error  | ‖p_H − c‖ − R |
    lag          mean |x̃| against the synchronous reference point over the steps whose end
                 state lies in the last quarter of the horizon (NaN for controllers
                 without a reference)
    finite       no state became inf/NaN and final_error is finite (failure is data: nothing
                 raises).  The states are checked on s_0 and
                 s_H only: a non-finite component stays non-finite under the step
                 (NaN + x = NaN, inf + finite = inf, and x, y, θ each add a term to
                 themselves), so s_H is finite exactly when every s_i was.  A per-step
                 check cost 15% of the CLF's step.
"""

from __future__ import annotations

from typing import NamedTuple

import jax.numpy as jnp

from .frames import Orbit, orbit_distance


class Metrics(NamedTuple):
    """Per-sample results of one rollout (scalars; batched: (S,))."""

    t_reach: jnp.ndarray
    control_cost: jnp.ndarray
    reached: jnp.ndarray
    t_capture: jnp.ndarray
    captured: jnp.ndarray
    final_error: jnp.ndarray
    lag: jnp.ndarray
    finite: jnp.ndarray


METRIC_NAMES = Metrics._fields


class MetricsCarry(NamedTuple):
    """Running sums and indices carried through the scan."""

    reach_index: jnp.ndarray  # int32, -1 until reached
    last_out: jnp.ndarray  # int32, index of the last state outside the band, -1 if none
    cost: jnp.ndarray
    lag_sum: jnp.ndarray
    lag_count: jnp.ndarray
    finite: jnp.ndarray


def _all_finite(state):
    return jnp.isfinite(state[0]) & jnp.isfinite(state[1]) & jnp.isfinite(state[2])


def in_band(state, orbit: Orbit, delta):
    """Whether | ‖p − c‖ − R | ≤ δ (bool scalar)."""
    return jnp.abs(orbit_distance(state, orbit)) <= delta


def metrics_init(s0, orbit: Orbit, delta) -> MetricsCarry:
    """The carry before the first step, with s_0 already checked against the band."""
    return band_update(metrics_unseen(s0), 0, s0, orbit, delta)


def metrics_update(m: MetricsCarry, i, s_next, u, lag_error, orbit: Orbit, delta, dt, n_steps: int) -> MetricsCarry:
    """Account for step i (from s_i to s_next = s_{i+1} under the applied rate u): its cost
    and lag (`step_update`), then s_{i+1}'s place in the band (`band_update`)."""
    return band_update(step_update(m, i, u, lag_error, dt, n_steps), i + 1, s_next, orbit, delta)


def metrics_unseen(s0) -> MetricsCarry:
    """The carry before any state is accounted for (`band_update` of s_0 at index 0 then gives
    `metrics_init`'s carry, bitwise)."""
    zero = jnp.zeros((), s0.dtype)
    none = jnp.asarray(-1, jnp.int32)
    return MetricsCarry(
        reach_index=none, last_out=none, cost=zero, lag_sum=zero, lag_count=zero, finite=_all_finite(s0)
    )


def band_update(m: MetricsCarry, index, state, orbit: Orbit, delta) -> MetricsCarry:
    """Account for s_index's place in the band: the reach and last-outside indices alone.

    With `step_update` it makes `metrics_update`.  The rollout accounts for s_i at the start of
    step i, from the carried state, so that the band test reads the state the step has already
    written instead of recomputing it (on a CPU, XLA recomputes a step's elementwise work in
    every fusion that needs it)."""
    inb = in_band(state, orbit, delta)
    return m._replace(
        reach_index=jnp.where((m.reach_index < 0) & inb, index, m.reach_index).astype(jnp.int32),
        last_out=jnp.where(inb, m.last_out, index).astype(jnp.int32),
    )


def step_update(m: MetricsCarry, i, u, lag_error, dt, n_steps: int) -> MetricsCarry:
    """Account for step i's control cost and lag (the rest of `metrics_update`, see `band_update`):
    the cost counts while s_0..s_i are all outside the band."""
    not_yet = m.reach_index < 0
    in_last_quarter = (i + 1) > (n_steps - n_steps // 4)
    return m._replace(
        cost=m.cost + jnp.where(not_yet, u * u * dt, 0.0),
        lag_sum=m.lag_sum + jnp.where(in_last_quarter, jnp.abs(lag_error), 0.0),
        lag_count=m.lag_count + jnp.where(in_last_quarter, 1.0, 0.0),
    )


def metrics_finalize(m: MetricsCarry, s_final, orbit: Orbit, delta, dt, n_steps: int) -> Metrics:
    """Turn the carry into `Metrics` at the horizon."""
    nan = jnp.asarray(jnp.nan, s_final.dtype)
    reached = m.reach_index >= 0
    captured = m.last_out < n_steps
    final_error = jnp.abs(orbit_distance(s_final, orbit))
    return Metrics(
        t_reach=jnp.where(reached, m.reach_index * dt, nan),
        control_cost=m.cost,
        reached=reached,
        t_capture=jnp.where(captured, (m.last_out + 1) * dt, nan),
        captured=captured,
        final_error=final_error,
        lag=jnp.where(m.lag_count > 0, m.lag_sum / jnp.maximum(m.lag_count, 1.0), nan),
        # A finite but huge final state (a start at 1e30) has an infinite distance to C in
        # float32: that sample is not finite either.
        finite=m.finite & _all_finite(s_final) & jnp.isfinite(final_error),
    )
