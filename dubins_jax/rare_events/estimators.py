"""Failure probabilities p = P(g(z) ≤ 0), z ~ N(0, I_D), far below 1/samples.

Notation: z (n, D) rows of standard-normal disturbance vectors, g (n,) their margins
(`limit_state`), 1_F = [g ≤ 0]; φ the standard-normal density; n the rollouts spent.

    mc      plain Monte Carlo: p̂ = mean 1_F, a Wilson 95% interval (exact coverage
            within a few % for any p, including k = 0 failures).
    is      importance sampling from a mixture of N(z*_j, I) around the design points z*_j
            of `falsify` (one per distinct failure mode), weights w = φ(z)/q(z); the
            rollouts of falsify are counted. The interval is the normal one, p̂ ± 1.96·sd,
            valid when the weighted failures are many (their effective number, `ess`, is
            reported) and when q covers every failure mode that matters: a mode falsify
            missed is missed by the estimate too, silently.
    ce      the cross-entropy method: a Gaussian N(μ, I) whose mean is adapted level by
            level (the ρ = 0.1 quantile of g as the intermediate threshold) until ρ·n
            samples fail, then importance sampling from it with the remaining budget (its
            interval as for is). The covariance stays I: an adapted D × D (or diagonal)
            covariance from a few hundred elite samples would be noise in D = hundreds;
            for the same reason the elites' likelihood ratios are tempered (w^t, t ≤ 1,
            until their effective number is half the elites) in the mean's update. The
            adaptation is then not the exact CE update, but the final estimate is unbiased
            whatever μ is: it uses the exact ratios of the final N(μ, I).
    subset  subset simulation (Au & Beck 2001): levels b_1 > b_2 > … > 0, each the
            p₀-quantile of g among N samples conditional on the level before, so
            p = Π P(g ≤ b_{j+1} | g ≤ b_j); the conditional samples come from N·p₀
            Markov chains of length 1/p₀ started at the seeds, with preconditioned
            Crank–Nicolson moves z' = ρ z + √(1 − ρ²) ξ (reversible for N(0, I), so the
            move is accepted exactly when g(z') ≤ b_j, in any dimension). The scale
            σ = √(1 − ρ²) is adapted towards 44% acceptance (Papaioannou et al. 2015). The
            CoV is Au & Beck's: δ_j² = (1 − p_j)/(N p_j)·(1 + γ_j), with γ_j from the
            indicator's autocorrelation along the chains, δ² = Σ δ_j² (levels taken as
            uncorrelated; `cov_upper` = Σ δ_j if they were fully correlated); the
            interval is log-normal with that CoV. The estimate has a bias of O(1/N).

Every estimator returns an `Estimate`; rollouts count every rollout spent.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np

from ..statistics import wilson_interval
from .falsification import Falsification, FalsifyOptions, design_points, falsify
from .host_rng import rng
from .limit_state import LimitState
from .trust import chi2_quantile, log_sd, lognormal_interval, spread_statistic, t975, weighted_checks

Z95 = 1.959963984540054
KEEP_SAMPLES = 10_000  # rows of final-level samples an `Estimate` keeps
DEFENSIVE = 0.1  # importance sampling's share of plain N(0, I) samples
MC_MIN_FAILURES = 10  # plain Monte Carlo's failures below which p̂ is not trusted
RUNS = 4  # independent subset-simulation runs of `estimate("subset", ...)`


class Estimate(NamedTuple):
    """A failure probability and what it cost.

    Attributes:
        p: the estimate p̂.
        ci: (lo, hi) 95% interval.
        cov: coefficient of variation sd(p̂)/p̂ (inf when p̂ = 0).
        rollouts: rollouts spent (falsify's value-and-gradient rows at their cost).
        method: "mc", "is", "ce" or "subset".
        samples: (k, D) final-level samples (mc: its failures; is and ce: the last draw;
            subset: the last level), at most `KEEP_SAMPLES` rows.
        g: (k,) their margins.
        weights: (k,) their likelihood ratios φ/q (ones for mc and subset).
        info: method-specific details (levels, thresholds, acceptance, ess, design points).
        trusted: whether the interval can be believed: False when a diagnostic says that it
            cannot (too few effective weighted failures, runs that disagree beyond their
            intervals, no convergence); `diagnostics` says why.
        diagnostics: one sentence per finding, reasons for `trusted` False first.
    """

    p: float
    ci: tuple
    cov: float
    rollouts: float
    method: str
    samples: np.ndarray
    g: np.ndarray
    weights: np.ndarray
    info: dict
    trusted: bool = True
    diagnostics: tuple = ()

    def line(self) -> str:
        """`p_fail = p  [lo, hi]  cov c  (n rollouts, method)`."""
        text = (
            f"p_fail = {self.p:.3e}  [{self.ci[0]:.3e}, {self.ci[1]:.3e}]  cov {self.cov:.3f}  "
            f"({int(round(self.rollouts))} rollouts, {self.method})"
        )
        if self.info.get("converged") is False:
            text += (
                f"  NOT CONVERGED: no failure after {len(self.info['thresholds'])} levels "
                "(its levels say p < p0^levels, which bounds nothing; more --budget, or is with --screen)"
            )
        if not self.trusted:
            text += "  UNTRUSTED: " + "; ".join(self.diagnostics)
        return text


def fold(key, i: int):
    """fold_in(key, i) on the host (a named subkey per chunk or level, without a compilation)."""
    return np.asarray(rng(key).integers(0, 2**32, 2, dtype=np.uint64) ^ np.uint64(i * 0x9E3779B1 % 2**32), np.uint32)


def _normal(key, n: int, dim: int) -> np.ndarray:
    return rng(key).standard_normal((n, dim))


def _chunks(total: int, chunk: int):
    lo = 0
    while lo < total:
        yield lo, min(chunk, total - lo)
        lo += chunk


# ---------------------------------------------------------------- mc


def monte_carlo(ls: LimitState, key, n: int, chunk: int = 16384, *, progress=None) -> Estimate:
    """Plain Monte Carlo with n rollouts: p̂ = k/n, a Wilson 95% interval.

    With `ls.failures` (a rollout's limit state) each chunk is drawn, rolled out without its
    trajectories and reduced on the device; only its count, its smallest failing ‖z‖ and its
    first failing rows come back, and the kept failures' g is `ls.g` of just those rows.
    Otherwise (an analytic limit state) z is drawn on the host and `ls.g` sees every row. The
    two paths draw different z from the same key.

    Sample i is the row drawn from fold_in(key, chunk index), so a run of n is the first n of
    a longer one only for equal `chunk`. `info` holds `failures` and `min_failure_norm`, the
    smallest ‖z‖ among the failures (the most likely failure plain sampling found; inf if
    none).

    Args:
        ls: the `LimitState`.
        key: a JAX PRNG key.
        n: rollouts.
        chunk: rows per batch (the memory bound: chunk × D draws at a time).
        progress: called as progress(done, n, failures) after each chunk, or None.

    Returns:
        `Estimate`; samples (≤ KEEP_SAMPLES, D) failures in draw order (on the device path the
        first `keep_rows(chunk)` of each chunk), g their margins, weights ones.

    Example:
        >>> from dubins_jax.rare_events import linear_limit_state
        >>> est = monte_carlo(linear_limit_state(2.0, 3), jax.random.PRNGKey(0), 100_000)
        >>> bool(est.ci[0] < 0.02275 < est.ci[1])
        True
    """
    n = int(n)
    say = progress or (lambda done, total, k: None)
    run = _mc_device if ls.failures is not None else _mc_host
    k, min_norm, z, g = run(ls, key, n, int(chunk), say)
    p = k / n
    lo, hi = wilson_interval(k, n)
    cov = math.sqrt((1 - p) / (n * p)) if k else math.inf
    # the Wilson interval holds for any k, but p̂ itself is only known to a factor of ~3 below
    # about ten failures: not trusted then (the interval is still the honest statement)
    reasons = (
        ()
        if k >= MC_MIN_FAILURES
        else (
            f"only {k} failures in {n} samples: the interval holds, p̂ itself is known only to a factor of "
            f"{hi / max(lo, p, 1e-300):.0f}"
            if k
            else f"no failure in {n} samples: only p < {hi:.2e} holds",
        )
    )
    return Estimate(
        p,
        (lo, hi),
        cov,
        float(n),
        "mc",
        z,
        g,
        np.ones(len(g)),
        {"failures": k, "min_failure_norm": min_norm},
        trusted=not reasons,
        diagnostics=reasons,
    )


def _mc_host(ls: LimitState, key, n: int, chunk: int, say):
    """(k, min ‖z‖, kept z, kept g) with z drawn on the host and g of every row."""
    k, kept_z, kept_g = 0, [], []
    min_norm, n_kept = math.inf, 0
    for c, (lo, m) in enumerate(_chunks(n, chunk)):
        z = _normal(fold(key, c), m, ls.dim)
        g = ls.g(z)
        f = g <= 0
        k += int(f.sum())
        if f.any():
            min_norm = min(min_norm, float(np.linalg.norm(z[f], axis=1).min()))
            take = max(0, min(int(f.sum()), KEEP_SAMPLES - n_kept))
            kept_z.append(z[f][:take])
            kept_g.append(g[f][:take])
            n_kept += take
        say(lo + m, n, k)
    z = np.concatenate(kept_z) if kept_z else np.zeros((0, ls.dim))
    g = np.concatenate(kept_g) if kept_g else np.zeros(0)
    return k, min_norm, z, g


def _mc_device(ls: LimitState, key, n: int, chunk: int, say):
    """(k, min ‖z‖, kept z, kept g) from `ls.failures`, chunk by chunk: every chunk has the
    full `chunk` rows (one compilation), of which the last one counts only the first m."""
    failures = ls.failures
    assert failures is not None
    k, kept = 0, []
    min_norm, n_kept = math.inf, 0
    for c, (lo, m) in enumerate(_chunks(n, chunk)):
        res = failures(key, c, chunk, m)
        kc = int(res.n_failed)
        k += kc
        if kc:
            min_norm = min(min_norm, float(res.min_norm))
            take = max(0, min(kc, len(res.row_index), KEEP_SAMPLES - n_kept))
            if take:
                kept.append(np.asarray(res.rows[:take], np.float64))
                n_kept += take
        say(lo + m, n, k)
    z = np.concatenate(kept) if kept else np.zeros((0, ls.dim))
    g = ls.g(z) if len(z) else np.zeros(0)
    return k, min_norm, z, g


# ---------------------------------------------------------------- is


def _mixture_log_ratio(z, means, log_w, scales=None):
    """log φ(z)/q(z) for q = Σ_j w_j N(μ_j, s_j² I) (s_j = 1 unless `scales` is given):
    −log Σ_j w_j exp(−D log s_j − ‖z − μ_j‖²/(2 s_j²) + ‖z‖²/2)."""
    if scales is None:
        a = z @ means.T - 0.5 * np.sum(means * means, axis=1)[None, :] + log_w[None, :]
    else:
        s2 = np.asarray(scales, np.float64) ** 2
        zz = np.sum(z * z, axis=1)[:, None]
        mm = np.sum(means * means, axis=1)[None, :]
        sq = zz - 2.0 * (z @ means.T) + mm  # ‖z − μ_j‖²
        a = -z.shape[1] * 0.5 * np.log(s2)[None, :] - sq / (2.0 * s2[None, :]) + 0.5 * zz + log_w[None, :]
    top = a.max(axis=1, keepdims=True)
    return -(top[:, 0] + np.log(np.exp(a - top).sum(axis=1)))


def _is_estimate(ls, key, n: int, means, log_w, chunk: int):
    """Sample n rows from the mixture Σ_j w_j N(μ_j, I) and return (p̂, sd, ess, z_kept,
    g_kept, w_kept, v, labels), v the failures' integrand values w·1_F and labels the mixture
    component each failure was drawn from (for `trust.weighted_checks`)."""
    s1 = s2 = 0.0
    kz, kg, kw, fv, fl = [], [], [], [], []
    n_kept = 0
    cum = np.cumsum(np.exp(log_w))
    for c, (_lo, m) in enumerate(_chunks(int(n), chunk)):
        kc, ku = fold(key, 2 * c), fold(key, 2 * c + 1)
        comp = np.searchsorted(cum, rng(ku).random(m) * cum[-1])
        comp = np.minimum(comp, len(means) - 1)
        z = means[comp] + _normal(kc, m, ls.dim)
        g = ls.g(z)
        lr = _mixture_log_ratio(z, means, log_w)
        w = np.exp(lr) * (g <= 0)
        fv.append(w[w > 0])
        fl.append(comp[w > 0])
        s1 += w.sum()
        s2 += (w * w).sum()
        take = max(0, min(m, KEEP_SAMPLES - n_kept))
        kz.append(z[:take])
        kg.append(g[:take])
        kw.append(np.exp(lr[:take]))
        n_kept += take
    p = s1 / n
    var = max(s2 / n - p * p, 0.0) / n
    ess = s1 * s1 / s2 if s2 > 0 else 0.0
    kept = (np.concatenate(kz), np.concatenate(kg), np.concatenate(kw))
    return p, math.sqrt(var), ess, *kept, np.concatenate(fv), np.concatenate(fl)


def _normal_ci(p, sd):
    return (max(0.0, p - Z95 * sd), p + Z95 * sd)


def importance_sampling(
    ls: LimitState,
    key,
    budget: int,
    falsification: Falsification | None = None,
    falsify_options: FalsifyOptions = FalsifyOptions(),
    chunk: int = 16384,
    defensive: float = DEFENSIVE,
) -> Estimate:
    """Importance sampling around the design point(s) of `falsify`, with a nominal component.

    The proposal is q = α₀·φ + (1 − α₀)·Σ_j w_j N(z*_j, I): the share α₀ = `defensive` of
    plain N(0, I) samples bounds every ratio, φ/q ≤ 1/α₀ (Hesterberg's defensive mixture),
    so that a failure region falsify missed enters the estimate at its plain-sampling rate
    instead of not at all, and shows in the diagnostics as a heavy weight.

    Args:
        ls: the `LimitState`.
        key: a JAX PRNG key (falsify's restarts and the samples).
        budget: rollouts in all, falsify's included (falsify runs first unless given).
        falsification: a finished `falsify` result to reuse (its rollouts are still counted).
        falsify_options: restarts and steps of the falsify run.
        defensive: α₀ in [0, 1) (0: the design points alone, ratios unbounded).

    Returns:
        `Estimate`; info: ess (effective number of weighted failures), khat, max_share,
        design_points (K, D), betas (K,), mixture weights (K,), defensive, the falsify
        rollouts. Trusted when the weighted failures pass `trust.weighted_checks`.
    """
    kf, ks = fold(key, 0), fold(key, 1)
    fal = falsification if falsification is not None else falsify(ls, kf, falsify_options)
    spent = fal.rollouts
    if not fal.found:
        raise RuntimeError(
            "importance sampling: falsify found no failure to sample around (more --restarts, or another method)"
        )
    means = design_points(fal)
    betas = np.linalg.norm(means, axis=1)
    # each mode weighted by its first-order probability Φ(−β_j), in logs (β may be large)
    log_w = -0.5 * betas**2 - np.log(np.maximum(betas, 1e-12))
    log_w -= log_w.max()
    log_w -= np.log(np.exp(log_w).sum())
    n = int(budget - spent)
    if n < 1:
        raise RuntimeError(
            f"importance sampling: the budget ({budget}) is spent by falsify "
            f"({int(spent)} rollout-equivalents); raise --budget"
        )
    comp_means, comp_log_w = means, log_w
    if defensive > 0:
        comp_means = np.concatenate([np.zeros((1, ls.dim)), means])
        comp_log_w = np.concatenate([[math.log(defensive)], log_w + math.log1p(-defensive)])
    p, sd, _ess, z, g, w, v, labels = _is_estimate(ls, ks, n, comp_means, comp_log_w, chunk)
    cov = sd / p if p > 0 else math.inf
    # k̂ region by region (the component each failure came from); the nominal share's bound
    # 1/α₀ lies far above the typical failure's ratio, so it leaves a tail to fit
    bound = 1.0 / defensive if defensive > 0 else math.inf
    checks, reasons = weighted_checks(v, bound=bound, groups=labels)
    if defensive > 0 and p > 0:  # where the nominal share dominates q, α₀·w > 1/2
        nominal = float(v[v * defensive > 0.5].sum()) / (p * n)
        checks["uncovered_share"] = nominal
        if nominal > 0.2:
            reasons.insert(
                0, f"{nominal:.0%} of p comes from failures only the nominal share samples (a region falsify missed)"
            )
    notes = (
        []
        if defensive > 0
        else ["no nominal component: a failure region falsify missed is not in p and would not show"]
    )
    return Estimate(
        p,
        _normal_ci(p, sd),
        cov,
        float(spent + n),
        "is",
        z,
        g,
        w,
        {
            **checks,
            "design_points": means,
            "betas": betas,
            "mixture_weights": np.exp(log_w),
            "defensive": defensive,
            "falsify_rollouts": spent,
            "beta": fal.beta,
            "form_p": fal.form_p,
        },
        trusted=not reasons,
        diagnostics=tuple(reasons + notes),
    )


# ---------------------------------------------------------------- ce


def _tempered(w, ess_min):
    """w**t with the largest t in {1, 0.7, 0.7², ...} whose effective number (Σw)²/Σw² is at
    least `ess_min`: in D = hundreds the exact ratios put all weight on a few elites, and
    their weighted mean is then mostly noise."""
    t = 1.0
    while t > 1e-3:
        wt = w**t
        if wt.sum() ** 2 / (wt * wt).sum() >= ess_min:
            return wt
        t *= 0.7
    return np.ones_like(w)


def cross_entropy(
    ls: LimitState,
    key,
    budget: int,
    n_per_level: int = 2000,
    rho: float = 0.1,
    max_levels: int = 30,
    chunk: int = 16384,
) -> Estimate:
    """The cross-entropy method with a Gaussian N(μ, I) of adapted mean.

    Each level draws `n_per_level` rows from N(μ, I), sets b = max(ρ-quantile of g, 0), and
    moves μ to the likelihood-ratio-weighted mean of the rows with g ≤ b; once b = 0 the
    rest of the budget is one importance-sampling run from the final N(μ, I).

    Returns:
        `Estimate`; info: levels (thresholds b), means (L+1, D), ess.
    """
    d = ls.dim
    mu = np.zeros(d)
    thresholds, means = [], [mu.copy()]
    spent = 0
    for level in range(max_levels):
        if spent + n_per_level >= budget:
            break
        z = mu + _normal(fold(key, 2 * level), n_per_level, d)
        g = ls.g(z)
        spent += n_per_level
        b = max(float(np.quantile(g, rho)), 0.0)
        thresholds.append(b)
        elite = g <= b
        lw = -(z[elite] @ mu) + 0.5 * mu @ mu  # log φ(z)/φ(z − μ)
        w = _tempered(np.exp(lw - lw.max()), 0.5 * elite.sum())
        mu = (w[:, None] * z[elite]).sum(axis=0) / w.sum()
        means.append(mu.copy())
        if b <= 0:
            break
    converged = bool(thresholds) and thresholds[-1] <= 0
    n = int(budget - spent)
    if n < 1:
        raise RuntimeError(f"cross entropy: the budget ({budget}) is spent by the adaptation; raise --budget")
    p, sd, _ess, z, g, w, v, _labels = _is_estimate(ls, fold(key, 1), n, mu[None], np.zeros(1), chunk)
    cov = sd / p if p > 0 else math.inf
    checks, reasons = weighted_checks(v)
    if not converged:
        reasons.insert(0, f"the mean did not reach the failure region in {len(thresholds)} levels")
    return Estimate(
        p,
        _normal_ci(p, sd),
        cov,
        float(spent + n),
        "ce",
        z,
        g,
        w,
        {
            "levels": np.asarray(thresholds),
            "means": np.asarray(means),
            **checks,
            "adapted": converged,
            "adaptation_rollouts": spent,
        },
        trusted=not reasons,
        diagnostics=tuple(reasons),
    )


# ---------------------------------------------------------------- subset


def _gamma(indicator: np.ndarray) -> float:
    """Au & Beck (2001) eq. 29: γ = 2 Σ_{k=1}^{Ns−1} (1 − k/Ns) ρ(k) for the next-level
    indicator along the chains, `indicator` (Nc, Ns)."""
    nc, ns = indicator.shape
    n = nc * ns
    p = indicator.mean()
    r0 = p * (1 - p)
    if r0 <= 0 or ns < 2:
        return 0.0
    gamma = 0.0
    for k in range(1, ns):
        rk = (indicator[:, : ns - k] * indicator[:, k:]).sum() / (n - k * nc) - p * p
        gamma += 2 * (1 - k * nc / n) * rk / r0
    return max(gamma, 0.0)


def subset_simulation(
    ls: LimitState,
    key,
    n_per_level: int = 2000,
    p0: float = 0.1,
    max_levels: int = 20,
    budget: int | None = None,
    sigma0: float = 0.6,
    adapt: bool = True,
    runs: int = 1,
) -> Estimate:
    """Subset simulation: `runs` independent runs of `subset_run`, pooled.

    One run's CoV (Au & Beck's) takes its chains to explore every failure region; when the
    failure set has regions the chains do not move between, a run reports a small CoV
    around whichever regions it happened to enter, and nothing in the run shows it. Several
    independent runs show it: their spread is compared with their own CoVs
    (`trust.spread_statistic`, χ² at 99%). The pooled p̂ is the runs' mean; its CoV is the
    larger of the pooled Au–Beck one and the runs' spread (sd/√R over the mean), and the
    interval the wider of the log-normal one with the Au–Beck CoV and the Student-t one
    from the runs' log-estimates. A single run is never `trusted` (nothing checks it).

    Args:
        ls, key, n_per_level, p0, max_levels, sigma0, adapt: as in `subset_run`.
        budget: rollouts in all (each run gets budget/runs).
        runs: R independent runs (keys fold_in(key, 1000 + r); run 0 with one run is
            `subset_run(key)` itself).

    Returns:
        `Estimate`; info: the first run's level details (as `subset_run`), and runs,
        run_p (R,), run_cov (R,), spread (X), spread_limit (its 99% point).
    """
    runs = int(runs)
    if runs < 1:
        raise ValueError(f"runs = {runs}: must be at least 1")
    each = None if budget is None else int(budget) // runs
    keys = [key] if runs == 1 else [fold(key, 1000 + r) for r in range(runs)]
    ests = [subset_run(ls, k, n_per_level, p0, max_levels, each, sigma0, adapt) for k in keys]
    if runs == 1:
        e = ests[0]
        reasons = [] if e.info["converged"] else ["no level reached a failure"]
        notes = ["a single run: its CoV assumes the chains reach every failure region, which nothing checks (runs ≥ 2)"]
        return e._replace(trusted=False, diagnostics=tuple(reasons + notes), info={**e.info, "runs": 1})
    return _pool_runs(ests)


def _pool_runs(ests) -> Estimate:
    """The pooled `Estimate` of independent subset runs (see `subset_simulation`)."""
    r = len(ests)
    ps = np.array([e.p for e in ests])
    covs = np.array([e.cov for e in ests])
    ok = np.array([bool(e.info["converged"]) for e in ests])
    first = ests[0]
    info = {
        **first.info,
        "runs": r,
        "run_p": ps,
        "run_cov": covs,
        "converged": bool(ok.all()),
    }
    rollouts = float(sum(e.rollouts for e in ests))
    # every run's final-level samples (draws of φ restricted to its last level), so that a
    # mixture fitted to them sees the regions any one run reached
    each = max(1, KEEP_SAMPLES // r)
    first = first._replace(
        samples=np.concatenate([e.samples[:each] for e in ests]),
        g=np.concatenate([e.g[:each] for e in ests]),
        weights=np.concatenate([e.weights[:each] for e in ests]),
    )
    if not ok.any():
        info.update(spread=math.nan, spread_limit=chi2_quantile(r - 1))
        return first._replace(
            p=0.0,
            ci=(0.0, 1.0),
            cov=math.inf,
            rollouts=rollouts,
            info=info,
            trusted=False,
            diagnostics=(f"no failure reached in any of {r} runs",),
        )
    good = ps[ok]
    p = float(good.mean())
    cov_ab = float(math.sqrt(np.sum((good * covs[ok]) ** 2)) / (good.size * p))
    reasons = []
    if not ok.all():
        reasons.append(
            f"{int((~ok).sum())} of {r} runs reached no failure: a region the others found is not reached every time"
        )
    if good.size >= 2:
        logs = np.log(good)
        var = np.array([log_sd(c) ** 2 for c in covs[ok]])
        x = spread_statistic(logs, var)
        limit = chi2_quantile(good.size - 1)
        cov_rep = float(good.std(ddof=1) / (math.sqrt(good.size) * p))
        half_t = t975(good.size - 1) * float(logs.std(ddof=1)) / math.sqrt(good.size)
        if math.isfinite(x) and x > limit:
            reasons.append(
                f"the {good.size} runs disagree beyond their CoVs (p from {good.min():.2e} to {good.max():.2e}; "
                f"spread {x:.1f} > {limit:.1f}): their chains did not find the same failure regions"
            )
    else:
        x, limit, cov_rep, half_t = math.nan, math.nan, math.inf, math.inf
    cov = max(cov_ab, cov_rep)
    lo, hi = lognormal_interval(p, cov_ab)
    if math.isfinite(half_t):
        lo, hi = min(lo, p * math.exp(-half_t)), max(hi, min(1.0, p * math.exp(half_t)))
    else:
        lo, hi = 0.0, 1.0
    info.update(spread=x, spread_limit=limit, cov_au_beck=cov_ab, cov_runs=cov_rep)
    return first._replace(
        p=p,
        ci=(lo, hi),
        cov=cov,
        rollouts=rollouts,
        info=info,
        trusted=not reasons,
        diagnostics=tuple(reasons),
    )


def subset_run(
    ls: LimitState,
    key,
    n_per_level: int = 2000,
    p0: float = 0.1,
    max_levels: int = 20,
    budget: int | None = None,
    sigma0: float = 0.6,
    adapt: bool = True,
) -> Estimate:
    """One run of subset simulation with vectorised pCN moves (see the module notes).

    Args:
        ls: the `LimitState`.
        key: a JAX PRNG key.
        n_per_level: N samples per level (N·p₀ chains of length 1/p₀, run side by side).
        p0: the conditional probability of each level (1/p₀ an integer).
        max_levels: give up after this many levels (p < p₀^max_levels).
        budget: stop early rather than spend more rollouts than this (then, or after
            max_levels, the estimate is p̂ = 0 with the interval [0, 1], `converged` False,
            cov inf: no failure was reached, and p₀^L is no bound on p).
        sigma0: the first level's pCN step σ (ρ = √(1 − σ²)).
        adapt: adapt σ towards 44% acceptance after each step (else σ0 throughout).

    Returns:
        `Estimate`; info: thresholds (L,), p_levels (L+1,), gammas, acceptance (L,),
        sigmas (L,), level_g (L+1, N) and level_z3 (L+1, N, min(D, 3)) for the figures,
        cov_upper, converged.
    """
    d = ls.dim
    n = int(n_per_level)
    ns = int(round(1 / p0))
    nc = n // ns
    if nc * ns != n or abs(ns * p0 - 1) > 1e-9:
        raise ValueError(f"n_per_level = {n}, p0 = {p0}: need 1/p0 an integer dividing n_per_level")
    z = _normal(fold(key, 0), n, d)
    g = ls.g(z)
    spent = n
    thresholds, p_levels, gammas, acc_rates, sigmas = [], [], [], [], []
    level_g, level_z = [g.astype(np.float32)], [z[:, :3].astype(np.float32)]
    deltas2 = []
    sigma = float(sigma0)
    converged = False
    chains_ind = None  # (Nc, Ns) states of the current level, for γ
    for level in range(max_levels + 1):
        order = np.argsort(g, kind="stable")
        gs = g[order]
        b = 0.5 * (gs[nc - 1] + gs[nc])
        if b <= 0 or level == max_levels:
            k = int((g <= 0).sum())
            p_last = k / n
            ind = g <= 0
            p_levels.append(p_last)
            gam = 0.0 if chains_ind is None else _gamma(ind[chains_ind])
            gammas.append(gam)
            deltas2.append((1 - p_last) / (n * p_last) * (1 + gam) if k else math.inf)
            converged = k > 0 and b <= 0
            break
        if budget is not None and spent + (n - nc) > budget:
            p_levels.append(math.nan)
            break
        p_j = float((g <= b).sum()) / n
        ind = g <= b
        gam = 0.0 if chains_ind is None else _gamma(ind[chains_ind])
        p_levels.append(p_j)
        gammas.append(gam)
        deltas2.append((1 - p_j) / (n * p_j) * (1 + gam))
        thresholds.append(b)
        # seeds: the Nc smallest; each chain of Ns states starts at its seed
        seeds = order[:nc]
        cz, cg = z[seeds].copy(), g[seeds].copy()
        states_z = [cz.copy()]
        states_g = [cg.copy()]
        kl = fold(key, level + 1)
        accepted = 0
        for step in range(1, ns):
            rho = math.sqrt(max(0.0, 1 - sigma * sigma))
            prop = rho * cz + sigma * _normal(fold(kl, step), nc, d)
            pg = ls.g(prop)
            spent += nc
            acc = pg <= b
            cz[acc], cg[acc] = prop[acc], pg[acc]
            accepted += int(acc.sum())
            states_z.append(cz.copy())
            states_g.append(cg.copy())
            # adapt σ towards 44% acceptance, step by step (diminishing)
            if adapt:
                rate = acc.mean()
                sigma = float(np.clip(sigma * math.exp((rate - 0.44) / math.sqrt(step)), 0.02, 1.0))
        acc_rates.append(accepted / (nc * (ns - 1)))
        sigmas.append(sigma)
        z = np.stack(states_z, axis=1).reshape(n, d)  # chain-major: row c·Ns + l
        g = np.stack(states_g, axis=1).reshape(n)
        chains_ind = np.arange(n).reshape(nc, ns)
        level_g.append(g.astype(np.float32))
        level_z.append(z[:, :3].astype(np.float32))
    if converged:
        p = float(np.prod(p_levels))
        delta2 = float(sum(deltas2))
        cov = math.sqrt(delta2)
        cov_upper = float(sum(math.sqrt(v) for v in deltas2))
        s = math.sqrt(math.log1p(delta2))
        ci = (p * math.exp(-Z95 * s), p * math.exp(Z95 * s))
    else:
        # No level reached g ≤ 0: the chains' own levels say p < p0^L, but that is no bound on
        # p (a failure region the chains never entered is not in it), so the interval is [0, 1].
        p, cov, cov_upper, ci = 0.0, math.inf, math.inf, (0.0, 1.0)
    take = min(n, KEEP_SAMPLES)
    return Estimate(
        p,
        ci,
        cov,
        float(spent),
        "subset",
        z[:take],
        g[:take],
        np.ones(take),
        {
            "thresholds": np.asarray(thresholds),
            "p_levels": np.asarray(p_levels),
            "gammas": np.asarray(gammas),
            "acceptance": np.asarray(acc_rates),
            "sigmas": np.asarray(sigmas),
            "level_g": np.stack(level_g),
            "level_z3": np.stack(level_z),
            "cov_upper": cov_upper,
            "converged": converged,
            "n_per_level": n,
            "p0": p0,
        },
    )


__all__ = [
    "Estimate",
    "monte_carlo",
    "importance_sampling",
    "cross_entropy",
    "subset_simulation",
    "subset_run",
]
