"""The cells proposal (`rare_events.cells`) against independent constructions: Φ by math.erfc,
truncated-normal means in closed form and by rejection, and `auto` on a thin 3-D band whose
p is a quadrature."""

import math

import jax
import numpy as np
import pytest

from dubins_jax.rare_events import BANK
from dubins_jax.rare_events.auto_estimate import auto
from dubins_jax.rare_events.cells import (
    CELL_DIM,
    box_mass,
    cells_around,
    density_ratio,
    draw,
    grow,
    lookup,
    normal_quantile,
    truncated_normal,
)


def phi_cdf(x: float) -> float:
    return 0.5 * math.erfc(-x / math.sqrt(2.0))


def pdf(x: float) -> float:
    return math.exp(-0.5 * x * x) / math.sqrt(2.0 * math.pi)


def test_normal_quantile_inverts_the_cdf_from_the_far_tail_to_the_middle():
    u = np.concatenate([10.0 ** -np.arange(300, 0, -7.0), np.linspace(0.01, 0.99, 41), 1 - 10.0 ** -np.arange(1, 16)])
    x = normal_quantile(u)
    back = np.array([phi_cdf(v) if v < 0 else 1 - phi_cdf(-v) for v in x])
    lower = u <= 0.5
    # relative, down to 1e-300: x to about an ulp, which moves u by a relative x²·ε (1e-13 at x = −34)
    assert np.allclose(back[lower], u[lower], rtol=5e-13, atol=0)
    assert np.allclose(1 - back[~lower], 1 - u[~lower], rtol=1e-9, atol=0)
    assert normal_quantile([0.975])[0] == pytest.approx(1.959963984540054, abs=1e-14)


def test_box_mass_is_exact_and_the_grid_sums_to_one():
    lo, hi = np.array([[1.0, -0.25, 6.0]]), np.array([[1.5, 0.0, 6.25]])
    want = math.prod(phi_cdf(b) - phi_cdf(a) for a, b in [(1.0, 1.5), (-0.25, 0.0)])
    want *= 0.5 * (math.erfc(6.0 / math.sqrt(2)) - math.erfc(6.25 / math.sqrt(2)))  # the tail, by erfc alone
    assert box_mass(lo, hi)[0] == pytest.approx(want, rel=1e-12)
    edges = np.arange(-10.0, 10.01, 0.5)
    grid = np.stack(np.meshgrid(edges[:-1], edges[:-1], indexing="ij"), -1).reshape(-1, 2)
    assert box_mass(grid, grid + 0.5).sum() == pytest.approx(1.0, abs=1e-14)


@pytest.mark.parametrize("a, b", [(1.0, 1.5), (-0.25, 0.0), (-2.0, 1.0), (6.0, 6.25), (-8.5, -8.25)])
def test_truncated_normal_draws_stay_in_the_box_with_the_closed_form_mean(a, b):
    gen = np.random.default_rng(3)
    z = truncated_normal(gen, np.full((40_000, 1), a), np.full((40_000, 1), b))[:, 0]
    assert z.min() >= a and z.max() <= b
    mass = phi_cdf(b) - phi_cdf(a) if a < 0 else 0.5 * (math.erfc(a / math.sqrt(2)) - math.erfc(b / math.sqrt(2)))
    mean = (pdf(a) - pdf(b)) / mass
    var = 1 + (a * pdf(a) - b * pdf(b)) / mass - mean**2
    assert z.mean() == pytest.approx(mean, abs=5 * math.sqrt(var / z.size))


def test_truncated_normal_matches_rejection_sampling():
    """A second construction: N(0, 1) draws kept when they fall in [0.5, 1.25)."""
    gen = np.random.default_rng(4)
    ref = gen.standard_normal(400_000)
    ref = ref[(ref >= 0.5) & (ref < 1.25)]
    z = truncated_normal(gen, np.full((ref.size, 1), 0.5), np.full((ref.size, 1), 1.25))[:, 0]
    qs = np.linspace(0.05, 0.95, 10)
    assert np.allclose(np.quantile(z, qs), np.quantile(ref, qs), atol=0.01)


def test_cells_hold_their_points_grow_and_give_the_ratio_of_their_mass():
    pts = np.array([[0.1, 0.2, 0.3], [2.0, -1.0, 0.5]])
    c = cells_around(pts, 0.25, 1)
    assert len(c.mass) == 2 * 27 and np.all(lookup(c, pts) >= 0)
    far = np.array([[5.0, 5.0, 5.0], [1e9, 0.0, 0.0]])
    assert np.all(lookup(c, far) == -1)
    c2 = grow(c, far[:1])
    assert len(c2.mass) == 3 * 27 and lookup(c2, far[:1])[0] >= 0
    z = draw(np.random.default_rng(5), c, 2000)
    ratio, where = density_ratio(c, z)
    assert np.all(where >= 0)
    assert np.allclose(ratio, 1.0 / c.mass.sum())  # q_C/φ = 1/P(C) inside C
    with pytest.raises(ValueError, match="D ≤"):
        cells_around(np.zeros((1, CELL_DIM + 1)))


@pytest.mark.parametrize("seed", [0, 1])
def test_auto_resolves_the_thin_3d_band_through_the_cells(seed):
    """The band of width 0.01 round a curved surface (p from a quadrature): a Gaussian mixture's
    ratios vary across it by orders of magnitude, the cells' are bounded."""
    case = BANK["band_3d"]
    est = auto(case.make(), jax.random.PRNGKey(seed), 50_000)
    assert est.trusted, est.diagnostics
    assert est.ci[0] <= case.p <= est.ci[1], est.line()
    assert est.cov <= 0.15
    assert est.info["stages"]["is"].info["cells"] > 0
