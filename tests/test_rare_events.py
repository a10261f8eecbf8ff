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
from dubins_jax.rare_events.falsify import FalsifyOptions, falsify, normal_sf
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
    est = importance_sampling(ls, jax.random.PRNGKey(1), 5000, falsification=fal)
    assert est.rollouts == 5000 and est.info["falsify_rollouts"] == fal.rollouts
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
