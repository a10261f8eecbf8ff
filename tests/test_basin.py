"""Basin maps (`dubins_jax.basin`) against independent constructions: the captured flags of a
random subset of grid starts against a float64 NumPy re-simulation written here (its own
exact-arc integration and its own capture rule), T* against the exact solver's brute-force
check, and the repeats' reduction against a loop."""

from typing import NamedTuple

import jax.numpy as jnp
import numpy as np
import pytest
from test_planning_exact import brute_force, within

from dubins_jax import Controller, SimParams, Vehicle, basin, wrap_angle
from dubins_jax.basins import Grid, reduce_repeats, summarize_maps, time_ratio
from dubins_jax.frames import Orbit


class Gains(NamedTuple):
    k: float = 1.0


def _act(gains, obs, carry):
    """Head for the counter-clockwise tangent, bent towards C (no plan)."""
    x, y, th = obs.state
    c = obs.orbit.center
    rho = jnp.hypot(x - c[0], y - c[1])
    desired = jnp.arctan2(y - c[1], x - c[0]) + jnp.pi / 2 + jnp.arctan(gains.k * (rho - obs.orbit.radius))
    return -2.0 * gains.k * wrap_angle(th - desired), carry


HEADING = Controller(act=_act, gains=Gains(), init=lambda: (), name="heading", uses_reference=False)


def numpy_flags(x0, k, v, r, radius, delta, dt, n_steps):
    """(captured, reached, min margin to the band's edge) of one start, in float64 NumPy."""
    x, y, th = (float(a) for a in x0)
    u_max = v / r

    def band(x, y):
        return abs(np.hypot(x, y) - radius) - delta  # ≤ 0: in the band

    margins = [band(x, y)]
    for _ in range(n_steps):
        rho = np.hypot(x, y)
        desired = np.arctan2(y, x) + np.pi / 2 + np.arctan(k * (rho - radius))
        err = (th - desired + np.pi) % (2 * np.pi) - np.pi
        u = float(np.clip(-2.0 * k * err, -u_max, u_max))
        h = 0.5 * u * dt
        chord = v * dt * (np.sin(h) / h if abs(h) > 1e-12 else 1.0)
        x, y, th = x + chord * np.cos(th + h), y + chord * np.sin(th + h), th + u * dt
        margins.append(band(x, y))
    m = np.asarray(margins)
    inside = m <= 0
    reached = bool(inside.any())
    captured = bool(inside[-1])  # in the band from some step through the last: exactly when the last is
    return captured, reached, float(np.min(np.abs(m)))


@pytest.fixture(scope="module")
def small_basin():
    grid = Grid(np.linspace(-9.0, 9.0, 7), np.linspace(-9.0, 9.0, 6), np.array([-2.5, 0.0, 1.2]))
    params = SimParams(vehicle=Vehicle(1.0, 2.0), orbit=Orbit((0.0, 0.0), 2.0), dt=0.1, delta=0.5)
    return grid, params, basin([HEADING], params, grid, n_steps=100)


def test_captured_flags_match_a_numpy_resimulation(small_basin):
    grid, _, out = small_basin
    rng = np.random.default_rng(3)
    points = grid.points(0, grid.size)
    checked = 0
    for g in rng.choice(grid.size, 24, replace=False):
        captured, reached, margin = numpy_flags(points[g], 1.0, 1.0, 2.0, 2.0, 0.5, 0.1, 100)
        if margin < 1e-4:  # float32 rollouts may round the other way this close to the edge
            continue
        k, j, i = np.unravel_index(g, grid.shape)
        assert out.maps["heading"]["captured"][k, j, i] == float(captured), points[g]
        assert out.maps["heading"]["reached"][k, j, i] == float(reached), points[g]
        checked += 1
    assert checked >= 20
    caught = out.maps["heading"]["captured"]
    assert 0 < caught.mean() < 1  # the grid is not trivially all one way


def test_t_star_matches_the_brute_force(small_basin):
    grid, _, out = small_basin
    rng = np.random.default_rng(5)
    points = grid.points(0, grid.size)
    for g in rng.choice(grid.size, 3, replace=False):
        k, j, i = np.unravel_index(g, grid.shape)
        truth = brute_force(points[g], Vehicle(1.0, 2.0), Orbit((0.0, 0.0), 2.0), n=4001)
        assert out.t_star[k, j, i] <= truth + 1e-9 * max(1.0, truth)
        assert within(out.t_star[k, j, i], truth, 1e-6), (points[g], out.t_star[k, j, i], truth)


def test_time_ratio_and_summary_are_their_definitions(small_basin):
    _, _, out = small_basin
    m = out.maps["heading"]
    expect = m["t_reach"].astype(np.float64) / out.t_star
    ok = np.isfinite(expect)
    np.testing.assert_allclose(m["time_ratio"][ok], expect[ok], rtol=1e-6)
    assert np.isnan(m["time_ratio"][~ok]).all()
    s = out.summary["heading"]
    assert s["captured"] == pytest.approx(m["captured"].mean())
    major = (m["captured"] >= 0.5) & np.isfinite(m["time_ratio"])
    assert s["median_time_ratio"] == pytest.approx(np.median(m["time_ratio"][major]))


def test_repeats_reduce_to_fractions_and_medians():
    metrics = {
        "captured": np.array([1, 0, 1, 1, 0, 0], bool),
        "reached": np.array([1, 1, 1, 1, 0, 0], bool),
        "t_reach": np.array([1.0, 3.0, 2.0, 2.0, np.nan, np.nan], np.float32),
        "t_capture": np.array([1.5, np.nan, 2.5, 2.0, np.nan, np.nan], np.float32),
        "control_cost": np.array([1.0, 2.0, 4.0, 1.0, 9.0, 7.0], np.float32),
    }
    out = reduce_repeats(metrics, 2)
    np.testing.assert_array_equal(out["captured"], [0.5, 1.0, 0.0])
    np.testing.assert_array_equal(out["reached"], [1.0, 1.0, 0.0])
    np.testing.assert_array_equal(out["t_reach"][:2], [2.0, 2.0])
    assert np.isnan(out["t_reach"][2])
    np.testing.assert_array_equal(out["control_cost"], [1.5, 2.5, 8.0])
    np.testing.assert_array_equal(time_ratio([1.0, 2.0, np.nan], [0.0, 4.0, 1.0])[1:2], [0.5])
    assert np.isnan(time_ratio([1.0], [0.0])).all()
    s = summarize_maps(
        {"captured": np.array([1.0, 0.0]), "reached": np.array([1.0, 1.0]), "time_ratio": np.array([1.05, 0.9])},
        np.array([2.0, 3.0]),
    )
    assert s == {"captured": 0.5, "reached": 1.0, "within_10pct": 0.5, "median_time_ratio": 1.05}


def test_the_result_does_not_depend_on_the_chunking(small_basin):
    grid, params, out = small_basin
    again = basin([HEADING], params, grid, n_steps=100, chunk=5, t_star=False)
    for name, value in again.maps["heading"].items():
        if name != "time_ratio":
            np.testing.assert_array_equal(value, out.maps["heading"][name], err_msg=name)
    assert np.isnan(again.t_star).all()
