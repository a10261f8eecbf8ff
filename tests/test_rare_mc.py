"""Plain Monte Carlo's device path: z drawn, rolled out without trajectories and reduced inside
one program, with the same verdicts, counts and interval as the trajectory-keeping path on
the same z; and the final_error margin from the metrics alone, bit for bit the trajectory's."""

import math

import jax
import numpy as np
import pytest

from dubins_jax.config import from_dict
from dubins_jax.rare_events import evaluate, parse_spec, problem_from_config, rollout_limit_state
from dubins_jax.rare_events.estimators import KEEP_SAMPLES, monte_carlo
from dubins_jax.rare_events.limit_state import keep_rows, mc_normal
from dubins_jax.statistics import wilson_interval

CHUNK = 2048
# mclf over 10 s with per-step control noise (D = 803): about 1.5% never reach the band
CFG = {"horizon": 10.0, "controllers": ["mclf"], "disturbance": {"control_sigma": 0.05}}


@pytest.fixture(scope="module")
def problem():
    return problem_from_config(from_dict(CFG), "mclf", parse_spec("not_reached"))


def test_device_chunk_verdicts_are_the_trajectory_paths(problem):
    """On the same z, the device kernel's verdicts are `spec_failed` of the trajectory-keeping
    rollout (and the sign of its margin) bit for bit; rows past n never count; the kept rows
    are the failing rows of z, and the count and smallest norm are theirs."""
    ls = rollout_limit_state(problem)
    key = jax.random.PRNGKey(3)
    for index, n in ((0, CHUNK), (1, CHUNK - 1000)):
        res = ls.failures(key, index, CHUNK, n)
        z = np.asarray(mc_normal(key, index, CHUNK, problem.dim))
        ev = evaluate(problem, z[:n])
        failed = np.asarray(res.failed)
        assert np.array_equal(failed[:n], ev.metrics_failed)
        assert np.array_equal(failed[:n], ev.margin.value <= 0)
        assert not failed[n:].any()
        k = int(failed.sum())
        assert 0.005 < k / n < 0.05 and int(res.n_failed) == k
        idx = np.flatnonzero(failed)
        assert k <= keep_rows(CHUNK)
        assert np.array_equal(np.asarray(res.row_index)[:k], idx)
        assert np.array_equal(np.asarray(res.rows)[:k], z[idx])
        assert np.all(np.asarray(res.rows)[k:] == 0)
        norm = np.linalg.norm(z[idx].astype(np.float64), axis=1).min()
        assert math.isclose(float(res.min_norm), norm, rel_tol=1e-5)


def test_monte_carlo_device_path_against_the_host_path(problem):
    """The device path's estimate: its count is the kernels' sum, its interval Wilson's, its
    samples the failing rows with their g ≤ 0; the host path (NumPy draws, trajectories
    kept) on other z agrees within the two intervals."""
    ls = rollout_limit_state(problem)
    key = jax.random.PRNGKey(4)
    n = 2 * CHUNK - 500
    seen = []
    est = monte_carlo(ls, key, n, CHUNK, progress=lambda done, total, k: seen.append((done, total, k)))
    k = sum(int(ls.failures(key, c, CHUNK, min(CHUNK, n - c * CHUNK)).n_failed) for c in range(2))
    assert est.info["failures"] == k and est.p == k / n
    assert est.ci == wilson_interval(k, n) and est.rollouts == n
    assert [s[0] for s in seen] == [CHUNK, n] and seen[-1] == (n, n, k)
    assert est.samples.shape == (min(k, KEEP_SAMPLES), problem.dim)
    assert np.all(est.g <= 0) and np.array_equal(est.g, ls.g(est.samples))
    assert math.isfinite(est.info["min_failure_norm"])
    assert math.isclose(est.info["min_failure_norm"], np.linalg.norm(est.samples, axis=1).min(), rel_tol=1e-5)

    host = monte_carlo(ls._replace(failures=None), key, n, CHUNK)
    assert host.ci[0] <= est.p <= host.ci[1] or est.ci[0] <= host.p <= est.ci[1], (est.line(), host.line())
    assert abs(est.p - host.p) <= 4 * math.hypot(est.p * est.cov, host.p * host.cov)


def test_final_error_g_from_the_metrics_is_the_trajectory_margin(problem):
    """For final_error>E the limit state's g comes from a metrics-only rollout: bitwise the
    trajectory margin's value on 4,096 samples with both outcomes common."""
    prob = problem._replace(spec=parse_spec("final_error>0.17"))
    ls = rollout_limit_state(prob)
    z = np.asarray(1.5 * jax.random.normal(jax.random.PRNGKey(5), (4096, prob.dim)))
    g = ls.g(z)
    ev = evaluate(prob, z)
    assert 0.05 < (g <= 0).mean() < 0.95
    assert np.array_equal(g, ev.margin.value.astype(np.float64))
    assert np.array_equal(g <= 0, ev.metrics_failed)
