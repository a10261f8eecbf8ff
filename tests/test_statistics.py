import math

import numpy as np
import pytest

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
    s = summarize({"reached": np.isfinite(t), "captured": np.zeros(5, bool), "t_reach": t,
                   "control_cost": np.arange(5.0)})
    assert s["n"] == 5 and s["reached_rate"] == 0.8 and s["captured_rate"] == 0.0
    assert s["t_reach_median"] == 2.5 and s["control_cost_median"] == 2.0
    assert s["control_cost_p95"] == pytest.approx(3.8)
    none = summarize({"reached": np.zeros(2, bool), "t_reach": np.full(2, np.nan)})
    assert math.isnan(none["t_reach_median"])
