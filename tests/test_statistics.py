"""Statistics: Wilson intervals, quantiles that skip NaN, and the finite rate."""

import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from dubins_jax.closed_loop import SimParams, as_params, dummy_reference, rollout_batch
from dubins_jax.disturbances import sample_keys
from dubins_jax.paper import format_table
from dubins_jax.statistics import summarize, wilson_interval


def test_wilson_known_values():
    lo, hi = wilson_interval(0, 10)
    assert lo == 0.0 and hi == pytest.approx(0.2775, abs=1e-4)
    lo, hi = wilson_interval(5, 10)
    assert lo == pytest.approx(0.2366, abs=1e-4) and hi == pytest.approx(0.7634, abs=1e-4)
    lo, hi = wilson_interval(10, 10)
    assert hi == 1.0 and lo == pytest.approx(0.7225, abs=1e-4)


def test_summary_quantiles_skip_nan():
    t = np.array([1.0, 2.0, np.nan, 3.0, 4.0])
    s = summarize(
        {"reached": np.isfinite(t), "captured": np.zeros(5, bool), "t_reach": t, "control_cost": np.arange(5.0)}
    )
    assert s["n"] == 5 and s["reached_rate"] == 0.8 and s["captured_rate"] == 0.0
    assert s["t_reach_median"] == 2.5 and s["control_cost_median"] == 2.0
    assert s["control_cost_p95"] == pytest.approx(3.8)
    none = summarize({"reached": np.zeros(2, bool), "t_reach": np.full(2, np.nan)})
    assert math.isnan(none["t_reach_median"])


def test_finite_rate_counts_non_finite_final_errors_and_no_medians_are_printed():
    params = as_params(SimParams())
    x0s = jnp.asarray([[1e30, 1e30, 0.0], [10.0, 1.0, 2.9]], jnp.float32)
    out = rollout_batch("clf", params, x0s, sample_keys(jax.random.PRNGKey(0), np.arange(2)), dummy_reference(), 20)
    assert not bool(out.metrics.finite[0]) and bool(out.metrics.finite[1])
    n = 5
    metrics = {
        "reached": np.zeros(n, bool),
        "captured": np.zeros(n, bool),
        "finite": np.ones(n, bool),
        "final_error": np.full(n, np.inf, np.float32),
        "control_cost": np.ones(n, np.float32),
        "t_reach": np.full(n, np.nan),
        "t_capture": np.full(n, np.nan),
        "lag": np.full(n, np.nan),
    }
    s = summarize(metrics)
    assert s["finite_rate"] == 0.0 and np.isnan(s["control_cost_median"]) and np.isnan(s["final_error_p95"])
    row = format_table({"clf": s}).splitlines()[-1]
    assert "1.000" not in row and "—" in row
