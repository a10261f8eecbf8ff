"""Failure specifications and their margins g, with g ≤ 0 exactly when the metric says "failed".

Notation: H steps of length dt, states s_0..s_H (shape (H+1, 3), batched (S, H+1, 3));
r_i = ‖p_i − c‖ − R the signed distance to the circle C, d_i = |r_i| − δ the band excess
(d_i ≤ 0 exactly when s_i is in the δ-band, the test `metrics.in_band` makes).

    spec            fails when (the boolean metric)                    margin's unit
    not_reached     never in the band (t_reach is NaN)                 s
    t_reach>T       reached later than T, or never                     s
    not_captured    s_H is outside the band (captured is False)        s
    final_error>E   | r_H | > E                                        m

A non-finite rollout counts as failed whatever the spec (`Metrics.finite` is False).

Each margin has two parts, both computed from the kept trajectory after the scan:
  * the **sign**, exact: the same comparisons the metrics make inside the scan (the same
    `orbit_distance`, the same float32 products i·dt), so g ≤ 0 exactly when the boolean
    metric says failed (`spec_failed`; a test checks both on thousands of samples);
  * the **value and its gradient**, smooth: a soft version of the event, informative far
    from the boundary, with the same sign almost everywhere. For the time specs it is a
    soft first-entry (or last-exit) time: with s_k = sigmoid(d_k / τ) the soft "still
    outside at step k",

        t_enter = dt · Σ_{i=1}^{H+1} Π_{k<i} s_k          (= t_reach; (H+1)·dt if never)
        t_leave = dt · Σ_{i=0}^{H} (1 − Π_{k≥i} (1 − s_k))  (≈ (last step outside + 1)·dt)

    and g = T − t_enter (t_reach>T; not_reached is T = H·dt) or g = H·dt − t_leave
    (not_captured). A soft-min of the band distance would be flat (g ≈ δ) on every
    trajectory that crosses the circle, with no gradient to follow; the soft time is not.
    final_error>E is smooth as it is: g = E − |r_H|.
    Where the soft value's sign disagrees with the exact sign (a band about one step wide
    at the boundary) the value is clamped to ±tiny, keeping the soft value's gradient
    (a straight-through estimate), so that g's sign is always the exact one.
"""

from __future__ import annotations

import math
import re
from typing import NamedTuple

import jax
import jax.numpy as jnp

from ..frames import orbit_distance

SPECS = ("not_captured", "not_reached", "t_reach>T", "final_error>E")
DEFAULT_TAU = 0.05  # m: the soft step's width, about one step of v·dt at v = 1, dt = 0.05


class Spec(NamedTuple):
    """A failure specification (hashable: a static argument of the jitted margins).

    Attributes:
        kind: "not_captured", "not_reached", "t_reach" or "final_error".
        threshold: T (s) for t_reach, E (m) for final_error, NaN otherwise; compared in the
            rollout's dtype (float32), as the metrics are.
        text: the spec as the user wrote it.
    """

    kind: str
    threshold: float
    text: str


def parse_spec(text: str) -> Spec:
    """Parse `not_captured`, `not_reached`, `t_reach>T` or `final_error>E` (T, E ≥ 0, finite).

    Raises:
        ValueError: one line naming the value and what is allowed.

    Example:
        >>> parse_spec("t_reach>18.5")
        Spec(kind='t_reach', threshold=18.5, text='t_reach>18.5')
    """
    t = str(text).strip().replace(" ", "")
    if t in ("not_captured", "not_reached"):
        return Spec(t, math.nan, t)
    m = re.fullmatch(r"(t_reach|final_error)>(.+)", t)
    if m:
        try:
            v = float(m.group(2))
        except ValueError:
            v = math.nan
        if math.isfinite(v) and v >= 0:
            return Spec(m.group(1), v, t)
    raise ValueError(
        f"--spec = {text!r}: must be one of not_captured, not_reached, t_reach>T (T in s), "
        "final_error>E (E in m), with T, E finite numbers ≥ 0"
    )


def spec_failed(spec: Spec, metrics, n_steps: int, dt):
    """The boolean metric of `spec`: which samples failed, from `Metrics` (any shape).

    Args:
        spec: the `Spec`.
        metrics: `Metrics` of a rollout (scalars or (S,)).
        n_steps: H (for not_reached: never reached within H steps).
        dt: the step (the dtype of t_reach).

    Returns:
        bool array of the metrics' shape.
    """
    if spec.kind == "not_reached":
        f = ~metrics.reached
    elif spec.kind == "not_captured":
        f = ~metrics.captured
    elif spec.kind == "t_reach":
        thr = jnp.asarray(spec.threshold, jnp.result_type(metrics.t_reach))
        f = ~metrics.reached | (metrics.t_reach > thr)
    elif spec.kind == "final_error":
        f = metrics.final_error > jnp.asarray(spec.threshold, jnp.result_type(metrics.final_error))
    else:
        raise ValueError(f"spec kind {spec.kind!r} is not one of {SPECS}")
    return f | ~metrics.finite


class Margin(NamedTuple):
    """A margin and the verdict it encodes (scalars; batched (S,)).

    Attributes:
        value: g, with g ≤ 0 exactly when `failed`; its gradient is the soft margin's.
        failed: the exact verdict (as `spec_failed` on the rollout's metrics).
        soft: the unclamped soft margin (for diagnosis).
    """

    value: jnp.ndarray
    failed: jnp.ndarray
    soft: jnp.ndarray


def _log_sigmoid(x):
    return -jax.nn.softplus(-x)


def trajectory_margin(spec: Spec, states, orbit, delta, dt, n_steps: int, tau: float = DEFAULT_TAU) -> Margin:
    """The margin g of one kept trajectory (see the module notes).

    Args:
        spec: the failure `Spec` (static).
        states: (H+1, 3) states s_0..s_H of `rollout(..., keep_trajectory=True)`.
        orbit, delta, dt: as in `SimParams` (traced).
        n_steps: H (static).
        tau: width of the soft step in m (static).

    Returns:
        `Margin` of scalars. vmap it for a batch.
    """
    dtype = states.dtype
    r = orbit_distance(states.T, orbit)  # (H+1,) the metrics' own distance
    inb = jnp.abs(r) <= delta  # exactly `metrics.in_band`
    finite = jnp.all(jnp.isfinite(states)) & jnp.isfinite(jnp.abs(r[-1]))
    idx = jnp.arange(n_steps + 1, dtype=jnp.int32)
    times = idx * jnp.asarray(dt, dtype)  # float32, as reach_index * dt in the metrics
    # soft "outside the band"; a non-finite state counts as far outside
    d = jnp.where(jnp.isfinite(r), jnp.abs(r) - delta, jnp.asarray(1e3, dtype))
    log_out = _log_sigmoid(d / tau)
    horizon = n_steps * jnp.asarray(dt, dtype)

    if spec.kind in ("t_reach", "not_reached"):
        thr = horizon if spec.kind == "not_reached" else jnp.asarray(spec.threshold, dtype)
        # exact: failed unless some state s_i with i·dt ≤ T (i ≤ H) is in the band
        failed = ~jnp.any(inb & (times <= thr))
        survive = jnp.exp(jnp.cumsum(log_out))  # Π_{k≤i} s_k, i = 0..H
        t_enter = dt * (1.0 + jnp.sum(survive))  # Σ_{i=1}^{H+1} Π_{k<i} s_k = 1 + Σ_{i=0}^{H} Π_{k≤i}
        soft = thr - t_enter
    elif spec.kind == "not_captured":
        failed = ~inb[-1]
        log_in = _log_sigmoid(-d / tau)
        stay = jnp.exp(jnp.cumsum(log_in[::-1])[::-1])  # Π_{k≥i} (1 − s_k)
        t_leave = dt * jnp.sum(1.0 - stay)
        soft = horizon - t_leave
    elif spec.kind == "final_error":
        e = jnp.asarray(spec.threshold, dtype)
        failed = ~(jnp.abs(r[-1]) <= e)
        soft = e - jnp.where(jnp.isfinite(r[-1]), jnp.abs(r[-1]), jnp.asarray(1e3, dtype))
    else:
        raise ValueError(f"spec kind {spec.kind!r} is not one of {SPECS}")
    failed = failed | ~finite
    soft = jnp.where(jnp.isfinite(soft), soft, jnp.asarray(-1e3, dtype))
    hard = _exact_sign(soft, failed)
    # hard's value exactly (x − x is exactly 0), the soft margin's gradient
    value = jax.lax.stop_gradient(hard) + (soft - jax.lax.stop_gradient(soft))
    return Margin(value=value, failed=failed, soft=soft)


def _exact_sign(soft, failed):
    """The soft margin clamped to ±tiny where its sign disagrees with the exact verdict."""
    tiny = jnp.asarray(jnp.finfo(soft.dtype).tiny, soft.dtype)
    return jnp.where(failed, jnp.minimum(soft, -tiny), jnp.maximum(soft, tiny))


def metrics_margin(spec: Spec, metrics, n_steps: int, dt):
    """The value of `trajectory_margin` from a rollout's `Metrics` alone, for `final_error>E`.

    g = E − final_error (−1e3 where the rollout is not finite), clamped to the sign of
    `spec_failed`: the same numbers `trajectory_margin` computes from the kept s_H, since
    `final_error` is that |r_H|, so a metrics-only rollout gives g without its (S, H+1, 3)
    trajectories.  The time specs need the whole trajectory for their soft value.

    Args:
        spec: a `final_error` `Spec`.
        metrics: `Metrics` (any shape).
        n_steps, dt: as in `spec_failed`.

    Returns:
        g of the metrics' shape (no useful gradient: the value only).

    Raises:
        ValueError: for a spec other than final_error.
    """
    if spec.kind != "final_error":
        raise ValueError(f"metrics_margin: spec {spec.text!r} needs the trajectory (only final_error>E does not)")
    fe = metrics.final_error
    dtype = fe.dtype
    failed = spec_failed(spec, metrics, n_steps, dt)
    soft = jnp.asarray(spec.threshold, dtype) - jnp.where(jnp.isfinite(fe), fe, jnp.asarray(1e3, dtype))
    soft = jnp.where(jnp.isfinite(soft), soft, jnp.asarray(-1e3, dtype))
    return _exact_sign(soft, failed)


def batch_margin(spec: Spec, states, orbit, delta, dt, n_steps: int, tau: float = DEFAULT_TAU) -> Margin:
    """`trajectory_margin` over a batch: states (S, H+1, 3) → `Margin` of (S,) arrays."""
    return jax.vmap(lambda s: trajectory_margin(spec, s, orbit, delta, dt, n_steps, tau))(states)


__all__ = [
    "SPECS",
    "DEFAULT_TAU",
    "Spec",
    "parse_spec",
    "spec_failed",
    "Margin",
    "trajectory_margin",
    "batch_margin",
    "metrics_margin",
]
