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


def _columns_hold(table: str, widths) -> None:
    """Every row of `table` splits at the header's column boundaries into fields that are its
    whitespace-separated words: no value runs into the next column."""
    import itertools

    lines = table.splitlines()
    bounds = list(itertools.accumulate([0, *widths]))
    for n, line in enumerate([lines[0], *lines[2:]]):
        assert len(line) == bounds[-1], (line, bounds[-1])
        fields = [line[a:b] for a, b in itertools.pairwise(bounds)]
        assert all(f.startswith(" ") and f.strip() for f in fields[1:]), fields
        if n == 0:  # the header's names are right-aligned over their columns
            assert all(not f.endswith(" ") for f in fields[1:]), fields
        else:
            assert [f.strip() for f in fields] == line.split(), fields


def test_huge_statistics_keep_the_columns_of_the_table():
    """A start σ of 1e20 gives costs and errors of 1e20 and more: each still fits its column."""
    from dubins_jax.cli.sweep import sweep_table
    from dubins_jax.sweep import Grid

    huge = {
        "reached_rate": 0.25,
        "captured_rate": 1.0,
        "t_reach_median": 1.5e20,
        "t_reach_p95": float("inf"),
        "control_cost_median": -3.25e21,
        "control_cost_p95": 123456789.123,
        "final_error_median": 1.0e20,
        "final_error_p95": float("nan"),
        "lag_median": 9.99e307,
    }
    small = {k: 0.5 for k in huge}
    summaries = {"clf": huge, "a_long_controller_name": small}
    _columns_hold(format_table(summaries), [22] + [13] * 8)
    for row in format_table(summaries).splitlines()[2:]:
        assert "e+20" in row or "0.500" in row
    grid = Grid(keys=("disturbance.start_sigma",), values=(("[1e20,1e20,0.2]",),))
    cells = [{"disturbance.start_sigma": "[1e20,1e20,0.2]"}]
    _columns_hold(sweep_table(grid, cells, [summaries]), [24, 23, 10, 13, 10, 10, 10])


def test_a_cell_too_wide_for_its_format_falls_back_to_fewer_digits():
    from dubins_jax.paper import format_cell

    assert format_cell("{:.3f}", 2.5, 8) == "   2.500"
    assert format_cell("{:.3f}", 1.234e20, 8) == " 1.2e+20"
    assert format_cell("{:.3f}", -1.234e200, 10) == " -1.2e+200"
    assert format_cell("{:.3f}", float("nan"), 8) == "       —"
