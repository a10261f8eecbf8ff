"""The estimators by name: `METHODS` and `estimate(method, ...)`, what `dubins-jax failure
--method` takes.

    auto    `auto.auto`: screening, falsify, several subset runs and defensive importance
            sampling, cross-checked; the default, and the one to use on an unknown case.
    mc      plain Monte Carlo (`estimators.monte_carlo`): no assumption at all.
    is      importance sampling around falsify's design points, with a nominal share.
    ce      the cross-entropy method.
    subset  subset simulation, as `RUNS` independent runs.
"""

from __future__ import annotations

from .auto_estimate import auto
from .estimators import RUNS, Estimate, cross_entropy, importance_sampling, monte_carlo, subset_simulation
from .limit_state import LimitState

METHODS = ("auto", "mc", "is", "ce", "subset")


def estimate(method: str, ls: LimitState, key, budget: int, **kw) -> Estimate:
    """Dispatch on `method` (one of `METHODS`) with a total rollout `budget`.

    subset runs R = `RUNS` independent runs (unless runs is given), each with
    N = budget/(R·(1 + 0.9·L)) per level, L = 8 levels planned (enough for p ≈ 1e-8 at
    p₀ = 0.1), rounded down to a multiple of 10, unless n_per_level is given.
    """
    if method == "auto":
        return auto(ls, key, budget, **kw)
    if method == "mc":
        return monte_carlo(ls, key, budget, **kw)
    if method == "is":
        return importance_sampling(ls, key, budget, **kw)
    if method == "ce":
        kw.setdefault("n_per_level", max(100, budget // 20))
        return cross_entropy(ls, key, budget, **kw)
    if method == "subset":
        runs = int(kw.setdefault("runs", RUNS))
        if "n_per_level" not in kw:
            kw["n_per_level"] = max(100, int(budget / runs / (1 + 0.9 * 8)) // 10 * 10)
        return subset_simulation(ls, key, budget=budget, **kw)
    raise ValueError(f"--method = {method!r}: must be one of {', '.join(METHODS)}")


__all__ = ["METHODS", "estimate"]
