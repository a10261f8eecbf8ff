"""The rollout cases' brute-force truths: each stored interval is the Wilson interval of its
(k, n), each case builds the limit state it names, and (`slow`) plain Monte Carlo with the
stored seed and n finds the stored k again."""

import os
import subprocess
import sys

import pytest

from dubins_jax.rare_events.truths import CASES, limit_state
from dubins_jax.statistics import wilson_interval


@pytest.mark.parametrize("name", sorted(CASES))
def test_stored_truth_is_the_wilson_interval_of_its_count(name):
    t = CASES[name].truth
    assert t.n >= 10**7 and 0 < t.k < t.n
    assert t.p == t.k / t.n
    assert t.ci == wilson_interval(t.k, t.n)
    assert t.ci[0] < t.p < t.ci[1]


@pytest.mark.parametrize("name", sorted(CASES))
def test_case_builds_its_limit_state(name):
    case = CASES[name]
    ls = limit_state(name)
    assert ls.dim == case.dim and ls.failures is not None
    assert case.spec in ls.name and case.controller in ls.name


@pytest.mark.slow
@pytest.mark.parametrize("name", sorted(CASES))
def test_truth_is_recomputed_exactly(name):
    """`brute_force` with the stored seed and n finds the stored k (minutes each). It runs in a
    subprocess compiled as the truth was, with XLA's default CPU pipeline: the suite's cheap
    one draws z a few ulps apart (tests/conftest.py), enough to move a sample lying that close
    to the threshold."""
    code = f"from dubins_jax.rare_events.truths import brute_force; print(brute_force({name!r}).info['failures'])"
    env = {**os.environ, "XLA_FLAGS": "--xla_force_host_platform_device_count=1"}
    r = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True, check=True)
    assert int(r.stdout.split()[-1]) == CASES[name].truth.k, r.stderr[-2000:]


@pytest.mark.slow
@pytest.mark.parametrize("name", sorted(CASES))
def test_auto_is_trusted_and_right_on_the_rollout_cases(name):
    """`auto` at 10⁵ rollouts, 5 seeds: trusted on each, its interval meeting the truth's own
    (87 failures in 10⁷ leave mclf_start's p known to ±20%), its CoV at most 0.3 (about 12 s a
    run). On mclf_start's sliver it draws from cells; on mclf_noise the screen chooses plain
    sampling."""
    import jax

    from dubins_jax.rare_events.auto_estimate import auto

    ls = limit_state(name)
    lo, hi = CASES[name].truth.ci
    for seed in range(5):
        est = auto(ls, jax.random.PRNGKey(seed), 100_000)
        assert est.trusted, (seed, est.diagnostics)
        assert est.ci[0] <= hi and lo <= est.ci[1], (seed, est.line())
        assert est.cov <= 0.3, (seed, est.line())
