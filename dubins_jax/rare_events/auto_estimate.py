"""`auto`: a failure probability that is right on a failure set nobody has looked at, or says
that it cannot be trusted.

Notation: z ~ N(0, I_D), g(z) ≤ 0 failure (`limit_state`), B the rollout budget; φ the
standard-normal density, φ_σ that of N(0, σ² I); estimates carry a CoV and a 95% interval.
Each stage spends a share of B and hands what it found to the next:

    screen   B_s = 15% of B: half N(0, I), half σ_w·N(0, I) with σ_w = 1 + 1.5·√(3/D)
             (2.5 in D = 3, close to 1 in D = thousands, where widening only wastes
             samples). Estimated with the deterministic-mixture ratios w = φ/q,
             q = ½φ + ½φ_σ, so w ≤ 2: an unbiased estimate in its own right, and two
             bounds that hold whatever the geometry: p ≥ the Wilson lower bound of the
             plain half, p ≤ 2 × the Wilson upper bound of q(F).
             When the plain half sees enough failures that plain sampling would see
             `PLAIN_FAILURES` in the whole budget, the rest is plain Monte Carlo, pooled with
             the plain half: a Wilson interval, no assumption (`_plain`). Otherwise:
    falsify  `falsify` with its default options (conditional levels, gradient restarts,
             derivative-free refinement), started from the screen's samples instead of a
             screen of its own: its regions' design points z*_j.
    subset   30% of B as `RUNS` independent subset-simulation runs (`subset_simulation`:
             its runs' spread checked against their CoVs); every run's final level is kept.
    is       the rest: defensive importance sampling from
                 q = α₀ φ + α_w φ_σ + α_d Σ_j d_j N(μ_j, S_j) + (1 − α₀ − α_w − α_d) Σ_k a_k q_k
             with α₀ = α_w = 0.1 (α_w = 0 for D > 50) and α_d = 0.2:
             - N(μ_j, S_j), one per design point z*_j: a Gaussian fitted to the points
               nearest z*_j (D ≤ 20; N(z*_j, I) above), so that a region's whole extent is
               in one component;
             - q_k, fitted by weighted EM (D ≤ 20; unit covariance at the points above) to
               the points: the screen's failures, falsify's, and the subset runs' whole final
               levels, draws of φ restricted to g ≤ their last threshold, a set that holds F,
               so that the mixture covers F with a margin and not only where the chains'
               failures fell. The EM starts from the distinct points (greedy by ‖z‖, at least
               1 apart, ‖z‖ within 2 of the smallest and of −Φ⁻¹ of what is known, at most
               16); each component is drawn twice, as fitted (covariance + 0.03·I: sharp
               where F is thin) and widened (+ 0.25·I: its tails outlast φ's where a fit
               from few points came out narrow).
             For D ≤ 3 (`cells`) the q_k are replaced by one share of φ restricted to a set C
             of grid cells: every cell within one of a point's own (width 0.25), grown by
             each pilot round the failures it drew. Inside C the ratio is at most P(C)/that
             share, so a failure set thinner than any Gaussian's spread (a sliver, a band, a
             curve of clusters) is sampled at φ's own rate across its whole extent (on the
             mclf loop's sliver of starts a fitted mixture was trusted on no seed, the cells
             on all 10), and the design points' N(μ_j, S_j) keep covering a region's smooth
             tails beyond C (a half-space's, the linear case's).
             The ratios are bounded by 1/α₀, so a region every component missed enters at
             its plain-sampling rate and shows as a heavy weight instead of vanishing. Two
             pilots, each n/4, refit the mixture to their own weighted failures (the design
             components' shares then follow each region's part of p̂); the last half gives
             the estimate.

Each stage's estimate is checked by its own evidence (`trust`): the weighted failures'
effective number, the Pareto k̂ of their ratios (region by region for the mixture: two
regions sampled at different rates form two populations whose joint tail looks heavy though
each is light), one sample's share, the share of p̂ from where only the nominal and wide
shares sample, the effective failures of each region giving ≥ 10% of p̂, the last pilot against
the final draw; the subset runs' spread. `_combine` then pools the trusted stages (in
log p, by inverse variance) under the rules in its docstring; a disagreement, an answer
resting on the subset runs alone without the screen's confirmation, or no trusted estimate at
all makes the answer `trusted` False with the reasons in `diagnostics`. A stage that is not
trusted is still reported (info["stages"]).
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np

from ..statistics import wilson_interval
from .cells import CELL_DIM, Cells, cells_around, density_ratio, draw, grow, lookup
from .estimators import (
    KEEP_SAMPLES,
    Estimate,
    _chunks,
    _mixture_log_ratio,
    _normal,
    _normal_ci,
    _tempered,
    fold,
    monte_carlo,
    subset_simulation,
)
from .falsification import Falsification, FalsifyOptions, falsify, normal_sf
from .host_rng import rng
from .limit_state import LimitState
from .trust import Z95, Z99, agree, bounded_above, log_sd, poisson_bounds, weighted_checks

SCREEN_SHARE = 0.15
SUBSET_SHARE = 0.30
RUNS = 3
NOMINAL_SHARE = 0.1
WIDE_SHARE = 0.1
MAX_COMPONENTS = 16
SEPARATION = 1.0
BETA_WINDOW = 2.0
MIN_BUDGET = 5000
PLAIN_FAILURES = 50  # failures plain sampling must expect in the budget for auto to use it (CoV ≈ 0.14)
PLAIN_SEEN = 5  # ... from at least this many failures of the screen's plain half
# the screen is falsify's (candidates), the subset runs follow: no levels, short refinement
AUTO_FALSIFY = FalsifyOptions()


def wide_scale(dim: int) -> float:
    """σ_w = 1 + 1.5·√(3/D): the screen's widened share."""
    return 1.0 + 1.5 * math.sqrt(3.0 / max(int(dim), 3))


def _screen(ls: LimitState, key, n: int, chunk: int):
    """The screen: (Estimate, z (n, D), g (n,), bounds (lo, hi)) (see the module notes)."""
    d = ls.dim
    n_plain = n // 2
    n_wide = n - n_plain
    sw = wide_scale(d)
    zs, gs = [], []
    for part, (m, scale) in enumerate(((n_plain, 1.0), (n_wide, sw))):
        for c, (_lo, mm) in enumerate(_chunks(m, chunk)):
            z = scale * _normal(fold(key, 2 * c + part), mm, d)
            zs.append(z)
            gs.append(ls.g(z))
    z, g = np.concatenate(zs), np.concatenate(gs)
    a, b = n_plain / n, n_wide / n
    means = np.zeros((2, d))
    lr = _mixture_log_ratio(z, means, np.log([a, b]), scales=np.array([1.0, sw]))
    f = g <= 0
    v = np.exp(lr[f])
    p = float(v.sum() / n)
    var = max(float((v * v).sum()) / n - p * p, 0.0) / n
    cov = math.sqrt(var) / p if p > 0 else math.inf
    bound = 1.0 / a  # φ/q ≤ 1/a
    checks, reasons = weighted_checks(v, bound=bound)  # and the failures' ratios lie near 1
    k_plain = int(f[:n_plain].sum())
    lo_bound = poisson_bounds(k_plain, n_plain)[0]
    hi_bound = min(1.0, poisson_bounds(int(f.sum()), n)[1] / a)
    info = {**checks, "failures": int(f.sum()), "plain_failures": k_plain, "wide_scale": sw, "ratio_bound": bound}
    info.update(lower_bound=lo_bound, upper_bound=hi_bound)
    if not f.any():
        reasons = [f"no failure among {n} screening samples"]
    take = min(int(f.sum()), KEEP_SAMPLES)
    est = Estimate(
        p,
        _normal_ci(p, math.sqrt(var)) if p > 0 else (0.0, hi_bound),
        cov,
        float(n),
        "screen",
        z[f][:take],
        g[f][:take],
        v[:take],
        info,
        trusted=not reasons,
        diagnostics=tuple(reasons),
    )
    return est, z, g, (lo_bound, hi_bound)


def _regions(points, beta_cap: float = math.inf) -> np.ndarray:
    """Distinct failure points: greedy by ‖z‖, each ≥ `SEPARATION` from the kept ones, within
    `BETA_WINDOW` of the smallest ‖z‖ and of `beta_cap`, at most `MAX_COMPONENTS`; (K, D)."""
    pts = np.concatenate([p for p in points if len(p)]) if any(len(p) for p in points) else None
    if pts is None:
        return np.zeros((0, 0))
    pts = pts[np.all(np.isfinite(pts), axis=1)]
    norms = np.linalg.norm(pts, axis=1)
    order = np.argsort(norms, kind="stable")
    kept: list[np.ndarray] = []
    for i in order:
        if norms[i] > min(norms[order[0]], beta_cap) + BETA_WINDOW or len(kept) >= MAX_COMPONENTS:
            break
        if all(np.linalg.norm(pts[i] - q) > SEPARATION for q in kept):
            kept.append(pts[i])
    return np.asarray(kept)


def _beta_index(p: float) -> float:
    """−Φ⁻¹(p) by bisection on `normal_sf` (inf for p = 0)."""
    if not p > 0:
        return math.inf
    lo, hi = -10.0, 40.0
    for _ in range(100):
        mid = 0.5 * (lo + hi)
        if normal_sf(mid) > p:
            lo = mid
        else:
            hi = mid
    return 0.5 * (lo + hi)


def _falsify(ls: LimitState, key, z, g, options: FalsifyOptions) -> Falsification | None:
    """falsify started from the screen's samples (None when the limit state has no gradient)."""
    if ls.value_and_grad is None:
        return None
    return falsify(ls, key, options, candidates=(z, g))


def _nearest(x, centres) -> np.ndarray:
    """The index of each row of x's nearest centre."""
    return np.argmin(np.sum(x * x, 1)[:, None] - 2 * x @ centres.T + np.sum(centres**2, 1)[None, :], axis=1)


def _falsify_points(fal: Falsification | None) -> np.ndarray:
    if fal is None or not fal.found:
        return np.zeros((0, 0))
    if len(fal.regions.z):
        return np.asarray(fal.regions.z)
    ok = np.isfinite(fal.restarts_beta)
    return fal.restarts_z[ok]


def _design(fal: Falsification | None) -> np.ndarray:
    """falsify's regions' design points within `BETA_WINDOW` of the first, at most `MAX_DESIGN`."""
    if fal is None or not fal.found or not len(fal.regions.z):
        return np.zeros((0, 0))
    reg = fal.regions
    keep = np.asarray(reg.beta) <= float(reg.beta[0]) + BETA_WINDOW
    return np.asarray(reg.z)[keep][:MAX_DESIGN]


class _Family(NamedTuple):
    """Components N(m_j, L Lᵀ) sharing one factor L: means (K, D), L (D, D), L⁻¹, log|L|, and
    their log mixture weights (K,)."""

    means: np.ndarray
    chol: np.ndarray
    inv: np.ndarray
    log_det: float
    log_w: np.ndarray
    mode: bool  # a component at a failure point (else the nominal or the wide one)


def _family(means, chol, weights, mode: bool) -> _Family:
    chol = np.asarray(chol, np.float64)
    return _Family(
        np.asarray(means, np.float64).reshape(-1, chol.shape[0]),
        chol,
        np.linalg.inv(chol),
        float(np.sum(np.log(np.diag(chol)))),
        np.log(np.asarray(weights, np.float64)),
        mode,
    )


def _log_terms(z, fam: _Family):
    """(S, K): log w_j + log N(z; m_j, LLᵀ) − log φ(z), and the whitened squared distances."""
    y = z @ fam.inv.T  # (S, D): L⁻¹ z
    ym = fam.means @ fam.inv.T  # (K, D)
    sq = np.sum(y * y, 1)[:, None] - 2.0 * y @ ym.T + np.sum(ym * ym, 1)[None, :]
    sq = np.maximum(sq, 0.0)
    return fam.log_w[None, :] - 0.5 * sq - fam.log_det + 0.5 * np.sum(z * z, 1)[:, None], sq


class _CellShare(NamedTuple):
    """φ restricted to the cells C (`cells`: q_C = φ·1_C/P(C)) and its log share of the mixture."""

    cells: Cells
    log_w: float


def _log_ratio(z, families, cells: _CellShare | None = None) -> tuple[np.ndarray, np.ndarray]:
    """(log φ(z)/q(z) (S,), the share of q(z) that the nominal and wide families give (S,))."""
    terms, mode = [], []
    for fam in families:
        t, _sq = _log_terms(z, fam)
        terms.append(t)
        mode.append(np.full(t.shape[1], fam.mode))
    if cells is not None:  # q_C/φ = 1/P(C) inside C, 0 outside
        inside = density_ratio(cells.cells, z)[0] > 0
        log_in = cells.log_w - math.log(float(cells.cells.mass.sum()))
        terms.append(np.where(inside, log_in, -np.inf)[:, None])
        mode.append(np.ones(1, bool))
    a = np.concatenate(terms, axis=1)
    is_mode = np.concatenate(mode)
    top = a.max(axis=1, keepdims=True)
    e = np.exp(a - top)
    total = e.sum(axis=1)
    return -(top[:, 0] + np.log(total)), e[:, ~is_mode].sum(axis=1) / total


def _draw(key, m: int, families, dim: int, cells: _CellShare | None = None) -> np.ndarray:
    """m rows from the mixture of `families` (and `cells`)."""
    w = np.exp(np.concatenate([f.log_w for f in families] + ([[cells.log_w]] if cells is not None else [])))
    comp = np.minimum(np.searchsorted(np.cumsum(w), rng(fold(key, 0)).random(m) * w.sum()), len(w) - 1)
    xi = _normal(fold(key, 1), m, dim)
    z = np.empty((m, dim))
    lo = 0
    for fam in families:
        k = len(fam.means)
        sel = (comp >= lo) & (comp < lo + k)
        z[sel] = fam.means[comp[sel] - lo] + xi[sel] @ fam.chol.T
        lo += k
    if cells is not None:
        sel = comp == lo
        z[sel] = draw(rng(fold(key, 2)), cells.cells, int(sel.sum()))
    return z


def _mixture_is(ls: LimitState, key, n: int, families, chunk: int, name: str, regions=None, known: int = 0, cells=None):
    """Importance sampling from `families`: (Estimate, failures z (≤ 20,000 rows), their v).

    With `regions` (K, D), each failure also counts for its nearest region: a region that
    gives ≥ `REGION_SHARE` of p̂ from fewer than `REGION_ESS` effective failures makes the estimate
    untrusted (the mixture reaches that region too rarely for its share to be known). The
    first `known` regions are failures seen before (a verified g ≤ 0): one of them whose region
    drew fewer than `FEW_HITS` failures may still hold up to w·u(k)/n of p (w = φ/q at it, u(k)/n
    the 95% Poisson bound on q's mass of F near it from its k failures); more than
    `UNSEEN_SHARE` of p̂ is not trusted (a failure set so thin there that the mixture's draws
    seldom land in it, so that its part of p is not known). With `cells` (a `_CellShare`) the
    mixture holds φ restricted to them too: a failure inside them has a ratio of at most
    P(C)/(their share), where every failure's ratio is that small k̂ is not fitted, and the two
    region checks count only the failures outside them (inside, a region is drawn at the rate
    φ is, however thin it is, and the pooled effective number stands for it)."""
    d = ls.dim
    s1 = s2 = far = 0.0
    regions = np.zeros((0, d)) if regions is None else np.asarray(regions).reshape(-1, d)
    r1, r2 = np.zeros(len(regions)), np.zeros(len(regions))
    hits = np.zeros(len(regions), int)
    vs: list[np.ndarray] = []
    fz: list[np.ndarray] = []
    kz: list[np.ndarray] = []
    kg: list[np.ndarray] = []
    kw: list[np.ndarray] = []
    labels: list[np.ndarray] = []
    kept = n_fz = 0
    has_modes = cells is not None or any(f.mode and len(f.means) for f in families)
    for c, (_lo, m) in enumerate(_chunks(int(n), chunk)):
        z = _draw(fold(key, c), m, families, d, cells)
        g = ls.g(z)
        lr, defensive = _log_ratio(z, families, cells)
        f = g <= 0
        v = np.exp(lr[f])
        s1 += float(v.sum())
        s2 += float((v * v).sum())
        if has_modes:
            far += float(v[defensive[f] > 0.5].sum())
        if len(regions) and len(v):
            near = _nearest(z[f], regions)
            labels.append(near)
            out = lookup(cells.cells, z[f]) < 0 if cells is not None else np.ones(len(v), bool)
            r1 += np.bincount(near[out], weights=v[out], minlength=len(regions))
            hits += np.bincount(near[out], minlength=len(regions))
            r2 += np.bincount(near[out], weights=v[out] ** 2, minlength=len(regions))
        vs.append(v)
        fz.append(z[f][: max(0, 20_000 - n_fz)])
        n_fz += len(fz[-1])
        take = max(0, min(m, KEEP_SAMPLES - kept))
        kz.append(z[:take])
        kg.append(g[:take])
        kw.append(np.exp(lr[:take]))
        kept += take
    p = s1 / n
    sd = math.sqrt(max(s2 / n - p * p, 0.0) / n)
    v = np.concatenate(vs)
    # φ/q ≤ 1/α₀, but the typical ratio is near p: k̂ still says much, region by region
    groups = np.concatenate(labels) if len(regions) and labels else None
    cap = float(cells.cells.mass.sum()) / math.exp(cells.log_w) if cells is not None else math.inf
    checks, reasons = weighted_checks(
        v,
        bound=cap if v.size and v.max() <= cap else math.inf,
        groups=groups if groups is not None and len(groups) == len(v) else None,
    )
    if p == 0:
        reasons = [f"no failure among {n} samples"]
    far_share = far / s1 if s1 > 0 else 0.0
    covered = lookup(cells.cells, regions) >= 0 if cells is not None else np.zeros(len(regions), bool)
    few = [j for j in range(min(known, len(regions))) if hits[j] < FEW_HITS and not covered[j]]
    if few and p > 0:
        w_at = np.exp(_log_ratio(regions[few], families, cells)[0])
        bound = np.array([w * poisson_bounds(int(hits[j]), int(n), 0.05)[1] for w, j in zip(w_at, few)])
        i = int(np.argmax(bound))
        if bound[i] > UNSEEN_SHARE * p:
            reasons.append(
                f"only {hits[few[i]]} draws failed near the failure at |z| = {np.linalg.norm(regions[few[i]]):.2f}: "
                f"its region may hold up to {bound[i]:.1e} ({bound[i] / p:.1f}× p)"
            )
    for j in np.argsort(-r1):
        share, ess = r1[j] / s1 if s1 > 0 else 0.0, r1[j] ** 2 / r2[j] if r2[j] > 0 else 0.0
        if share >= REGION_SHARE and ess < REGION_ESS * share:
            reasons.append(
                f"the region at |z| = {np.linalg.norm(regions[j]):.2f} gives {share:.0%} of p "
                f"from {ess:.1f} effective failures"
            )
            break
    if far_share > UNCOVERED:
        reasons.insert(
            0, f"{far_share:.0%} of p comes from failures only the nominal and wide shares sample (not covered)"
        )
    est = Estimate(
        p,
        _normal_ci(p, sd),
        sd / p if p > 0 else math.inf,
        float(n),
        name,
        np.concatenate(kz),
        np.concatenate(kg),
        np.concatenate(kw),
        {**checks, "far_share": far_share},
        trusted=not reasons,
        diagnostics=tuple(reasons),
    )
    return est, np.concatenate(fz), v[: len(np.concatenate(fz))]


MIN_COV = 0.03  # the smallest CoV auto's answer states
CONFIRM_ESS = 5.0  # the screen's effective failures that can confirm the subset runs
REGION_ESS = 30.0  # effective failures a region giving ≥ `REGION_SHARE` of p needs
REGION_SHARE = 0.1  # (below it, even a region whose weights are off by half moves p by 5%)
FEW_HITS = 5  # a known failure's region with fewer failing draws is bounded, not estimated
UNSEEN_SHARE = 0.5  # ... and that bound may not exceed this share of p̂ (a bound, not an estimate:
# on the two-region system's slab the far modes' bounds reached 0.15 p̂, on mclf's tube 1.7–37 p̂)
UNCOVERED = 0.1  # the share of p from failures where only the nominal and wide shares sample
FIT_DIM = 20  # up to this D each mode's covariance is fitted to the failures
FIT_ITERATIONS = 25
AGREE_FLOOR = 0.05  # the CoV below which the pilot and the final draw are compared as if at it
DESIGN_SHARE = 0.2  # the share of N(z_j*, I) at falsify's design points (a region's classic proposal)
MAX_DESIGN = 8
WIDEN = 0.25  # added to the widened copy of each fitted covariance
PILOTS = 2  # refits of the mixture, each to a pilot draw of n/(2·PILOTS)
COV_FLOOR = 0.03  # added to every fitted covariance (a sd of 0.5 at least: q's tails outlast φ's)


def _defensive(dim: int) -> list:
    """The nominal and (D ≤ 50) wide families, with their shares."""
    eye = np.eye(dim)
    fams = [_family(np.zeros((1, dim)), eye, [NOMINAL_SHARE], False)]
    if dim <= 50:
        fams.append(_family(np.zeros((1, dim)), wide_scale(dim) * eye, [WIDE_SHARE], False))
    return fams


def _em(x, w, mu, iterations: int = FIT_ITERATIONS):
    """Weighted EM for a Gaussian mixture from the means `mu`: (π, μ, Σ, log-likelihood per
    unit weight); covariances + `COV_FLOOR`·I; components that lose their points dropped."""
    d = x.shape[1]
    k = len(mu)
    cov = np.repeat(np.eye(d)[None], k, axis=0)
    pi = np.full(k, 1.0 / k)
    ll = -math.inf
    for _ in range(iterations):
        logr = np.empty((len(x), k))
        for j in range(k):
            chol = np.linalg.cholesky(cov[j])
            y = np.linalg.solve(chol, (x - mu[j]).T).T
            logr[:, j] = math.log(pi[j]) - 0.5 * np.sum(y * y, 1) - np.sum(np.log(np.diag(chol)))
        top = logr.max(axis=1, keepdims=True)
        r = np.exp(logr - top)
        tot = r.sum(axis=1, keepdims=True)
        ll = float(w @ (top[:, 0] + np.log(tot[:, 0]))) - 0.5 * d * math.log(2 * math.pi)
        r /= tot
        rw = r * w[:, None]
        nk = rw.sum(axis=0)
        keep = nk > 1e-4
        mu, cov, rw, nk = mu[keep], cov[keep], rw[:, keep], nk[keep]
        k = len(mu)
        pi = nk / nk.sum()
        mu = (rw.T @ x) / nk[:, None]
        for j in range(k):
            dx = x - mu[j]
            cov[j] = (rw[:, j, None] * dx).T @ dx / nk[j] + COV_FLOOR * np.eye(d)
    return pi, mu, cov, ll


def _fit(points, weights, means) -> list:
    """A Gaussian mixture fitted to weighted failure points by EM from the given means:
    [(weight, mean, covariance)]. Points are draws of φ restricted to F (weights their
    ratios), so the fit is the mixture closest to the optimal proposal."""
    x = np.asarray(points, np.float64)
    w = np.asarray(weights, np.float64)
    pi, mu, cov, _ll = _em(x, w / w.sum(), np.asarray(means, np.float64).reshape(-1, x.shape[1]).copy())
    return [(float(pi[j]), mu[j], cov[j]) for j in range(len(mu))]


def _widened(cov) -> np.ndarray:
    """2Σ + `WIDEN`·I: a copy whose tails outlast φ's where a fit from few points came out
    narrow, or where the failure set curves away from it."""
    return 2.0 * cov + WIDEN * np.eye(len(cov))


def _fitted_families(points, weights, means, share: float) -> list:
    """One family per fitted component, its share half the fit's and half uniform (a region
    with few points still gets its draws)."""
    fit = _fit(points, weights, means)
    k = len(fit)
    out = []
    for pj, m, c in fit:
        # each component twice: as fitted (sharp, where F is thin) and widened (its tails
        # outlast φ's where the fit's covariance, from few points, came out too narrow)
        w = share * (0.5 * pj + 0.5 / k)
        out.append(_family(m[None], np.linalg.cholesky(c), [0.5 * w], True))
        out.append(_family(m[None], np.linalg.cholesky(_widened(c)), [0.5 * w], True))
    return out


def _modes_family(modes, dim: int, share: float) -> _Family:
    """Unit-covariance components at the design points, weighted half uniformly and half by
    their first-order probabilities."""
    betas = np.linalg.norm(modes, axis=1)
    form = np.exp(-0.5 * (betas**2 - betas.min() ** 2))
    w = 0.5 / len(modes) + 0.5 * form / form.sum()
    return _family(modes, np.eye(dim), share * w / w.sum(), True)


def _span(*centres) -> np.ndarray:
    """An orthonormal basis (D, r) of the span of the rows of `centres` (falsify's design
    points and the distinct failure points near them): the directions failure lies in."""
    c = np.concatenate([np.asarray(x, np.float64).reshape(-1, x.shape[-1]) for x in centres if len(x)])
    _u, s, vt = np.linalg.svd(c, full_matrices=False)
    return vt[s > 1e-9 * max(float(s.max()), 1e-300)].T


def _projected_mean(x, w, basis) -> np.ndarray:
    """The w-weighted mean of the rows of x, projected onto the columns of `basis`."""
    return basis @ (basis.T @ ((w / w.sum()) @ x))


def _shifted_means(points, weights, centres, basis) -> np.ndarray:
    """Above `FIT_DIM`: each centre moved to the weighted mean of the points nearest it,
    projected onto `basis` (K, D). The points' mean in the D − r directions failure does not
    depend on is noise of size √(D/n) (2.9 for the subset runs' levels in D = 500), and a
    mean that far off multiplies the ratios' second moment by e^{‖noise‖²}; in the failure
    directions it moves the centre from the nearest failure to where failure is likeliest."""
    x = np.asarray(points, np.float64).reshape(-1, centres.shape[1])
    w = np.asarray(weights, np.float64)
    out = np.array(centres, np.float64, copy=True)
    if not len(x) or not basis.shape[1]:
        return out
    near = _nearest(x, centres)
    for j in range(len(centres)):
        sel = near == j
        if sel.sum() >= 2 and w[sel].sum() > 0:
            out[j] = _projected_mean(x[sel], w[sel], basis)
    return out


def _design_families(points, weights, design, share: float, failures=None, basis=None) -> list:
    """One Gaussian per design point, fitted (D ≤ `FIT_DIM`) to the weighted points nearest
    it (covariance + `COV_FLOOR`·I; N(z*, I) where fewer than D + 2 points are nearest or D
    is larger): a region's whole extent in one component, where the fitted mixture splits it
    into pieces whose tails leave gaps (a thin slab, wide in the other D − 1 directions).
    Shares uniform, or with `failures` (z, their ratios) half in proportion to each region's
    part of p̂: a region's weights then come out near the others'."""
    d = design.shape[1]
    x = np.asarray(points, np.float64).reshape(-1, d)
    w = np.asarray(weights, np.float64)
    k = len(design)
    shares = np.full(k, 1.0 / k)
    if failures is not None and len(failures[0]):
        c = np.bincount(_nearest(failures[0], design), weights=failures[1], minlength=k)
        if c.sum() > 0:
            shares = 0.5 * c / c.sum() + 0.5 / k
    near = _nearest(x, design) if len(x) else np.zeros(0, int)
    out = []
    for j, m in enumerate(design):
        sel = near == j
        mean, cov = m, np.eye(d)
        if d <= FIT_DIM and sel.sum() >= d + 2 and w[sel].sum() > 0:
            ww = w[sel] / w[sel].sum()
            mean = ww @ x[sel]
            dx = x[sel] - mean
            cov = (ww[:, None] * dx).T @ dx + COV_FLOOR * np.eye(d)
        elif d > FIT_DIM and basis is not None and sel.sum() >= 2 and w[sel].sum() > 0:
            mean = _projected_mean(x[sel], w[sel], basis)  # as `_shifted_means`
        out.append(_family(mean[None], np.linalg.cholesky(cov), [share * shares[j]], True))
    return out


def _means(families) -> np.ndarray:
    """The distinct means of `families`, in order (the sharp and widened copies share one)."""
    m = np.concatenate([f.means for f in families])
    _u, first = np.unique(m, axis=0, return_index=True)
    return m[np.sort(first)]


def _checked_regions(modes, mode_fams) -> np.ndarray:
    """The regions a draw's failures are counted in: `modes`, and the fitted components' means
    at least `SEPARATION` from them and from each other (nearest the origin first). A pilot
    can find a region the modes miss (greedy by ‖z‖, at most `MAX_COMPONENTS`, they may all
    lie on the nearer one); its failures would count for the nearest mode, and two regions
    sampled at different rates, judged as one, show a tail that neither has."""
    kept = [np.asarray(m, np.float64) for m in modes]
    means = _means(mode_fams) if mode_fams else np.zeros((0, np.asarray(modes).shape[-1]))
    for m in means[np.argsort(np.linalg.norm(means, axis=1), kind="stable")]:
        if all(np.linalg.norm(m - q) > SEPARATION for q in kept):
            kept.append(m)
    return np.asarray(kept).reshape(-1, means.shape[1])


def _importance(ls: LimitState, key, n: int, points, point_w, modes, chunk: int, design=None):
    """The defensive-mixture stage: (Estimate, its pilot Estimate) (see the module notes)."""
    d = ls.dim
    design = np.zeros((0, d)) if design is None else np.asarray(design, np.float64).reshape(-1, d)
    fams = _defensive(d)
    high = d > FIT_DIM and len(modes) >= 1 and len(points) >= 2
    basis = _span(modes, design) if high else None
    if len(design):
        fams = fams + _design_families(points, point_w, design, DESIGN_SHARE, basis=basis)
    share = 1.0 - sum(float(np.exp(f.log_w).sum()) for f in fams)
    cells = None
    if d <= CELL_DIM and len(points):  # φ restricted to the cells round every point, in the modes' place
        cells = _CellShare(cells_around(np.concatenate([points, design])), math.log(share))
    fitted = cells is None and d <= FIT_DIM and len(modes) >= 1 and len(points) >= 2
    if fitted:
        mode_fams = _fitted_families(points, point_w, modes, share)
    elif high:
        mode_fams = [_modes_family(_shifted_means(points, point_w, modes, basis), d, share)]
    elif cells is not None:
        mode_fams = []
    elif len(modes):
        mode_fams = [_modes_family(modes, d, share)]
    else:  # nothing found: the nominal and wide shares alone
        total = sum(float(np.exp(f.log_w).sum()) for f in fams)
        fams = [f._replace(log_w=f.log_w - math.log(total)) for f in fams]
        mode_fams = []
    n_pilot = max(1, n // (2 * PILOTS))
    pts, wts = points, point_w / point_w.sum()
    # the modes' own regions are bounded where the mixture is fitted round them; above
    # FIT_DIM a mode is a raw failure whose φ/q is set by the D − r noise directions
    n_known = len(modes) if fitted else 0
    for r in range(PILOTS):
        # each pilot refits the mixture to its own weighted failures, with the points before
        regions = _checked_regions(modes, mode_fams) if fitted else modes
        pilot, fz, fv = _mixture_is(
            ls, fold(key, 2 + r), n_pilot, fams + mode_fams, chunk, "is pilot", regions, n_known, cells
        )
        if cells is not None and len(fz):  # a failure outside the cells: a region the points missed
            cells = cells._replace(cells=grow(cells.cells, fz))
        if not ((fitted or high or cells is not None) and len(fz) >= 20):
            break
        pts = np.concatenate([fz, pts])
        wts = np.concatenate([fv / fv.sum(), 0.5 * wts])
        if len(design):
            fams = _defensive(d) + _design_families(pts, wts, design, DESIGN_SHARE, (fz, fv), basis)
        if high:
            mode_fams = [_modes_family(_shifted_means(pts, wts, modes, basis), d, share)]
            continue
        if cells is not None:
            continue
        start = np.concatenate([_means(mode_fams), _regions([fz]).reshape(-1, d)])
        mode_fams = _fitted_families(pts, wts, start[:MAX_COMPONENTS], share)
    n_pilot *= r + 1
    regions = _checked_regions(modes, mode_fams) if fitted else modes
    est, _fz, _fv = _mixture_is(ls, fold(key, 1), n - n_pilot, fams + mode_fams, chunk, "is", regions, n_known, cells)
    diag = list(est.diagnostics)
    # a few percent between two sharp draws is no sign of a missed region or a heavy tail
    if est.p > 0 and pilot.p > 0 and not agree(est.p, max(est.cov, AGREE_FLOOR), pilot.p, max(pilot.cov, AGREE_FLOOR)):
        diag.insert(0, f"the pilot ({pilot.p:.2e}) and the final draw ({est.p:.2e}) disagree")
    comps = _means(mode_fams) if mode_fams else np.zeros((0, d))
    info = {**est.info, "components": comps, "pilot_p": pilot.p, "pilot_cov": pilot.cov, "fitted": fitted}
    if cells is not None:
        info.update(cells=len(cells.cells.mass), cell_mass=float(cells.cells.mass.sum()))
    est = est._replace(rollouts=float(n), info=info, trusted=not diag, diagnostics=tuple(diag))
    return est, pilot


def _pool(ests: dict) -> tuple[float, float]:
    """(p, sd of log p) of independent estimates pooled in log p by inverse variance."""
    inv = {k: 1.0 / max(log_sd(e.cov), 1e-9) ** 2 for k, e in ests.items()}
    total = sum(inv.values())
    return math.exp(sum(math.log(ests[k].p) * w for k, w in inv.items()) / total), 1.0 / math.sqrt(total)


def _disagreements(ests: dict) -> list[str]:
    names = list(ests)
    out = []
    for i, a in enumerate(names):
        for b in names[i + 1 :]:
            ea, eb = ests[a], ests[b]
            if not agree(ea.p, ea.cov, eb.p, eb.cov):
                out.append(f"{a} ({ea.p:.2e}) and {b} ({eb.p:.2e}) disagree beyond their intervals")
    return out


def _combine(stages: dict, bounds) -> tuple[float, tuple, float, bool, list[str]]:
    """(p, ci, cov, trusted, diagnostics) from the stages' estimates.

    The bounded-ratio stages (screen, is) err low when they err (a region missed, a heavy
    weight not yet drawn); the subset runs can miss a region their chains never entered, or
    share a bias that their spread cannot show. So: the trusted bounded stages must agree
    with each other, and they are the answer, pooled with the subset runs when those agree;
    subset runs below them missed a region (a note); subset runs above them, one subset run
    above the answer, or an untrusted bounded stage above it mean the answer misses a region
    (not trusted). Without a trusted bounded stage the trusted subset runs are the answer, if
    the screen confirms them with `CONFIRM_ESS` effective failures of its own. Either way the
    screen's two bounds must hold, and a mixture that saw more than `UNCOVERED` of its p̂
    where only the nominal and wide shares sample makes the answer not trusted.
    """
    usable = {k: e for k, e in stages.items() if e.trusted and e.p > 0 and math.isfinite(e.cov)}
    diag = [f"{k} not trusted: " + "; ".join(e.diagnostics) for k, e in stages.items() if not e.trusted]
    if not usable:
        found = [e for e in stages.values() if e.p > 0 and math.isfinite(e.cov)]
        if not found:
            hi = bounds[1]
            return 0.0, (0.0, hi), math.inf, False, [f"no failure found: only p < {hi:.2e} holds", *diag]
        best = min(found, key=lambda e: e.cov)
        return best.p, best.ci, best.cov, False, ["no stage's estimate can be trusted", *diag]
    bounded = {k: e for k, e in usable.items() if k in ("screen", "is")}
    rest = {k: e for k, e in usable.items() if k not in bounded}
    problems = _disagreements(bounded or rest)
    pooled = dict(bounded or rest)
    if not bounded:
        # the subset runs alone: their spread shows a region some runs miss, not a bias they
        # share (chains that cross a thin failure set too slowly); the screen, which assumes
        # nothing, must confirm them with a few weighted failures of its own
        scr = stages.get("screen")
        p_r, s_r = _pool(rest)
        cov_r = math.sqrt(math.expm1(s_r * s_r))
        confirmed = (
            scr is not None
            and scr.info.get("ess", 0.0) >= CONFIRM_ESS
            and math.isfinite(scr.cov)
            and agree(scr.p, scr.cov, p_r, cov_r)
        )
        if not confirmed:
            problems.append(
                "only the subset runs support the answer: the screen has too few failures to confirm it "
                "(raise --budget, or check with --method mc at a budget near 30/p)"
            )
    if bounded:
        p0, s0 = _pool(bounded)
        cov0 = math.sqrt(math.expm1(s0 * s0))
        for k, e in rest.items():
            if agree(e.p, e.cov, p0, cov0):
                pooled[k] = e
            elif e.p < p0:
                diag.append(f"{k} ({e.p:.2e}) lies below {p0:.2e}: its runs missed a region the mixture covers")
            else:
                problems.append(f"{k} ({e.p:.2e}) lies above {p0:.2e}: a region the mixture does not cover")
    p, s = _pool(pooled)
    # never a CoV below MIN_COV: there the weights' own estimate of their spread decides, and
    # on the bank's cases it under-stated the seed-to-seed error by 10-25%
    s = max(s, log_sd(MIN_COV))
    ci = (p * math.exp(-Z95 * s), min(1.0, p * math.exp(Z95 * s)))
    cov = math.sqrt(math.expm1(s * s))
    if problems:  # an interval that spans every trusted stage's
        ci = (min(e.ci[0] for e in usable.values()), max(e.ci[1] for e in usable.values()))
    # the bounded-ratio stages err low when they err (a missed region, a heavy weight not yet
    # drawn): one that is not trusted yet lies above the answer says the answer misses mass.
    # The screen's ratios are at most 2, so its few failures are judged by Bennett's bound
    # against the answer's upper 99% point, not by the CoV they cannot give
    for k in ("screen", "is"):
        e = stages.get(k)
        if e is None or k in pooled or not e.p > p or not math.isfinite(e.cov):
            continue
        if k == "screen":
            above = bounded_above(e.p, e.rollouts, e.info["ratio_bound"], p * math.exp(Z99 * s))
        else:
            above = not agree(e.p, e.cov, p, cov)
        if above:
            problems.append(f"{k} ({e.p:.2e}, not trusted) lies above the answer: a region the answer misses")
    sub = stages.get("subset")
    if sub is not None and "run_p" in sub.info:
        # one run's CoV: its Au–Beck one, or the runs' own spread where that is larger (the
        # chains' correlation makes the Au–Beck CoV of a short run optimistic)
        spread = float(sub.info.get("cov_runs", 0.0)) * math.sqrt(len(sub.info["run_p"]))
        spread = spread if math.isfinite(spread) else 0.0
        for r, (pr, cr) in enumerate(zip(sub.info["run_p"], sub.info["run_cov"])):
            if pr > p and not agree(pr, max(cr, spread), p, cov):
                problems.append(f"subset run {r} ({pr:.2e}) lies above the answer: a region the answer misses")
                break
    far = stages["is"].info.get("far_share", 0.0) if "is" in stages else 0.0
    if far > UNCOVERED and "is" not in pooled:
        problems.append(
            f"{far:.0%} of importance sampling's p comes from failures outside every region found: one is missed"
        )
    lo_b, hi_b = bounds
    if ci[1] < lo_b:
        problems.append(f"the interval lies below the plain screen's lower bound {lo_b:.2e}: a region is missed")
    if ci[0] > hi_b:
        problems.append(f"the interval lies above the screen's upper bound {hi_b:.2e}")
    return p, ci, cov, not problems, problems + diag


def _plain(ls: LimitState, key, budget: int, screen: Estimate, k_plain: int, n_plain: int, chunk: int):
    """Plain Monte Carlo with the rest of the budget, pooled with the screen's plain half:
    when the screen says that plain sampling sees `PLAIN_FAILURES` failures within the budget,
    nothing beats it (no assumption, a Wilson interval exact for any p)."""
    mc = monte_carlo(ls, key, budget - 2 * n_plain, chunk)
    k = k_plain + int(mc.info["failures"])
    n = n_plain + int(mc.rollouts)
    p = k / n
    est = mc._replace(
        p=p,
        ci=wilson_interval(k, n),
        cov=math.sqrt((1 - p) / (n * p)),
        rollouts=float(2 * n_plain + mc.rollouts),
        method="auto",
        trusted=True,
        diagnostics=(f"plain sampling: the screen's {k_plain} failures in {n_plain} say it resolves p in this budget",),
    )
    mc_stage = mc._replace(method="mc")
    return est._replace(
        info={
            **mc.info,
            "failures": k,
            "stages": {"screen": screen, "mc": mc_stage},
            "lower_bound": screen.info["lower_bound"],
            "upper_bound": screen.info["upper_bound"],
        }
    )


def auto(
    ls: LimitState,
    key,
    budget: int,
    *,
    runs: int = RUNS,
    falsify_options: FalsifyOptions = AUTO_FALSIFY,
    chunk: int = 16384,
) -> Estimate:
    """The staged estimate of the module notes within `budget` rollouts.

    Args:
        ls: the `LimitState`.
        key: a JAX PRNG key (every stage draws from its own fold of it).
        budget: rollouts in all (≥ `MIN_BUDGET`).
        runs: independent subset-simulation runs.
        falsify_options: the falsify stage's restarts and steps.

    Returns:
        `Estimate` (method "auto"); info: stages (name → that stage's Estimate: screen,
        subset, is, is pilot), components (K, D), the falsify result's beta, the screen's
        bounds, and the shares spent. When falsify leaves fewer than 100 rollouts for
        importance sampling, the answer is the screen's and the subset runs' (stages screen
        and subset), not trusted, its first diagnostic saying so; no exception.

    Example:
        >>> from dubins_jax.rare_events import linear_limit_state
        >>> est = auto(linear_limit_state(4.0, 3), jax.random.PRNGKey(0), 20_000)   # p = 3.167e-5
        >>> est.trusted, abs(est.p / 3.167e-5 - 1) < 0.1, sorted(est.info["stages"])
        (True, True, ['is', 'is pilot', 'screen', 'subset'])
    """
    budget = int(budget)
    if budget < MIN_BUDGET:
        raise ValueError(f"--budget = {budget}: auto needs at least {MIN_BUDGET} rollouts")
    n_screen = int(SCREEN_SHARE * budget)
    screen, z, g, bounds = _screen(ls, fold(key, 0), n_screen, chunk)
    k_plain, n_plain = screen.info["plain_failures"], n_screen // 2
    if k_plain >= PLAIN_SEEN and k_plain / n_plain * budget >= PLAIN_FAILURES:
        return _plain(ls, fold(key, 4), budget, screen, k_plain, n_plain, chunk)
    fal = _falsify(ls, fold(key, 1), z, g, falsify_options)
    spent = n_screen + (fal.rollouts if fal is not None else 0.0)
    n_subset = int(SUBSET_SHARE * budget)
    sub = subset_simulation(
        ls,
        fold(key, 2),
        n_per_level=max(100, int(n_subset / runs / (1 + 0.9 * 8)) // 10 * 10),
        budget=n_subset,
        runs=runs,
    )
    spent += sub.rollouts
    sub_fail = sub.samples[sub.g <= 0] if len(sub.g) else np.zeros((0, ls.dim))
    # the runs' final levels (draws of φ restricted to g ≤ their last threshold, a set that
    # holds F): a mixture fitted to them covers F with a margin, where one fitted to the
    # failures alone covers only the part of F the chains happened to reach
    sub_pts = sub.samples[np.isfinite(sub.g)] if len(sub.g) and sub.p > 0 else np.zeros((0, ls.dim))
    # the mixture's points: every failure seen, the screen's weighted by their ratios (they are
    # draws of q, not of φ), the subset's (draws of φ restricted to F, roughly) and falsify's alike
    fpts = _falsify_points(fal).reshape(-1, ls.dim)
    points = np.concatenate([screen.samples.reshape(-1, ls.dim), sub_pts, fpts])
    # tempered: the wide share's failures have ratios far below the plain share's, yet they
    # are what shows a region plain draws rarely reach
    sw = (
        _tempered(screen.weights / screen.weights.max(), 0.5 * len(screen.weights))
        if len(screen.weights)
        else np.zeros(0)
    )
    sw = sw / sw.sum() if len(sw) else sw
    point_w = np.concatenate([sw, np.full(len(sub_pts), 1.0 / max(len(sub_pts), 1)), np.full(len(fpts), 0.2)])
    # a mean far beyond the first-order index of what is known, β = −Φ⁻¹(p), is a poor one:
    # its ratios' variance grows as e^{‖m‖²} (raw failures in high D lie at ‖z‖ ≈ √D)
    known = max([e.p for e in (screen, sub) if e.p > 0] or [0.0])
    modes = _regions([screen.samples, _falsify_points(fal), sub_fail], beta_cap=_beta_index(known))
    modes = modes.reshape(-1, ls.dim)
    n_is = int(budget - spent)
    fal_n = float(fal.rollouts) if fal is not None else 0.0
    if n_is >= 100:
        is_est, pilot = _importance(ls, fold(key, 3), n_is, points, point_w, modes, chunk, _design(fal))
        spent += is_est.rollouts
        stages = {"screen": screen, "subset": sub, "is": is_est}
        p, ci, cov, trusted, diag = _combine(stages, bounds)
        shown, extra = is_est, {"is pilot": pilot}
    else:  # failure as data: what the screen and the subset runs say, not trusted
        stages = {"screen": screen, "subset": sub}
        p, ci, cov, _ok, diag = _combine(stages, bounds)
        trusted = False
        diag.insert(
            0,
            f"the budget ({budget}) was spent before importance sampling (falsify took {fal_n:.0f} "
            "rollouts): only the screen and the subset runs answer; raise --budget",
        )
        shown, extra = sub, {}
    info = {
        "stages": {**stages, **extra},
        "components": modes,
        "beta": fal.beta if fal is not None else math.inf,
        "lower_bound": bounds[0],
        "upper_bound": bounds[1],
        "screen_rollouts": float(n_screen),
        "falsify_rollouts": fal_n,
        "subset_rollouts": sub.rollouts,
        "is_rollouts": stages["is"].rollouts if "is" in stages else 0.0,
    }
    return Estimate(
        p,
        ci,
        cov,
        float(spent),
        "auto",
        shown.samples,
        shown.g,
        shown.weights,
        info,
        trusted=trusted,
        diagnostics=tuple(diag),
    )


__all__ = ["auto", "wide_scale", "MIN_BUDGET", "AUTO_FALSIFY"]
