"""Rare failures: margins whose sign is the metric's, each estimator against a
known answer (a limit state linear in z, p = Φ(−β) exactly) and against plain Monte Carlo on
a rollout, falsify's design point, and the two commands' errors and JSON."""

import math

import jax
import numpy as np
import pytest

from dubins_jax.config import from_dict
from dubins_jax.rare_events import (
    batch_margin,
    linear_limit_state,
    parse_spec,
    problem_from_config,
    rollout_limit_state,
    spec_failed,
)
from dubins_jax.rare_events.estimators import (
    cross_entropy,
    importance_sampling,
    monte_carlo,
    subset_simulation,
)
from dubins_jax.rare_events.falsification import FalsifyOptions, design_points, falsify, normal_sf
from dubins_jax.rare_events.limit_state import LimitState
from dubins_jax.rare_events.methods import estimate


def test_parse_spec():
    assert parse_spec("not_captured").kind == "not_captured"
    assert parse_spec("t_reach>12.5") == ("t_reach", 12.5, "t_reach>12.5")
    assert parse_spec("final_error > 0.3").threshold == 0.3
    for bad in ("captured", "t_reach>", "t_reach>-1", "final_error>nan", "t_reach<3"):
        with pytest.raises(ValueError, match="--spec"):
            parse_spec(bad)


BETA = 4.75  # p = Φ(−4.75) = 1.017e-6


@pytest.mark.parametrize("dim", [3, 100])
def test_falsify_finds_the_design_point_of_a_linear_limit_state(dim):
    a = np.ones(dim) / math.sqrt(dim)
    res = falsify(linear_limit_state(BETA, dim, a), jax.random.PRNGKey(0))
    assert res.found and res.g <= 0
    assert res.beta == pytest.approx(BETA, rel=5e-3)
    assert res.z @ a / np.linalg.norm(res.z) > 0.99  # along the normal: the design point
    assert res.form_p == pytest.approx(normal_sf(BETA), rel=0.05)


class _Counted:
    """A limit state that counts the rows it evaluates (g and value-and-grad)."""

    def __init__(self, g, vg, dim):
        self.rows = 0
        self._g, self._vg = g, vg
        self.ls = LimitState(dim=dim, g=self.g, value_and_grad=self.vg, grad_cost=1.0, name="counted")

    def g(self, z):
        self.rows += len(z)
        return self._g(np.asarray(z, np.float64))

    def vg(self, z):
        self.rows += len(z)
        return self._vg(np.asarray(z, np.float64))


def _slab_or_half_space():
    """A series system: a slab 3.4 ≤ z₁ ≤ 3.41 (β 3.4, the likelier, a hundredth wide) or the
    half-space z₂ ≥ 4 (β 4, easy to reach)."""

    def g(z):
        return np.minimum(np.abs(z[:, 0] - 3.405) - 0.005, 4.0 - z[:, 1])

    def vg(z):
        g1, g2 = np.abs(z[:, 0] - 3.405) - 0.005, 4.0 - z[:, 1]
        grad = np.zeros_like(z)
        slab = g1 < g2
        grad[slab, 0] = np.sign(z[slab, 0] - 3.405)
        grad[~slab, 1] = -1.0
        return np.minimum(g1, g2), grad

    return _Counted(g, vg, 3)


def _band(c=3.0, width=0.01):
    """g = |a·z − c| − w/2 in D = 3: failures in a band of width w, nearest point β = c − w/2."""
    a = np.ones(3) / math.sqrt(3.0)

    def g(z):
        return np.abs(z @ a - c) - width / 2

    def vg(z):
        s = z @ a - c
        return np.abs(s) - width / 2, np.sign(s)[:, None] * a[None, :]

    return _Counted(g, vg, 3)


@pytest.mark.parametrize("seed", [0, 1])
def test_falsify_reports_both_regions_of_a_series_system(seed):
    lim = _slab_or_half_space()
    res = falsify(lim.ls, jax.random.PRNGKey(seed))
    assert res.beta == pytest.approx(3.4, abs=0.01) and abs(res.z[0] - 3.405) <= 0.005
    reg = res.regions
    assert np.all(np.diff(reg.beta) >= 0) and np.all(reg.g <= 0)
    assert np.any(np.abs(reg.beta - 4.0) < 0.05)  # the half-space's design point (0, 4, 0) too
    slab = np.abs(reg.z[:, 0] - 3.405) <= 0.005
    half = reg.z[:, 1] >= 4.0
    assert slab[0] and half.any()
    pts = design_points(res)
    assert len(pts) >= 2 and np.linalg.norm(pts[0]) == pytest.approx(res.beta)
    # every evaluation counted, nominal and screen included
    assert res.rollouts == lim.rows == res.evaluated
    assert res.rollouts <= FalsifyOptions().max_rollouts(grad_cost=1.0)


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_refinement_reaches_the_near_edge_of_a_thin_band(seed):
    """Without gradients (restarts=0): the refinement from the screen's failures walks the band
    to its nearest point, c − w/2 = 2.995."""
    lim = _band()
    res = falsify(lim.ls, jax.random.PRNGKey(seed), FalsifyOptions(restarts=0))
    assert res.found and res.g <= 0
    assert res.beta == pytest.approx(2.995, rel=0.03)
    assert res.regions.refined[0]


def test_levels_alone_reach_a_rare_failure():
    """No screen, no gradient: the conditional levels reach p = 1e-6 from N(0, I) samples and
    the refinement takes their failures to the design point."""
    res = falsify(linear_limit_state(BETA, 3), jax.random.PRNGKey(0), FalsifyOptions(screen=0, restarts=0))
    assert res.found and res.beta == pytest.approx(BETA, rel=0.01) and res.z[0] > 0.99 * res.beta


def test_candidates_are_the_screen_at_no_cost():
    lim = _band(width=0.05)
    z = 2.5 * np.random.default_rng(0).standard_normal((2000, 3))
    g = lim.ls.g(z)
    lim.rows = 0
    opts = FalsifyOptions(restarts=0)
    res = falsify(lim.ls, jax.random.PRNGKey(0), opts, candidates=(z, g))
    assert res.rollouts == lim.rows  # the candidates' 2,000 rows are not counted again
    assert res.evaluated == res.rollouts + 2000
    own = _band(width=0.05)
    assert falsify(own.ls, jax.random.PRNGKey(0), opts).rollouts == own.rows  # its own screen counted
    assert res.beta == pytest.approx(2.975, rel=0.03)
    # with no failure among the candidates or anywhere: none found, with the count evaluated
    far = linear_limit_state(30.0, 3)
    res = falsify(far, jax.random.PRNGKey(0), FalsifyOptions(restarts=0), candidates=(z, far.g(z)))
    assert not res.found and res.failures == 0 and res.evaluated == res.rollouts + 2000 > 2001
    assert np.isnan(res.z).all() and not len(res.regions.beta)


def test_falsify_when_the_nominal_fails():
    lim = _Counted(lambda z: z[:, 0] - 1.0, lambda z: (z[:, 0] - 1.0, np.tile([1.0, 0.0], (len(z), 1))), 2)
    res = falsify(lim.ls, jax.random.PRNGKey(0))
    assert res.nominal_fails and res.found and res.beta == 0.0 and lim.rows == 1 == res.rollouts
    assert "nominal" in res.warning and design_points(res).shape == (1, 2)
    # the nominal holds but most of the screen fails (p = P(|z₁| ≥ 0.1) = 0.92): warned about
    lim = _Counted(lambda z: 0.1 - np.abs(z[:, 0]), lambda z: (0.1 - np.abs(z[:, 0]), np.zeros_like(z)), 3)
    res = falsify(lim.ls, jax.random.PRNGKey(0), FalsifyOptions(restarts=2, steps=5))
    assert not res.nominal_fails and res.beta == pytest.approx(0.1, abs=0.01)
    assert res.screen_p == pytest.approx(0.92, abs=0.05) and "0.5" in res.warning


@pytest.mark.parametrize("method", ["is", "ce", "subset"])
@pytest.mark.parametrize("dim", [3, 100])
def test_each_method_on_a_linear_limit_state(method, dim):
    """p = Φ(−β) exactly: the estimate is within 4 reported CoVs, its interval holds p, and the
    CoV is at most 0.3 within 30,000 evaluations."""
    p = normal_sf(BETA)
    ls = linear_limit_state(BETA, dim, np.arange(1, dim + 1))
    est = estimate(method, ls, jax.random.PRNGKey(7), 30_000)
    assert est.rollouts <= 30_000
    assert abs(est.p - p) <= 4 * est.cov * p, est.line()
    assert est.ci[0] <= p <= est.ci[1], est.line()
    assert est.cov <= 0.3


def test_monte_carlo_on_a_linear_limit_state():
    p = normal_sf(2.5)
    est = monte_carlo(linear_limit_state(2.5, 4), jax.random.PRNGKey(1), 50_000)
    assert est.ci[0] <= p <= est.ci[1]
    assert est.cov == pytest.approx(math.sqrt((1 - est.p) / (50_000 * est.p)))
    assert est.info["min_failure_norm"] >= 2.5  # no failure lies closer than the design point


def test_subset_simulation_cov_counts_chain_correlation():
    """Au & Beck's γ_j > 0 along correlated chains: the reported CoV is above the
    independent-sample value √(Σ (1 − p0)/(N p0))."""
    est = subset_simulation(linear_limit_state(BETA, 3), jax.random.PRNGKey(3), n_per_level=2000)
    levels = len(est.info["p_levels"])
    independent = math.sqrt(levels * 0.9 / (2000 * 0.1))
    assert np.all(est.info["gammas"][1:] > 0)
    assert est.cov > independent
    assert est.info["cov_upper"] >= est.cov
    assert est.rollouts == 2000 + (levels - 1) * 1800


def test_importance_sampling_counts_falsify_rollouts():
    ls = linear_limit_state(BETA, 3)
    fal = falsify(ls, jax.random.PRNGKey(0), FalsifyOptions(restarts=4, steps=120))
    est = importance_sampling(ls, jax.random.PRNGKey(1), 20_000, falsification=fal)
    assert est.rollouts == 20_000 and est.info["falsify_rollouts"] == fal.rollouts
    with pytest.raises(RuntimeError, match="budget"):
        importance_sampling(ls, jax.random.PRNGKey(1), int(fal.rollouts), falsification=fal)


def test_cross_entropy_mean_moves_to_the_failure_region():
    est = cross_entropy(linear_limit_state(BETA, 3), jax.random.PRNGKey(2), 10_000, n_per_level=2000)
    assert est.info["adapted"]
    assert est.info["means"][-1][0] > BETA - 0.5


def test_margin_signs_agree_with_the_metrics():
    """g ≤ 0 exactly when the boolean metric computed inside the scan says failed, for every
    spec, on 2,048 samples with both outcomes common (inflated offsets, per-step noise)."""
    from dubins_jax.latent import rollout_z

    cfg = from_dict({"horizon": 10.0, "controllers": ["vector_field"], "disturbance": {"control_sigma": 0.1}})
    prob = problem_from_config(cfg, "vector_field", parse_spec("not_reached"))
    z = 2.0 * jax.random.normal(jax.random.PRNGKey(0), (2048, prob.dim))
    out = rollout_z(
        "vector_field", prob.params, prob.x0, z, prob.ref, prob.n_steps, noisy=prob.noisy, keep_trajectory=True
    )
    p = prob.params
    texts = ("not_reached", "not_captured", "t_reach>8.0", "t_reach>8.525", "final_error>0.2")
    specs = [parse_spec(t) for t in texts]
    # every spec in one compiled program (and one for the gradients)
    margins = jax.jit(lambda s: [batch_margin(sp, s, p.orbit, p.delta, p.dt, prob.n_steps) for sp in specs])
    grads = jax.jit(lambda s: [jax.grad(lambda x, i=i: margins(x)[i].value.sum())(s) for i in range(len(specs))])
    all_m, all_g = margins(out.states), grads(out.states[:64])
    for text, spec, m, g in zip(texts, specs, all_m, all_g):
        failed = np.asarray(spec_failed(spec, out.metrics, prob.n_steps, p.dt))
        assert 0.02 < failed.mean() < 0.98, (text, failed.mean())
        assert np.array_equal(np.asarray(m.value) <= 0, failed), text
        assert np.array_equal(np.asarray(m.failed), failed), text
        # the value's gradient is the soft margin's: finite and not all zero
        assert np.all(np.isfinite(g)) and np.any(g != 0), text


@pytest.mark.slow
@pytest.mark.parametrize("method", ["is", "ce", "subset"])
def test_each_method_against_plain_monte_carlo_on_a_rollout(method):
    """vector_field, t_reach > 11.5 s (p ≈ 1e-3): each method agrees with 2^18 plain Monte-Carlo
    samples within 4 combined standard deviations."""
    cfg = from_dict({"horizon": 13.0, "controllers": ["vector_field"]})
    ls = rollout_limit_state(problem_from_config(cfg, "vector_field", parse_spec("t_reach>11.5")))
    mc = monte_carlo(ls, jax.random.PRNGKey(11), 2**18)
    assert 5e-4 < mc.p < 2e-3
    est = estimate(method, ls, jax.random.PRNGKey(5), 20_000)
    sd = math.hypot(mc.cov * mc.p, est.cov * est.p)
    assert abs(est.p - mc.p) <= 4 * sd, (est.line(), mc.line())
