"""Summary statistics of per-sample metrics (NumPy; runs after the rollouts).

Rates get Wilson 95% score intervals; each metric gets its median, p05 and p95 over
the finite samples (`finite_samples`) where it is finite (t_reach over reached samples,
t_capture over captured ones), NaN when there are none: a run whose samples all diverged
has no cost or error quantiles, and its finite_rate is 0.
"""

from __future__ import annotations

import math

import numpy as np

RATE_METRICS = ("reached", "captured", "finite")
VALUE_METRICS = ("t_reach", "control_cost", "t_capture", "final_error", "lag")
QUANTILES = {"p05": 0.05, "median": 0.5, "p95": 0.95}


def wilson_interval(k: int, n: int, z: float = 1.959963984540054):
    """Wilson score interval (lo, hi) for k successes out of n (n > 0)."""
    if n <= 0:
        return (math.nan, math.nan)
    p = k / n
    denom = 1.0 + z * z / n
    centre = (p + z * z / (2 * n)) / denom
    half = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / denom
    # At k = 0 and k = n the bounds are exactly 0 and 1; say so rather than round.
    lo = 0.0 if k == 0 else max(0.0, centre - half)
    hi = 1.0 if k == n else min(1.0, centre + half)
    return (lo, hi)


def finite_samples(metrics: dict) -> np.ndarray:
    """(S,) bool: the samples whose rollout stayed finite, with a finite final error (a
    results file written before the rollout's flag included the final error is read the
    same way)."""
    ok = np.ones(np.asarray(metrics["reached"]).shape[0], bool)
    if "finite" in metrics:
        ok &= np.asarray(metrics["finite"], bool)
    if "final_error" in metrics:
        ok &= np.isfinite(np.asarray(metrics["final_error"], np.float64))
    return ok


def summarize(metrics: dict) -> dict:
    """Summary attributes of one controller's per-sample metrics.

    Args:
        metrics: name → (S,) array, with the names of `metrics.Metrics`.

    Returns:
        flat dict: n, <rate>_rate, <rate>_rate_lo, <rate>_rate_hi for reached, captured
        and finite, and <metric>_<median|p05|p95> for each value metric present.
    """
    n = int(np.asarray(metrics["reached"]).shape[0])
    out: dict[str, float] = {"n": n}
    ok = finite_samples(metrics)
    for name in RATE_METRICS:
        if name in metrics:
            k = int(np.sum(ok if name == "finite" else np.asarray(metrics[name], bool)))
            lo, hi = wilson_interval(k, n)
            out[f"{name}_rate"] = k / n
            out[f"{name}_rate_lo"] = lo
            out[f"{name}_rate_hi"] = hi
    for name in VALUE_METRICS:
        if name not in metrics:
            continue
        v = np.asarray(metrics[name], np.float64)
        v = v[np.isfinite(v) & ok]
        for label, q in QUANTILES.items():
            out[f"{name}_{label}"] = float(np.quantile(v, q)) if v.size else math.nan
    return out
