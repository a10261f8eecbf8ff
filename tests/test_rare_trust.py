"""When an interval can be trusted: the checks of `rare_events.trust` against known answers,
subset simulation's independent runs, and `auto` on limit states with known p."""

import math

import jax
import numpy as np
import pytest

from dubins_jax.rare_events import BANK, linear_limit_state, normal_sf
from dubins_jax.rare_events.auto_estimate import auto, wide_scale
from dubins_jax.rare_events.estimators import subset_simulation
from dubins_jax.rare_events.methods import estimate
from dubins_jax.rare_events.trust import (
    MAX_KHAT,
    agree,
    bounded_above,
    chi2_quantile,
    lognormal_interval,
    pareto_khat,
    poisson_bounds,
    spread_statistic,
    weighted_checks,
)


@pytest.mark.parametrize("alpha", [1.5, 2.0, 4.0])
def test_pareto_khat_recovers_the_tail_index(alpha):
    """Pareto(α) has tail shape k = 1/α."""
    x = np.random.default_rng(1).pareto(alpha, 50_000) + 1.0
    assert pareto_khat(x) == pytest.approx(1.0 / alpha, abs=0.08)


def test_pareto_khat_of_a_light_tail_is_small_and_needs_data():
    assert pareto_khat(np.random.default_rng(2).random(20_000)) < 0.1  # bounded: k < 0
    assert math.isnan(pareto_khat(np.ones(10)))


def test_chi2_quantile_against_tabled_values():
    # 99% points: 1 → 6.635, 3 → 11.345, 10 → 23.209, 100 → 135.807
    for dof, q in ((3, 11.345), (10, 23.209), (100, 135.807)):
        assert chi2_quantile(dof) == pytest.approx(q, rel=0.01)
    assert chi2_quantile(1) == pytest.approx(6.635, rel=0.01)


def test_poisson_bounds_are_exact_at_their_level():
    """P(X ≥ k | n·lo) = α and P(X ≤ k | n·hi) = α, by the Poisson sums themselves."""
    alpha = 1e-3
    for k in (0, 1, 5, 40):
        lo, hi = poisson_bounds(k, 1000, alpha)
        lam_hi = hi * 1000
        p_le = sum(math.exp(i * math.log(lam_hi) - lam_hi - math.lgamma(i + 1)) for i in range(k + 1))
        assert p_le == pytest.approx(alpha, rel=1e-6)
        if k:
            lam_lo = lo * 1000
            p_lt = sum(math.exp(i * math.log(lam_lo) - lam_lo - math.lgamma(i + 1)) for i in range(k))
            assert 1 - p_lt == pytest.approx(alpha, rel=1e-6)
    assert poisson_bounds(0, 1000)[0] == 0.0


def _binomial_tail(k: int, n: int, q: float) -> float:
    """P(X ≥ k), X ~ Binomial(n, q), summed exactly in log space."""
    log_c = math.lgamma(n + 1)
    terms = [
        log_c - math.lgamma(i + 1) - math.lgamma(n - i + 1) + i * math.log(q) + (n - i) * math.log1p(-q)
        for i in range(k, min(n, k + 400) + 1)
    ]
    top = max(terms)
    return math.exp(top) * sum(math.exp(t - top) for t in terms)


@pytest.mark.parametrize("p0", [1e-5, 3e-5, 1e-4, 1e-3])
def test_bounded_above_keeps_its_level_for_the_worst_bounded_terms(p0):
    """B·Bernoulli(p0/B) has the largest variance of any terms in [0, B] with mean p0: the
    smallest count flagged must be one that such terms reach with probability ≤ α (exact
    binomial sums), and the count below it one they reach more often than α/100."""
    n, b, alpha = 15_000, 2.0, 0.01
    k = next(k for k in range(1, n) if bounded_above(b * k / n, n, b, p0, alpha))
    assert _binomial_tail(k, n, p0 / b) <= alpha
    assert not bounded_above(b * (k - 1) / n, n, b, p0, alpha)
    assert _binomial_tail(k - 1, n, p0 / b) > alpha / 100 or k == 1
    assert not bounded_above(p0, n, b, p0) and not bounded_above(0.5 * p0, n, b, p0)


def test_weighted_checks_flag_few_or_dominated_weights():
    ok, reasons = weighted_checks(np.ones(100))
    assert ok["ess"] == pytest.approx(100) and not reasons
    _few, reasons = weighted_checks(np.ones(5))
    assert any("effective" in r for r in reasons)
    _, reasons = weighted_checks(np.r_[np.ones(99), 1e4])
    assert any("carries" in r for r in reasons)


def test_agreement_and_spread():
    assert agree(1e-5, 0.1, 1.1e-5, 0.1)
    assert not agree(1e-5, 0.05, 3e-5, 0.05)
    lo, hi = lognormal_interval(1e-5, 0.2)
    assert lo < 1e-5 < hi and hi / 1e-5 == pytest.approx(1e-5 / lo)
    # runs that agree with their CoVs: X near its degrees of freedom; runs decades apart: far above
    assert spread_statistic(np.log([1e-5, 1.1e-5, 0.95e-5]), [0.01] * 3) < chi2_quantile(2)
    assert spread_statistic(np.log([1e-5, 1e-7, 3e-6]), [0.01] * 3) > chi2_quantile(2)


def test_a_single_subset_run_is_never_trusted():
    est = subset_simulation(linear_limit_state(4.0, 3), jax.random.PRNGKey(0), n_per_level=1000)
    assert not est.trusted and "single run" in est.diagnostics[-1]
    assert "UNTRUSTED" in est.line()


def test_subset_runs_that_disagree_are_not_trusted():
    """On the two-region series system the chains of each run settle in whichever region
    they enter: the runs' spread exceeds their CoVs, or some reach no failure."""
    case = BANK["two_region"]
    flagged = 0
    for seed in range(4):
        est = estimate("subset", case.make(), jax.random.PRNGKey(seed), 100_000)
        assert est.info["runs"] == 4 and len(est.info["run_p"]) == 4
        inside = est.ci[0] <= case.p <= est.ci[1]
        flagged += not est.trusted
        assert inside or not est.trusted, est.line()
    assert flagged >= 1


def test_subset_runs_on_a_linear_limit_state_are_trusted_and_right():
    p = normal_sf(4.0)
    est = estimate("subset", linear_limit_state(4.0, 5), jax.random.PRNGKey(3), 60_000)
    assert est.trusted, est.diagnostics
    assert est.ci[0] <= p <= est.ci[1]
    assert est.cov >= est.info["cov_au_beck"]  # the wider of the two


def test_wide_scale_shrinks_with_dimension():
    assert wide_scale(3) == pytest.approx(2.5)
    assert 1.0 < wide_scale(2400) < 1.06


@pytest.mark.parametrize("dim", [3, 50])
def test_auto_on_a_linear_limit_state(dim):
    p = normal_sf(4.25)
    ls = linear_limit_state(4.25, dim, np.arange(1, dim + 1))
    est = auto(ls, jax.random.PRNGKey(dim), 50_000)
    assert est.trusted, est.diagnostics
    assert est.ci[0] <= p <= est.ci[1], est.line()
    assert est.cov <= 0.3
    assert est.rollouts <= 50_000 + 1
    assert set(est.info["stages"]) == {"screen", "subset", "is", "is pilot"}
    # the screen's two bounds hold p
    assert est.info["lower_bound"] <= p <= est.info["upper_bound"]


def test_auto_says_no_failure_with_an_upper_bound():
    """β = 9 (p = 1e-19): nothing fails in 10⁴ rollouts; the answer is p = 0 with the screen's
    bound as its interval, and it is not trusted as a point estimate."""
    ls = linear_limit_state(9.0, 3)
    ls = ls._replace(value_and_grad=None)  # no falsify: nothing to refine
    est = auto(ls, jax.random.PRNGKey(0), 10_000)
    assert est.p == 0.0 and not est.trusted
    assert 0 < est.ci[1] < 0.01 and "only p <" in est.diagnostics[0]


def test_auto_refuses_a_budget_below_its_minimum():
    with pytest.raises(ValueError, match="--budget"):
        auto(linear_limit_state(4.0, 3), jax.random.PRNGKey(0), 1000)


def test_auto_uses_plain_sampling_when_the_screen_says_it_resolves_p():
    """p = Φ(−2.5) = 6.2e-3: the screen's plain half sees enough failures that plain sampling
    with the rest of the budget resolves p; its Wilson interval is the answer."""
    p = normal_sf(2.5)
    est = auto(linear_limit_state(2.5, 5), jax.random.PRNGKey(0), 20_000)
    assert set(est.info["stages"]) == {"screen", "mc"} and est.trusted
    assert est.ci[0] <= p <= est.ci[1] and est.rollouts == 20_000


def test_khat_by_region_sees_two_light_populations_as_light_and_a_heavy_one_as_heavy():
    """Two regions sampled at different rates: many small ratios and a few large ones. Pooled,
    their upper tail looks heavy; region by region each is light. A region whose own ratios
    are Pareto-tailed (α = 1.25, k = 0.8) is still flagged."""
    gen = np.random.default_rng(0)
    small = 1e-4 * np.exp(0.5 * gen.standard_normal(3000))
    large = 1e-2 * np.exp(0.5 * gen.standard_normal(80))
    v = np.concatenate([small, large])
    labels = np.concatenate([np.zeros(3000, int), np.ones(80, int)])
    pooled, _ = weighted_checks(v)
    by_region, reasons = weighted_checks(v, groups=labels)
    assert pooled["khat"] > MAX_KHAT and by_region["khat"] < 0.5 and not reasons
    heavy = 1e-3 * gen.pareto(1.25, 80)
    checks, reasons = weighted_checks(np.concatenate([small, heavy]), groups=labels)
    assert checks["khat"] > MAX_KHAT and any("Pareto" in r for r in reasons)


def test_pooled_subset_runs_keep_every_runs_final_level():
    """The mixture `auto` fits sees the regions any run reached: the pooled estimate's samples
    are every run's final level (each draws of φ restricted to g ≤ its last threshold)."""
    est = subset_simulation(linear_limit_state(3.0, 3), jax.random.PRNGKey(1), n_per_level=500, runs=3)
    assert len(est.samples) == 3 * 500 and len(est.g) == len(est.samples)
    last = est.info["thresholds"][-1]
    assert np.all(est.g[:500] <= last)  # run 0's final level lies inside its last threshold


def test_a_design_component_spans_a_thin_slabs_whole_extent():
    """Points of a slab 3.4 ≤ z₁ ≤ 3.41 in D = 10 (φ restricted to it: N(0, 1) across): the one
    Gaussian fitted at its design point is thin along z₁ and about unit-wide in the other nine
    directions, where EM from many starting points splits it into narrower pieces."""
    from dubins_jax.rare_events.auto_estimate import COV_FLOOR, _design_families

    gen = np.random.default_rng(2)
    x = gen.standard_normal((4000, 10))
    x[:, 0] = 3.4 + 0.01 * gen.random(4000)
    (fam,) = _design_families(x, np.ones(4000), np.array([[3.4] + [0.0] * 9]), 0.2)
    cov = fam.chol @ fam.chol.T
    assert cov[0, 0] == pytest.approx(COV_FLOOR, rel=0.01)
    assert np.all(np.abs(np.diag(cov)[1:] - 1 - COV_FLOOR) < 0.1)
    assert math.exp(fam.log_w[0]) == pytest.approx(0.2)


# slow: 10⁵ rollouts; the bank's slow test runs the case on 20 seeds
@pytest.mark.slow
def test_auto_is_trusted_and_right_on_the_two_region_system():
    """The likelier region (z₂ ≥ β₂) is the harder to reach: falsify's design points give each
    region a component, and the ratios are judged region by region."""
    case = BANK["two_region"]
    est = auto(case.make(), jax.random.PRNGKey(1), 100_000)
    assert est.trusted, est.diagnostics
    assert est.ci[0] <= case.p <= est.ci[1] and est.cov <= 0.3


def test_a_bound_far_above_the_ratios_leaves_their_tail_to_fit():
    """A defensive share bounds φ/q by 1/α₀ = 10, but where the failures' ratios are near p
    (1e-5) that bound says nothing about the spread a sample shows: a Pareto-tailed sample is
    still flagged. A bound within a few times the ratios' mean leaves no tail to fit."""
    heavy = 1e-5 * (np.random.default_rng(3).pareto(1.25, 5000) + 1.0)
    far, reasons = weighted_checks(heavy, bound=10.0)
    assert far["khat"] > MAX_KHAT and any("Pareto" in r for r in reasons)
    near, reasons = weighted_checks(np.clip(heavy / heavy.mean(), 0, 2.0), bound=2.0)
    assert math.isnan(near["khat"]) and not any("Pareto" in r for r in reasons)


def test_a_heavy_tail_spread_over_many_regions_shows_in_the_pooled_fit():
    """Twelve regions, each with a few hundred Pareto(1.25)-tailed ratios: each region's own
    fit is noisy, the pooled fit (each region over its own mean) sees the common tail."""
    gen = np.random.default_rng(4)
    parts = [10.0**j * (gen.pareto(1.25, 300) + 1.0) for j in range(-6, 6)]
    labels = np.repeat(np.arange(12), 300)
    checks, reasons = weighted_checks(np.concatenate(parts), groups=labels)
    assert checks["khat"] > MAX_KHAT and any("Pareto" in r for r in reasons)


def test_high_dimensional_centres_move_along_the_failure_directions_only():
    """Above the dimension where covariances are fitted, each centre moves to its points' mean
    projected onto the span of the centres: in D = 400 the points' mean carries noise of size
    √(D/n) ≈ 0.9 in the other directions, which the projection removes exactly."""
    from dubins_jax.rare_events.auto_estimate import _shifted_means, _span

    d = 400
    gen = np.random.default_rng(5)
    points = gen.standard_normal((500, d))
    points[:, 0] += 3.3  # failure lies along z₁, further out than the nearest failure
    centres = np.zeros((1, d))
    centres[0, 0] = 1.6
    moved = _shifted_means(points, np.ones(len(points)), centres, _span(centres))
    assert np.linalg.norm(points.mean(0)[1:]) > 0.5
    assert moved[0, 0] == pytest.approx(points[:, 0].mean()) and np.all(moved[0, 1:] == 0.0)


def test_a_small_groups_noisy_tail_is_judged_in_the_pooled_fit_only():
    """A k̂ fitted to the largest few of 40 light-tailed values exceeds 0.7 in about one draw
    in twenty: a group fits its own k̂ only from `GROUP_FIT` values on, and below that counts in
    the pooled fit alone."""
    from dubins_jax.rare_events.trust import GROUP_FIT, pareto_khat

    gen = np.random.default_rng(6)
    big = gen.exponential(size=2000)
    # the first draw of 40 exponentials whose own k̂ says heavy
    small = next(x for x in (gen.exponential(size=40) for _ in range(1000)) if pareto_khat(x) > MAX_KHAT)
    labels = np.concatenate([np.zeros(2000, int), np.ones(40, int)])
    checks, reasons = weighted_checks(np.concatenate([big, 10.0 * small]), groups=labels)
    assert 40 < GROUP_FIT and checks["khat"] < MAX_KHAT and not reasons


def test_regions_checked_include_a_region_only_a_pilot_found():
    """The modes all lie on the nearer region (greedy by ‖z‖); a fitted component far from
    every mode (the farther region a pilot found) becomes a region of its own, one near a mode
    does not."""
    from dubins_jax.rare_events.auto_estimate import _checked_regions, _family

    modes = np.array([[3.4, 0.0], [3.4, 1.5]])
    fams = [
        _family(np.array([[3.45, 0.2]]), np.eye(2), [0.5], True),
        _family(np.array([[0.1, 4.2]]), np.eye(2), [0.5], True),
    ]
    regions = _checked_regions(modes, fams)
    assert regions.shape == (3, 2) and np.array_equal(regions[:2], modes) and np.allclose(regions[2], [0.1, 4.2])


def test_a_known_failure_whose_region_the_draws_never_fail_in_is_not_trusted():
    """F = {z₁ ≥ 4} plus a ball of radius 1e-3 round (0, 2.5), far likelier per unit volume:
    the mixture's draws never land in the ball, so its part of p is unknown (bounded by
    φ/q there times the rule of three), and a known failure in it makes the draw untrusted."""
    from dubins_jax.rare_events.auto_estimate import _family, _mixture_is
    from dubins_jax.rare_events.limit_state import LimitState

    ball = np.array([0.0, 2.5])

    def g(z):
        z = np.asarray(z, np.float64)
        return np.minimum(4.0 - z[:, 0], np.linalg.norm(z - ball, axis=1) - 1e-3)

    ls = LimitState(dim=2, g=g, value_and_grad=None, grad_cost=1.0, name="half-space and ball")
    fams = [_family(np.zeros((1, 2)), np.eye(2), [0.1], False), _family(np.array([[4.2, 0.0]]), np.eye(2), [0.9], True)]
    regions = np.array([ball, [4.0, 0.0]])
    key = jax.random.PRNGKey(0)
    est, _fz, _fv = _mixture_is(ls, key, 20_000, fams, 20_000, "is", regions, known=2)
    assert not est.trusted and any("near the failure at |z| = 2.50" in r for r in est.diagnostics)
    unknown, _fz, _fv = _mixture_is(ls, key, 20_000, fams, 20_000, "is", regions, known=0)
    assert unknown.trusted and unknown.p == pytest.approx(normal_sf(4.0), rel=0.05)


def test_auto_whose_budget_falsify_spends_answers_untrusted_instead_of_raising():
    """Failure as data: a falsify that leaves no budget for importance sampling (16 restarts of
    400 steps, about 19,000 rollouts, in a budget of 10,000) gives the screen's and the subset
    runs' answer, not trusted, and says why."""
    from dubins_jax.rare_events.falsification import FalsifyOptions

    ls = linear_limit_state(3.5, 3)
    est = auto(ls, jax.random.PRNGKey(0), 10_000, falsify_options=FalsifyOptions(restarts=16, steps=400))
    assert not est.trusted and "spent before importance sampling" in est.diagnostics[0]
    assert set(est.info["stages"]) == {"screen", "subset"} and est.info["is_rollouts"] == 0.0
    assert est.p > 0 and est.ci[0] <= normal_sf(3.5) <= est.ci[1], est.line()
