"""When an interval for p can be believed: the checks every estimator runs on its own evidence.

Notation: a weighted estimate p̂ = (1/n) Σ_i w_i 1_F(z_i) from n samples of a proposal q,
w = φ/q the likelihood ratios; among the k failures their integrand values v = w·1_F.

    ess     (Σ v)² / Σ v², the effective number of weighted failures (k for plain sampling).
            A normal interval p̂ ± 1.96·sd needs many: below `MIN_ESS` the sample
            variance itself is too noisy to say anything.
    k̂       the shape of a generalised Pareto fit to the largest v (Zhang & Stephens 2009,
            as in Pareto-smoothed importance sampling, Vehtari et al. 2024). Above 0.7 the
            ratios' variance is effectively infinite and the sample variance is then far
            too small, however many samples: the estimate's CoV is not to be believed.
    share   the largest single v over Σ v: one sample carrying most of p̂.
    spread  for R independent runs with log-estimates L_r and predicted log-variances
            s_r² (from each run's own CoV), X = (R − 1)·var(L)/mean(s²) is χ²_{R−1} when
            each run's CoV is right; X above the 99% point says the runs disagree beyond
            what their CoVs allow (one run's chains found a region the others did not).
    agree   two independent estimates a, b agree when
            |log p̂_a − log p̂_b| ≤ 2.576·√(s_a² + s_b²) (99%), s = √log(1 + CoV²).
    above   a mean p̂ of n terms in [0, B] (ratios bounded by B, as the screen's) lies above
            p₀ beyond chance when Bennett's bound on P(p̂ ≥ p̂_observed | mean p₀) is below α:
            exp(−n·(σ²/B²)·h(B·t/σ²)), t = p̂ − p₀, σ² = B·p₀ (a term's variance is at most
            B times its mean), h(u) = (1 + u)·log(1 + u) − u. It needs no CoV, which a few
            failures do not give: two failures with ratio 2 among 15,000 (p̂ = 2.7e-4, CoV 0.7)
            are not above p₀ = 3e-5 (bound 0.08), three or more are.

No SciPy: the χ² quantile is Wilson–Hilferty's (within 1% for 2 or more degrees of freedom),
Student's t a table.
"""

from __future__ import annotations

import math

import numpy as np

MIN_ESS = 20.0  # effective weighted failures below which an interval is not trusted
MAX_KHAT = 0.7  # Pareto k̂ above which the weights' variance is effectively infinite
BOUND_SPAN = 20.0  # a bound on the ratios this many times their mean leaves no tail to fit
GROUP_FIT = 80  # values a group needs for a k̂ fit of its own (below, only the pooled fit)
MAX_SHARE = 0.25  # the largest weight's share of the estimate above which it is not trusted
Z95 = 1.959963984540054
Z99 = 2.5758293035489004
# Student's t 97.5% points, 1 to 30 degrees of freedom (then the normal's)
_T975 = (
    12.706, 4.303, 3.182, 2.776, 2.571, 2.447, 2.365, 2.306, 2.262, 2.228,
    2.201, 2.179, 2.160, 2.145, 2.131, 2.120, 2.110, 2.101, 2.093, 2.086,
    2.080, 2.074, 2.069, 2.064, 2.060, 2.056, 2.052, 2.048, 2.045, 2.042,
)  # fmt: skip


def t975(dof: int) -> float:
    """Student's t 97.5% quantile for `dof` ≥ 1 degrees of freedom."""
    return _T975[dof - 1] if dof <= len(_T975) else Z95


def chi2_quantile(dof: int, z: float = 2.3263478740408408) -> float:
    """χ²_dof quantile at the normal quantile z (default the 99% point), Wilson–Hilferty."""
    a = 2.0 / (9.0 * dof)
    return dof * (1.0 - a + z * math.sqrt(a)) ** 3


def pareto_khat(values) -> float:
    """k̂ of the largest of `values` (> 0 ones only): NaN with fewer than 20 positive values.

    The tail is the largest M = min(n/5, 3√n) values above the next one; the fit is
    Zhang & Stephens' posterior-mean estimate with the weak prior of PSIS.

    Example:
        >>> x = np.random.default_rng(0).pareto(2.0, 20_000) + 1.0   # tail index 2: k = 1/2
        >>> round(pareto_khat(x), 1)
        0.5
    """
    v = np.sort(np.asarray(values, np.float64)[np.asarray(values) > 0])
    n = v.size
    if n < 20:
        return math.nan
    m = int(min(0.2 * n, 3.0 * math.sqrt(n)))
    x = v[n - m :] - v[n - m - 1]
    x = x[x > 0]
    if x.size < 5 or x[-1] <= 0:
        return math.nan
    k_n = x.size
    n_b = 30 + int(math.sqrt(k_n))
    b = 1.0 - np.sqrt(n_b / (np.arange(1, n_b + 1) - 0.5))
    b /= 3.0 * x[int(k_n / 4 + 0.5) - 1]
    b += 1.0 / x[-1]
    k = np.log1p(-b[:, None] * x).mean(axis=1)
    ell = k_n * (np.log(-(b / k)) - k - 1.0)
    with np.errstate(over="ignore"):
        w = 1.0 / np.exp(ell - ell[:, None]).sum(axis=1)
    keep = w >= 10 * np.finfo(float).eps
    w, b = w[keep], b[keep]
    w /= w.sum()
    b_post = float(np.sum(b * w))
    k_post = float(np.log1p(-b_post * x).mean())
    return (k_n * k_post + 10 * 0.5) / (k_n + 10)


def weighted_checks(values, min_ess: float = MIN_ESS, bound: float = math.inf, groups=None) -> tuple[dict, list[str]]:
    """The weighted failures' checks: ({ess, khat, max_share}, reasons not to trust).

    Args:
        values: (k,) the integrand values v = w·1_F of the failures (any order).
        min_ess: the effective number below which the interval is not trusted.
        bound: a known bound on the ratios. Within `BOUND_SPAN` of the values' mean there is
            no tail to fit and k̂ is not used; far above it (a nominal share's 1/α₀ = 10 where
            the typical failure's ratio is p ~ 1e-5) the bound says nothing about the spread
            a finite sample shows.
        groups: optional (k,) integer labels, the failure region of each value: the
            values of two regions sampled at different rates form two populations whose
            joint upper tail looks heavy though each is light. k̂ is then the largest of the
            fits to each group giving ≥ 5% of the sum from ≥ 20 values and of one fit to
            those groups' values pooled, each over its group's mean (a region whose own tail
            is heavy still shows, and one with too few values fails the effective-number
            checks instead).
    """
    v = np.asarray(values, np.float64)
    labels = None if groups is None else np.asarray(groups)[v > 0]
    v = v[v > 0]
    s1, s2 = float(v.sum()), float((v * v).sum())
    ess = s1 * s1 / s2 if s2 > 0 else 0.0
    share = float(v.max() / s1) if s1 > 0 else math.nan
    if s1 > 0 and bound <= BOUND_SPAN * s1 / v.size:
        khat = math.nan
    elif labels is None:
        khat = pareto_khat(v)
    else:
        # each region's own fit, and one fit to the regions' values pooled, each over its
        # region's mean: a heavy tail spread thinly over several regions shows in the pooled
        # fit, a few heavy values in one region in its own
        parts = [v[labels == j] for j in np.unique(labels)]
        parts = [vj for vj in parts if vj.size >= 20 and vj.sum() >= 0.05 * s1]
        fits = [pareto_khat(np.concatenate([vj / vj.mean() for vj in parts]))] if parts else [pareto_khat(v)]
        own = [pareto_khat(vj) for vj in parts if vj.size >= GROUP_FIT]
        ks = [k for k in fits + own if math.isfinite(k)]
        khat = max(ks) if ks else math.nan
    reasons = []
    if ess < min_ess:
        reasons.append(f"only {ess:.1f} effective weighted failures (need {min_ess:g})")
    if math.isfinite(khat) and khat > MAX_KHAT:
        reasons.append(f"the weights' tail is too heavy (Pareto k = {khat:.2f} > {MAX_KHAT}): the CoV is understated")
    if math.isfinite(share) and share > MAX_SHARE:
        reasons.append(f"one sample carries {share:.0%} of the estimate")
    return {"ess": ess, "khat": khat, "max_share": share}, reasons


def poisson_bounds(k: int, n: int, alpha: float = 1e-3) -> tuple[float, float]:
    """(lo, hi) one-sided bounds on a rate p from k events in n trials, each at level α
    (exact Poisson: P(X ≥ k | n·lo) = α, P(X ≤ k | n·hi) = α; lo = 0 for k = 0). Conservative
    for the binomial at small p, which is where they are used (`auto`'s screen).

    Example:
        >>> round(poisson_bounds(0, 1000)[1] * 1000, 3)   # −log α
        6.908
    """

    def cdf(kk: int, lam: float) -> float:  # P(X ≤ kk)
        if lam <= 0:
            return 1.0
        terms = [i * math.log(lam) - lam - math.lgamma(i + 1) for i in range(kk + 1)]
        top = max(terms)
        return min(1.0, math.exp(top) * sum(math.exp(t - top) for t in terms))

    def solve(f, lo: float, hi: float) -> float:  # f increasing in λ, root by bisection
        for _ in range(200):
            mid = 0.5 * (lo + hi)
            if f(mid) > 0:
                hi = mid
            else:
                lo = mid
        return 0.5 * (lo + hi)

    k = int(k)
    top = k + 20.0 + 10.0 * math.sqrt(k + 1)
    hi = solve(lambda lam: alpha - cdf(k, lam), 0.0, top)
    lo = 0.0 if k == 0 else solve(lambda lam: (1.0 - cdf(k - 1, lam)) - alpha, 0.0, top)
    return (lo / n, min(1.0, hi / n))


def bounded_above(p_hat: float, n: float, bound: float, p0: float, alpha: float = 0.01) -> bool:
    """Whether the mean `p_hat` of `n` terms in [0, `bound`] lies above `p0` beyond chance at
    level `alpha` (Bennett's inequality; see the module notes).

    Example:
        >>> bounded_above(2 * 2 / 15_000, 15_000, 2.0, 3e-5), bounded_above(3 * 2 / 15_000, 15_000, 2.0, 3e-5)
        (False, True)
    """
    t = p_hat - p0
    if not t > 0:
        return False
    if not p0 > 0:
        return True
    var = bound * p0
    u = bound * t / var
    log_tail = -n * var / (bound * bound) * ((1.0 + u) * math.log1p(u) - u)
    return log_tail < math.log(alpha)


def log_sd(cov: float) -> float:
    """The sd of log p̂ for a CoV (the log-normal's √log(1 + CoV²))."""
    return math.sqrt(math.log1p(cov * cov)) if math.isfinite(cov) else math.inf


def lognormal_interval(p: float, cov: float, z: float = Z95) -> tuple[float, float]:
    """(lo, hi) = p·exp(∓z·s), s = `log_sd(cov)`; (0, 1) when cov is not finite."""
    if not (p > 0 and math.isfinite(cov)):
        return (0.0, 1.0)
    s = log_sd(cov)
    return (p * math.exp(-z * s), min(1.0, p * math.exp(z * s)))


def agree(p_a: float, cov_a: float, p_b: float, cov_b: float, z: float = Z99) -> bool:
    """Whether two independent estimates agree within their CoVs (see the module notes)."""
    if not (p_a > 0 and p_b > 0):
        return p_a == p_b
    s = math.hypot(log_sd(cov_a), log_sd(cov_b))
    return abs(math.log(p_a / p_b)) <= z * s


def spread_statistic(log_p, log_var) -> float:
    """X = (R − 1)·var(L)/mean(s²) of R independent runs (χ²_{R−1} when their CoVs are right)."""
    log_p, log_var = np.asarray(log_p, np.float64), np.asarray(log_var, np.float64)
    r = log_p.size
    if r < 2 or not np.all(np.isfinite(log_var)) or log_var.mean() <= 0:
        return math.nan
    return float((r - 1) * log_p.var(ddof=1) / log_var.mean())


__all__ = [
    "MIN_ESS",
    "MAX_KHAT",
    "MAX_SHARE",
    "t975",
    "chi2_quantile",
    "pareto_khat",
    "weighted_checks",
    "poisson_bounds",
    "log_sd",
    "lognormal_interval",
    "agree",
    "bounded_above",
    "spread_statistic",
]
