"""Robustness objectives of a batch of rollouts: each smooth one paired with its exact one.

Notation: S samples, H steps of dt, states s_0..s_H of each sample, (S, H+1, 3); applied
rates u_0..u_{H−1}, (S, H); band B = {| ‖p − c‖ − R | ≤ δ}; band error
e_i = | ‖p_i − c‖ − R | − δ (≤ 0 inside B), (S, H+1); temperature τ (m); T = H·dt.
Every objective is a loss (lower is better).

    name     exact (from `Metrics`)                    smooth (from the trajectory)
    capture  miss rate 1 − mean[s_H ∈ B]               mean softplus(e_H/τ) / ln 2
    cost     mean(t_reach + ∫u² dt up to the band)     mean Σ_i w_i (dt + u_i² dt)
    cvar     CVaR_α of the final error, or of t_reach  the same CVaR, Rockafellar–Uryasev
             (t_reach of a sample never reached = T)   form smoothed with a softplus

The soft "not yet in B after state i" is w_i = Π_{j≤i} σ(e_j/τ): as τ → 0 it is the
indicator the metrics use, so Σ_i w_i dt → t_reach (T if never) and Σ_i w_i u_i² dt →
control_cost.  softplus(e/τ)/ln 2 is a smooth upper bound of the miss indicator 1[e ≥ 0]
whose gradient does not vanish far from the band (it pulls a sample that is not captured
towards B, with a weight that does not decay with its distance), where a sigmoid's would.

CVaR_α(L) = min_η η + E[(L − η)_+]/α, the mean of the worst α fraction of L.  Smooth:
(x)_+ → τ_L softplus(x/τ_L) and η* solved by bisection (mean σ((L − η*)/τ_L) = α); by
the envelope theorem the gradient is the partial one at η*, so η* is held fixed under
`jax.grad` (`stop_gradient`) and the result is still the exact derivative of the smooth
objective.  τ_L = τ for the final error (m); for the time to reach, 10 τ / v (s).

A non-finite rollout is data: it counts as not captured, of cost +inf, and as the worst
value of a CVaR.  Validation intervals: Wilson for the captured rate, bootstrap
percentile intervals (2,000 resamples) for a mean or a CVaR.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from ..statistics import wilson_interval

OBJECTIVES = ("capture", "cost", "cvar")
CVAR_OF = ("final_error", "t_reach")
DEFAULT_ALPHA = 0.1
_BISECTION_STEPS = 100  # halvings of the bracket of η*: past round-off in float64


class Settings(NamedTuple):
    """What an objective needs besides the rollouts (hashable: a static jit argument).

    Attributes:
        objective: one of `OBJECTIVES`.
        alpha: the CVaR level α ∈ (0, 1) (cvar only).
        cvar_of: "final_error" or "t_reach" (cvar only).
        temperature: τ in m (> 0).
    """

    objective: str = "capture"
    alpha: float = DEFAULT_ALPHA
    cvar_of: str = "final_error"
    temperature: float = 0.05


def band_error(states, orbit, delta):
    """e = | ‖p − c‖ − R | − δ of states (..., 3), shape (...)."""
    c = jnp.asarray(orbit.center, states.dtype)
    dx, dy = states[..., 0] - c[0], states[..., 1] - c[1]
    return jnp.abs(jnp.sqrt(dx * dx + dy * dy) - orbit.radius) - delta


def soft_outside(states, orbit, delta, tau):
    """w (S, H): the soft "not yet in the band" after states 0..i, i < H (see module doc)."""
    e = band_error(states[:, :-1], orbit, delta)
    return jnp.exp(jnp.cumsum(jax.nn.log_sigmoid(e / tau), axis=1))


def soft_reach_time(states, orbit, delta, dt, tau):
    """Smooth t_reach (S,): Σ_i w_i dt, equal to the horizon T for a sample never reached."""
    return dt * jnp.sum(soft_outside(states, orbit, delta, tau), axis=1)


def soft_cost_to_reach(states, controls, orbit, delta, dt, tau):
    """Smooth control cost up to the band (S,): Σ_i w_i u_i² dt."""
    return jnp.sum(soft_outside(states, orbit, delta, tau) * controls * controls * dt, axis=1)


def smooth_cvar(values, alpha, tau):
    """Softplus-smoothed Rockafellar–Uryasev CVaR_α of `values` (S,) (scalar; see module doc)."""
    v = jax.lax.stop_gradient(values)
    lo, hi = jnp.min(v) - 40.0 * tau, jnp.max(v) + 40.0 * tau

    def halve(_, b):
        lo, hi = b
        mid = 0.5 * (lo + hi)
        above = jnp.mean(jax.nn.sigmoid((v - mid) / tau)) > alpha  # η* lies above mid
        return jnp.where(above, mid, lo), jnp.where(above, hi, mid)

    lo, hi = jax.lax.fori_loop(0, _BISECTION_STEPS, halve, (lo, hi))
    eta = jax.lax.stop_gradient(0.5 * (lo + hi))
    return eta + tau * jnp.mean(jax.nn.softplus((values - eta) / tau)) / alpha


def cvar(values, alpha):
    """Exact CVaR_α of `values` (S,): min_η η + mean((L − η)_+)/α, attained at the
    (1 − α) quantile (inverted CDF). NumPy or jnp."""
    xp = jnp if isinstance(values, jax.Array) else np
    s = xp.sort(values)
    n = s.shape[0]
    eta = s[max(0, math.ceil((1.0 - alpha) * n) - 1)]
    return eta + xp.mean(xp.maximum(values - eta, 0.0)) / alpha


def smooth_loss(settings: Settings, states, controls, params, n_steps: int):
    """The smooth objective of a batch (scalar; lower is better).

    Args:
        settings: `Settings`.
        states: (S, H+1, 3); controls: (S, H) applied rates (a rollout with keep_trajectory).
        params: the `SimParams` of the rollout (orbit, delta, dt, vehicle.speed).
        n_steps: H.
    """
    tau = settings.temperature
    orbit, delta, dt = params.orbit, params.delta, params.dt
    if settings.objective == "capture":
        e = band_error(states[:, -1], orbit, delta)
        return jnp.mean(jax.nn.softplus(e / tau)) / math.log(2.0)
    if settings.objective == "cost":
        w = soft_outside(states, orbit, delta, tau)
        return jnp.mean(jnp.sum(w * (1.0 + controls * controls), axis=1) * dt)
    if settings.objective == "cvar":
        if settings.cvar_of == "final_error":
            return smooth_cvar(band_error(states[:, -1], orbit, delta) + delta, settings.alpha, tau)
        t = soft_reach_time(states, orbit, delta, dt, tau)
        return smooth_cvar(t, settings.alpha, 10.0 * tau / params.vehicle.speed)
    raise ValueError(f"objective = {settings.objective!r}: must be one of {OBJECTIVES}")


def _per_sample(settings: Settings, metrics, horizon: float):
    """The exact per-sample quantity an objective averages or takes the tail of (S,)."""
    xp = jnp if isinstance(metrics["captured"], jax.Array) else np
    finite = xp.asarray(metrics["finite"], bool)
    if settings.objective == "capture":
        return xp.where(finite & xp.asarray(metrics["captured"], bool), 0.0, 1.0)
    t = xp.where(xp.asarray(metrics["reached"], bool), metrics["t_reach"], horizon)
    if settings.objective == "cost":
        return xp.where(finite, t + metrics["control_cost"], xp.inf)
    value = metrics["final_error"] if settings.cvar_of == "final_error" else t
    return xp.where(finite, value, xp.inf)


def exact_loss(settings: Settings, metrics, horizon: float):
    """The exact objective of a batch (scalar; lower is better).

    Args:
        metrics: name → (S,) arrays of `metrics.Metrics` (jnp or NumPy).
        horizon: T = H·dt, the t_reach of a sample never reached.
    """
    x = _per_sample(settings, metrics, horizon)
    if settings.objective == "cvar":
        return cvar(x, settings.alpha)
    return x.mean()


class Estimate(NamedTuple):
    """A validated value in the units a reader wants, with its 95% interval.

    Attributes:
        value, lo, hi: the estimate and its interval (captured rate for capture, so higher
            is better there; the mean or the CVaR otherwise, lower is better).
        n: samples.
        method: "wilson" or "bootstrap".
        higher_is_better: True for capture.
    """

    value: float
    lo: float
    hi: float
    n: int
    method: str
    higher_is_better: bool


def label(settings: Settings) -> str:
    """What `Estimate.value` is, in words."""
    return {
        "capture": "captured rate",
        "cost": "mean of t_reach + control cost (s + rad²/s)",
        "cvar": f"CVaR_{settings.alpha:g} of "
        f"{'the final error (m)' if settings.cvar_of == 'final_error' else 't_reach (s)'}",
    }[settings.objective]


def estimate(settings: Settings, metrics: dict, horizon: float, resamples: int = 2000, seed: int = 0) -> Estimate:
    """The validated value of one study's per-sample `metrics` (NumPy) with its interval."""
    x = np.asarray(_per_sample(settings, {k: np.asarray(v) for k, v in metrics.items()}, horizon), np.float64)
    n = x.shape[0]
    if settings.objective == "capture":
        k = int(n - x.sum())
        lo, hi = wilson_interval(k, n)
        return Estimate(k / n, lo, hi, n, "wilson", True)
    rng = np.random.default_rng(seed)
    batches = []
    for lo_i in range(0, resamples, 250):  # 250 resamples of n at a time: bounded memory
        idx = rng.integers(0, n, (min(250, resamples - lo_i), n))
        xs = x[idx]
        if settings.objective == "cost":
            batches.append(xs.mean(axis=1))
        else:
            batches.append(np.array([cvar(row, settings.alpha) for row in xs]))
    stats = np.concatenate(batches)
    value = float(x.mean() if settings.objective == "cost" else cvar(x, settings.alpha))
    with np.errstate(invalid="ignore"):
        lo, hi = np.quantile(stats, [0.025, 0.975])
    return Estimate(value, float(lo), float(hi), n, "bootstrap", False)


def paired_difference(
    settings: Settings, metrics_a: dict, metrics_b: dict, horizon: float, resamples: int = 2000, seed: int = 0
) -> Estimate:
    """The validated value of `metrics_a` minus that of `metrics_b`, both (N,) per-sample
    results on the same draws, with a paired bootstrap 95% interval (the same resampled
    samples for both, so that what the draws share cancels).  Units as `estimate`'s: for
    capture a difference of captured rates (positive: a captures more); otherwise a
    difference of means or CVaRs (negative: a is better)."""
    xa, xb = (
        np.asarray(_per_sample(settings, {k: np.asarray(v) for k, v in m.items()}, horizon), np.float64)
        for m in (metrics_a, metrics_b)
    )
    n = xa.shape[0]
    sign = -1.0 if settings.objective == "capture" else 1.0  # a miss rate, reported as a captured rate

    def stat(a, b):
        if settings.objective == "cvar":
            return cvar(a, settings.alpha) - cvar(b, settings.alpha)
        return sign * (a.mean() - b.mean())

    rng = np.random.default_rng(seed)
    stats: list[float] = []
    for lo_i in range(0, resamples, 250):
        idx = rng.integers(0, n, (min(250, resamples - lo_i), n))
        stats.extend(stat(xa[row], xb[row]) for row in idx)
    with np.errstate(invalid="ignore"):
        lo, hi = np.quantile(np.asarray(stats), [0.025, 0.975])
    return Estimate(float(stat(xa, xb)), float(lo), float(hi), n, "paired bootstrap", settings.objective == "capture")
