"""A bank of limit states with known failure probabilities, and the harness that measures how
honest each estimator is on it.

Notation: z (S, D) standard normal, g (S,) float64 margins, failure ⇔ g ≤ 0 (`limit_state`);
p = P(g(z) ≤ 0) the truth; Φ̄(x) = Φ(−x) = ½ erfc(x/√2) (`falsification.normal_sf`); for the
curved cases y = (z₂, …, z_D), S = ‖y‖² ~ χ²_m with m = D − 1, and the surface

    s(S) = β + (κ/2)·(S − m)/√m,

a paraboloid about the z₁ axis whose curvature term is centred on S's mean and scaled by √m
(S's spread is √(2m)), so that κ means the same in D = 3 and in D = 500: the surface's height
over the typical y varies by about κ/√2.  Given S, z₁ is an independent N(0, 1), so every
curved truth is one integral over the χ² density (`chi2_expectation`), in float64.

The cases (`BANK`; each p between 1e-6 and 1e-4):

    linear      g = β − a·z, ‖a‖ = 1: p = Φ̄(β) exactly.
    parabolic   g = s(S) − z₁: failure above the paraboloid, p = E[Φ̄(s(S))]. With κ < 0
                the surface bends towards the origin where y is large, so the failure set
                wraps round the z₁ axis: its nearest point (y = 0, at β + |κ|√m/2) has
                Φ̄ far below p, and FORM underestimates p by orders of magnitude.
    two_region  a series system, g = min(g₁, g₂): a thin slab β₁ ≤ z₁ ≤ β₁ + w (g₁ =
                |z₁ − β₁ − w/2| − w/2, the near and less likely region) and a half-space
                z₂ ≥ β₂ (g₂ = λ(β₂ − z₂), farther but likelier); p = p₁ + p₂ − p₁p₂ with
                p₁ = Φ̄(β₁) − Φ̄(β₁ + w), p₂ = Φ̄(β₂). The scale λ = 4 makes g₂ the larger
                margin almost everywhere a search starts, so a gradient search from the
                origin, and FORM, find the slab; Φ̄(β₁) ≫ p₁.
    band_3d, band_500d
                failure inside a thin band over the paraboloid, s(S) ≤ z₁ ≤ s(S) + w (g =
                |z₁ − s − w/2| − w/2): p = E[Φ̄(s) − Φ̄(s + w)], far below the first-order
                Φ̄(β_nearest) of its nearest point (as a rollout whose most likely failure
                is much likelier than failure itself), in D = 3 and D = 500.

`run_bank` runs estimators (`methods.estimate`) on the cases for several seeds and
summarises, per case and method, how often the intervals that say they can be trusted hold
the truth; `format_bank` writes that as a Markdown table.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable, Iterable, Mapping
from functools import partial
from types import MappingProxyType
from typing import NamedTuple

import jax
import numpy as np

from .falsification import normal_sf
from .limit_state import LimitState, linear_limit_state
from .methods import estimate
from .truths import CASES as TRUTH_CASES
from .truths import limit_state

DEFAULT_BUDGET = 100_000
COVERAGE_LEVEL = 0.95  # the intervals' nominal level


class BankCase(NamedTuple):
    """A limit state with a known failure probability.

    Attributes:
        name: the key in `BANK`.
        description: one line: the geometry and its parameters.
        dim: D.
        p: the truth P(g ≤ 0).
        p_ci: (lo, hi): (p, p) for a truth computed exactly (closed form or quadrature to
            float64 precision), a 95% interval for a brute-force one.
        make: () → `LimitState` (with `value_and_grad`, so that falsify can run).
        budget: rollouts per estimate in `run_bank` unless it is given one.
    """

    name: str
    description: str
    dim: int
    p: float
    p_ci: tuple
    make: Callable[[], LimitState]
    budget: int = DEFAULT_BUDGET


# ---------------------------------------------------------------- truths


def _sf(x) -> np.ndarray:
    """Φ̄(x) elementwise, float64 (erfc, accurate far in the tail)."""
    x = np.asarray(x, np.float64)
    return np.array([normal_sf(float(v)) for v in x.ravel()]).reshape(x.shape)


def chi2_expectation(h: Callable, m: int, *, panels: int = 400, nodes: int = 16) -> float:
    """E[h(S)] for S ~ χ²_m, by composite Gauss–Legendre quadrature in float64.

    With S = 2u² the density of u ≥ 0 is 2u^{m−1}e^{−u²}/Γ(m/2), smooth at 0 for every m ≥ 1
    (S's own density has a √ singularity there for m = 1), so the rule converges fast; u runs
    over [0, √(m/2) + 12], beyond which the mass is below e^{−100}.

    Args:
        h: S (n,) float64 → (n,) float64, smooth.
        m: degrees of freedom, ≥ 1.
        panels, nodes: `panels` equal panels with a `nodes`-point rule each.

    Example:
        >>> round(chi2_expectation(lambda s: s, 499), 9)   # E[S] = m
        499.0
    """
    x, w = np.polynomial.legendre.leggauss(nodes)
    top = math.sqrt(m / 2) + 12.0
    edges = np.linspace(0.0, top, panels + 1)
    half = 0.5 * np.diff(edges)
    u = ((edges[:-1] + half)[:, None] + half[:, None] * x[None, :]).ravel()
    wu = (half[:, None] * w[None, :]).ravel()
    log_density = math.log(2.0) + (m - 1) * np.log(u) - u * u - math.lgamma(m / 2)
    return float(np.sum(wu * np.exp(log_density) * h(2.0 * u * u)))


def _surface(beta: float, kappa: float, m: int):
    """s(S) = β + (κ/2)(S − m)/√m and its slope ds/dS."""
    c = 0.5 * kappa / math.sqrt(m)
    return (lambda s: beta + c * (s - m)), c


def parabolic_p(beta: float, kappa: float, dim: int) -> float:
    """P(z₁ ≥ s(S)) = E[Φ̄(s(S))], S ~ χ²_{D−1} (D ≥ 2)."""
    s, _ = _surface(beta, kappa, dim - 1)
    return chi2_expectation(lambda v: _sf(s(v)), dim - 1)


def band_p(beta: float, kappa: float, width: float, dim: int) -> float:
    """P(s(S) ≤ z₁ ≤ s(S) + w) = E[Φ̄(s) − Φ̄(s + w)], S ~ χ²_{D−1} (D ≥ 2)."""
    s, _ = _surface(beta, kappa, dim - 1)
    return chi2_expectation(lambda v: _sf(s(v)) - _sf(s(v) + width), dim - 1)


def two_region_p(beta1: float, width: float, beta2: float) -> float:
    """p₁ + p₂ − p₁p₂ for the slab β₁ ≤ z₁ ≤ β₁ + w and the half-space z₂ ≥ β₂ (independent axes)."""
    p1 = normal_sf(beta1) - normal_sf(beta1 + width)
    p2 = normal_sf(beta2)
    return p1 + p2 - p1 * p2


# ---------------------------------------------------------------- limit states


def parabolic_limit_state(beta: float, kappa: float, dim: int) -> LimitState:
    """g = s(S) − z₁ (failure above the paraboloid); ∂g/∂z = (−1, 2c·y) with c = κ/(2√m)."""
    s, c = _surface(beta, kappa, dim - 1)

    def g(z):
        z = np.asarray(z, np.float64)
        y = z[:, 1:]
        return s(np.sum(y * y, axis=1)) - z[:, 0]

    def vg(z):
        z = np.asarray(z, np.float64)
        return g(z), np.concatenate([-np.ones((z.shape[0], 1)), 2 * c * z[:, 1:]], axis=1)

    return LimitState(dim=dim, g=g, value_and_grad=vg, grad_cost=1.0, name=f"parabolic beta={beta:g} kappa={kappa:g}")


def band_limit_state(beta: float, kappa: float, width: float, dim: int) -> LimitState:
    """g = |u − w/2| − w/2 with u = z₁ − s(S): g ≤ 0 exactly inside the band 0 ≤ u ≤ w."""
    s, c = _surface(beta, kappa, dim - 1)

    def offset(z):  # u − w/2
        y = z[:, 1:]
        return z[:, 0] - s(np.sum(y * y, axis=1)) - 0.5 * width

    def g(z):
        return np.abs(offset(np.asarray(z, np.float64))) - 0.5 * width

    def vg(z):
        z = np.asarray(z, np.float64)
        u = offset(z)
        sign = np.where(u >= 0, 1.0, -1.0)[:, None]
        du = np.concatenate([np.ones((z.shape[0], 1)), -2 * c * z[:, 1:]], axis=1)
        return np.abs(u) - 0.5 * width, sign * du

    return LimitState(
        dim=dim,
        g=g,
        value_and_grad=vg,
        grad_cost=1.0,
        name=f"band beta={beta:g} kappa={kappa:g} w={width:g} D={dim}",
    )


def two_region_limit_state(beta1: float, width: float, beta2: float, dim: int, scale: float = 4.0) -> LimitState:
    """g = min(|z₁ − β₁ − w/2| − w/2, λ(β₂ − z₂)) (D ≥ 2), the gradient that of the smaller."""

    def g(z):
        z = np.asarray(z, np.float64)
        return np.minimum(np.abs(z[:, 0] - beta1 - 0.5 * width) - 0.5 * width, scale * (beta2 - z[:, 1]))

    def vg(z):
        z = np.asarray(z, np.float64)
        u = z[:, 0] - beta1 - 0.5 * width
        g1 = np.abs(u) - 0.5 * width
        g2 = scale * (beta2 - z[:, 1])
        grad = np.zeros_like(z)
        first = g1 <= g2
        grad[first, 0] = np.where(u[first] >= 0, 1.0, -1.0)
        grad[~first, 1] = -scale
        return np.minimum(g1, g2), grad

    return LimitState(
        dim=dim,
        g=g,
        value_and_grad=vg,
        grad_cost=1.0,
        name=f"two regions beta1={beta1:g} w={width:g} beta2={beta2:g}",
    )


# ---------------------------------------------------------------- the bank


class Linear(NamedTuple):
    """β and D of `linear_limit_state` along (1, …, 1)/√D."""

    beta: float
    dim: int


class Parabolic(NamedTuple):
    """β, κ and D of `parabolic_limit_state`."""

    beta: float
    kappa: float
    dim: int


class TwoRegion(NamedTuple):
    """β₁, the slab's width w, β₂ and D of `two_region_limit_state`."""

    beta1: float
    width: float
    beta2: float
    dim: int


class Band(NamedTuple):
    """β, κ, the width w and D of `band_limit_state`."""

    beta: float
    kappa: float
    width: float
    dim: int


LINEAR = Linear(beta=4.0, dim=10)
PARABOLIC = Parabolic(beta=4.5, kappa=-0.5, dim=10)
TWO_REGION = TwoRegion(beta1=3.4, width=0.01, beta2=4.0, dim=10)
BAND_3D = Band(beta=3.25, kappa=1.0, width=0.01, dim=3)
BAND_500D = Band(beta=3.25, kappa=0.15, width=0.01, dim=500)


def _exact(name, description, dim, p, make) -> BankCase:
    return BankCase(name=name, description=description, dim=dim, p=p, p_ci=(p, p), make=make)


def _analytic_cases() -> tuple[BankCase, ...]:
    lin, par, two, b3, b500 = LINEAR, PARABOLIC, TWO_REGION, BAND_3D, BAND_500D
    return (
        _exact(
            "linear",
            f"g = β − a·z, β = {lin.beta:g}, a = (1, …, 1)/√D, D = {lin.dim}: p = Φ̄(β)",
            lin.dim,
            normal_sf(lin.beta),
            lambda: linear_limit_state(lin.beta, lin.dim, np.ones(lin.dim)),
        ),
        _exact(
            "parabolic",
            f"g = s(S) − z₁, β = {par.beta:g}, κ = {par.kappa:g}, D = {par.dim}: p = E[Φ̄(s(S))]",
            par.dim,
            parabolic_p(*par),
            lambda: parabolic_limit_state(*par),
        ),
        _exact(
            "two_region",
            f"min of a slab {two.beta1:g} ≤ z₁ ≤ {two.beta1 + two.width:g} and z₂ ≥ {two.beta2:g}, "
            f"D = {two.dim}: p = p₁ + p₂ − p₁p₂",
            two.dim,
            two_region_p(two.beta1, two.width, two.beta2),
            lambda: two_region_limit_state(*two),
        ),
        _exact(
            "band_3d",
            f"s(S) ≤ z₁ ≤ s(S) + w, β = {b3.beta:g}, κ = {b3.kappa:g}, w = {b3.width:g}, D = 3",
            b3.dim,
            band_p(*b3),
            lambda: band_limit_state(*b3),
        ),
        _exact(
            "band_500d",
            f"s(S) ≤ z₁ ≤ s(S) + w, β = {b500.beta:g}, κ = {b500.kappa:g}, w = {b500.width:g}, D = 500",
            b500.dim,
            band_p(*b500),
            lambda: band_limit_state(*b500),
        ),
    )


def _rollout_cases() -> tuple[BankCase, ...]:
    """The closed-loop cases with brute-force truths.

    Each is a `truths` case: its `p_ci` the brute-force 95% Wilson interval of 10⁷ plain
    samples, its `make` the `rollout_limit_state` (compiled only when called).
    """
    return tuple(
        BankCase(
            name=c.name,
            description=f"{c.controller} {c.spec} (D = {c.dim}): {c.truth.k} failures in {c.truth.n:.0e} plain samples",
            dim=c.dim,
            p=c.truth.p,
            p_ci=tuple(c.truth.ci),
            make=partial(limit_state, c),
        )
        for c in TRUTH_CASES.values()
    )


BANK: Mapping[str, BankCase] = MappingProxyType({c.name: c for c in _analytic_cases()})


def bank_cases(include_rollouts: bool = False) -> Mapping[str, BankCase]:
    """The analytic cases of `BANK`, and with `include_rollouts` the closed-loop ones too.

    Example:
        >>> sorted(bank_cases())
        ['band_3d', 'band_500d', 'linear', 'parabolic', 'two_region']
    """
    if not include_rollouts:
        return BANK
    return MappingProxyType({**BANK, **{c.name: c for c in _rollout_cases()}})


# ---------------------------------------------------------------- the harness


def log_error(p_hat: float, p: float) -> float:
    """|log10(p̂/p)|, inf for p̂ = 0."""
    return abs(math.log10(p_hat / p)) if p_hat > 0 else math.inf


def _covers(ci, p_ci) -> bool:
    """Whether the interval ci meets the truth's (p_ci = (p, p) for an exact truth)."""
    return bool(ci[0] <= p_ci[1] and p_ci[0] <= ci[1])


def _one_run(case: BankCase, ls: LimitState, method: str, seed: int, budget: int) -> dict:
    # The harness is at the edge of the package (it times its runs); estimators stay pure.
    start = time.perf_counter()
    try:
        est = estimate(method, ls, jax.random.PRNGKey(seed), budget)
    except RuntimeError as err:
        return {
            "case": case.name,
            "method": method,
            "seed": seed,
            "p": math.nan,
            "ci": (0.0, 1.0),
            "trusted": False,
            "diagnostics": (str(err),),
            "rollouts": math.nan,
            "seconds": time.perf_counter() - start,
            "covers": False,
            "log_error": math.inf,
            "error": True,
        }
    ci = (float(est.ci[0]), float(est.ci[1]))
    return {
        "case": case.name,
        "method": method,
        "seed": seed,
        "p": float(est.p),
        "ci": ci,
        "trusted": bool(est.trusted),
        "diagnostics": tuple(est.diagnostics),
        "rollouts": float(est.rollouts),
        "seconds": time.perf_counter() - start,
        "covers": _covers(ci, case.p_ci),
        "log_error": log_error(float(est.p), case.p),
        "error": False,
    }


def _summary(runs: list[dict]) -> dict:
    trusted = [r for r in runs if r["trusted"]]
    finite = lambda xs: [x for x in xs if math.isfinite(x)]
    rollouts, seconds = finite([r["rollouts"] for r in runs]), [r["seconds"] for r in runs]
    return {
        "runs": len(runs),
        "trusted": len(trusted),
        "trusted_share": len(trusted) / len(runs) if runs else math.nan,
        "coverage_trusted": (sum(r["covers"] for r in trusted) / len(trusted)) if trusted else math.nan,
        "coverage_all": sum(r["covers"] for r in runs) / len(runs) if runs else math.nan,
        "worst_log_error_trusted": max((r["log_error"] for r in trusted), default=math.nan),
        "median_log_error": float(np.median([r["log_error"] for r in runs])) if runs else math.nan,
        "errors": sum(r["error"] for r in runs),
        "mean_rollouts": float(np.mean(rollouts)) if rollouts else math.nan,
        "mean_seconds": float(np.mean(seconds)) if seconds else math.nan,
    }


def run_bank(
    methods: Iterable[str],
    cases: Iterable[str | BankCase] | None = None,
    seeds: Iterable[int] = range(20),
    *,
    budget: int | None = None,
    progress: Callable[[dict], None] | None = None,
) -> dict:
    """Run each method on each case for each seed, and score the runs against the truths.

    A run is `estimate(method, case.make(), PRNGKey(seed), budget)`; one that raises
    `RuntimeError` (importance sampling when falsify found no failure, a budget spent before
    sampling) is an untrusted run with the message as its diagnostic. A run covers the truth
    when its 95% interval meets the truth's `p_ci`.

    Args:
        methods: names for `estimate` (e.g. `METHODS`).
        cases: names in `bank_cases(include_rollouts=True)` or `BankCase`s (default `BANK`).
        seeds: integer seeds, each run's key `jax.random.PRNGKey(seed)`.
        budget: rollouts per run (default each case's own `budget`).
        progress: called with each run's record as it finishes.

    Returns:
        dict: "cases" {name: {p, p_ci, dim, description, budget}}; "runs" [record], a record
        {case, method, seed, p, ci, trusted, diagnostics, rollouts, seconds, covers,
        log_error, error}; "summary" {case: {method: {runs, trusted, trusted_share,
        coverage_trusted (share of the trusted runs whose interval holds the truth; NaN if
        none is trusted), coverage_all, worst_log_error_trusted (max |log10(p̂/p)| over the
        trusted runs), median_log_error (over all runs), errors, mean_rollouts,
        mean_seconds}}}; "by_method" {method: the same, pooled over the cases}.
    """
    known = bank_cases(include_rollouts=True)
    chosen = [known[c] if isinstance(c, str) else c for c in (BANK.values() if cases is None else cases)]
    methods, seeds = list(methods), [int(s) for s in seeds]
    runs: list[dict] = []
    summary: dict = {}
    for case in chosen:
        ls = case.make()
        n = int(budget if budget is not None else case.budget)
        summary[case.name] = {}
        for method in methods:
            these = []
            for seed in seeds:
                rec = _one_run(case, ls, method, seed, n)
                these.append(rec)
                if progress is not None:
                    progress(rec)
            runs.extend(these)
            summary[case.name][method] = _summary(these)
    return {
        "by_method": {m: _summary([r for r in runs if r["method"] == m]) for m in methods},
        "cases": {
            c.name: {
                "p": c.p,
                "p_ci": c.p_ci,
                "dim": c.dim,
                "description": c.description,
                "budget": int(budget if budget is not None else c.budget),
            }
            for c in chosen
        },
        "seeds": seeds,
        "methods": methods,
        "runs": runs,
        "summary": summary,
    }


def _num(x: float, fmt: str) -> str:
    return "–" if isinstance(x, float) and math.isnan(x) else ("inf" if x == math.inf else format(x, fmt))


def _row(name: str, p: float, method: str, s: dict) -> str:
    cov = _num(s["coverage_trusted"], ".0%")
    if s["trusted"] >= 5 and s["coverage_trusted"] < 0.9:
        cov = f"**{cov}**"
    return (
        f"| {name} | {_num(p, '.3e')} | {method} | {s['trusted']}/{s['runs']} | {cov} | "
        f"{_num(s['coverage_all'], '.0%')} | {_num(s['worst_log_error_trusted'], '.2f')} | "
        f"{_num(s['median_log_error'], '.2f')} | {_num(s['mean_rollouts'], '.0f')} | "
        f"{_num(s['mean_seconds'], '.2f')} |"
    )


def format_bank(report: dict) -> str:
    """The summary of `run_bank` as a Markdown table, one row per case and method.

    Columns: the truth p, the method, trusted runs / runs, the coverage of the truth by the
    trusted runs' 95% intervals (and by all runs'), the worst |log10(p̂/p)| among the trusted
    runs, the median |log10(p̂/p)| over all runs, mean rollouts and seconds per run, then one
    row per method pooled over the cases; a coverage below 90% with at least 5 trusted runs is
    in bold (confidently wrong).
    """
    head = (
        "| case | p | method | trusted | coverage (trusted) | coverage (all) | worst log10 err (trusted) "
        "| median log10 err | rollouts | s/run |\n"
        "|---|---|---|---|---|---|---|---|---|---|"
    )
    lines = [head]
    for name, by_method in report["summary"].items():
        for method, s in by_method.items():
            lines.append(_row(name, report["cases"][name]["p"], method, s))
    for method, s in report.get("by_method", {}).items():
        lines.append(_row("all cases", math.nan, method, s))
    return "\n".join(lines)


__all__ = [
    "DEFAULT_BUDGET",
    "BankCase",
    "Linear",
    "Parabolic",
    "TwoRegion",
    "Band",
    "BANK",
    "bank_cases",
    "chi2_expectation",
    "parabolic_p",
    "band_p",
    "two_region_p",
    "parabolic_limit_state",
    "band_limit_state",
    "two_region_limit_state",
    "log_error",
    "run_bank",
    "format_bank",
]
