"""A proposal for low dimension: φ restricted to the grid cells that hold what was found.

Notation: z ∈ R^D, D ≤ `CELL_DIM`, φ the standard-normal density; a cell is the box
[h·i, h·(i + 1)) of an integer vector i, h = `CELL_WIDTH`; P(c) = ∏_d (Φ(b_d) − Φ(a_d)) its
φ-mass, exact (erfc, accurate far in the tail); C a set of cells, P(C) = Σ_c P(c).  The
proposal on C draws a cell c with probability P(c)/P(C) and then φ truncated to c, coordinate
by coordinate (φ factorises, and so does the box):

    q_C(z) = φ(z) 1_C(z) / P(C),      so that      φ(z)/q_C(z) = P(C) inside C.

The ratio is P(C) at every draw: importance sampling from q_C is P(C) times the failing share
of the draws, a binomial proportion with no tail to fit, however
thin or curved the failure set is inside C.  That is what a Gaussian mixture cannot do on a
sliver: its ratios φ/q vary across the sliver by orders of magnitude.  The price: C must hold
the failure set, so C is built from points that surround it (the failures seen and a subset
run's final level, a set of draws of φ restricted to g ≤ its last threshold, which holds F),
each with a margin of `CELL_MARGIN` cells; the caller mixes in a nominal share, whose ratios
show a failure outside C instead of losing it.  The grid holds 3^D cells per point, so the
proposal is for D ≤ 3 only.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np

CELL_DIM = 3  # the largest D the cells are used in
CELL_WIDTH = 0.25  # h: on the bank's 3-D sliver and the closed loop's, 0.125 left parts of F out, 0.5 a wide C
CELL_MARGIN = 1  # cells around each point's own
_OFFSET = 1 << 20  # cell indices are stored shifted by this, 21 bits per coordinate in one int64 key

_erfc = np.vectorize(math.erfc, otypes=[np.float64])


def normal_sf(x) -> np.ndarray:
    """Φ̄(x) = Φ(−x) elementwise, float64 (erfc)."""
    return 0.5 * _erfc(np.asarray(x, np.float64) / math.sqrt(2.0))


# Acklam's rational approximation to Φ⁻¹ (relative error 1.2e-9), refined by one Halley step
_A = (
    -39.69683028665376,
    220.9460984245205,
    -275.9285104469687,
    138.3577518672690,
    -30.66479806614716,
    2.506628277459239,
)
_B = (-54.47609879822406, 161.5858368580409, -155.6989798598866, 66.80131188771972, -13.28068155288572)
_C = (
    -7.784894002430293e-3,
    -0.3223964580411365,
    -2.400758277161838,
    -2.549732539343734,
    4.374664141464968,
    2.938163982698783,
)
_D = (7.784695709041462e-3, 0.3224671290700398, 2.445134137142996, 3.754408661907416)


def _poly(coef, x):
    out = np.zeros_like(x)
    for c in coef:
        out = out * x + c
    return out


def _lower_quantile(u) -> np.ndarray:
    """Φ⁻¹(u) for u ∈ (0, ½] elementwise (full float64 precision down to u = 1e-300)."""
    u = np.asarray(u, np.float64)
    x = np.empty_like(u)
    tail = u < 0.02425
    q = np.sqrt(-2.0 * np.log(u[tail]))
    x[tail] = _poly(_C, q) / (_poly(_D, q) * q + 1.0)
    q = u[~tail] - 0.5
    r = q * q
    x[~tail] = _poly(_A, r) * q / (_poly(_B, r) * r + 1.0)
    e = normal_sf(-x) - u
    step = e * math.sqrt(2.0 * math.pi) * np.exp(0.5 * x * x)
    return x - step / (1.0 + 0.5 * x * step)


def normal_quantile(u) -> np.ndarray:
    """Φ⁻¹(u) for u ∈ (0, 1) elementwise, float64.

    Example:
        >>> normal_quantile([0.5, normal_sf(4.0)]).round(12).tolist()
        [0.0, -4.0]
    """
    u = np.asarray(u, np.float64)
    upper = u > 0.5
    x = _lower_quantile(np.where(upper, 1.0 - u, u))
    return np.where(upper, -x, x)


def _toward_zero(lo, hi):
    """The box [lo, hi) mirrored, where it lies above 0, to [−hi, −lo): its tail probabilities
    are then small numbers that erfc gives to full precision (not 1 − a number near 1)."""
    flip = lo > 0
    return np.where(flip, -hi, lo), np.where(flip, -lo, hi), flip


def box_mass(lo, hi) -> np.ndarray:
    """P(c) = φ-mass of the boxes [lo, hi) (K, D) → (K,), exact.

    Example:
        >>> float(box_mass(np.array([[0.0, -np.inf]]), np.array([[np.inf, np.inf]]))[0])
        0.5
    """
    a, b, _flip = _toward_zero(np.asarray(lo, np.float64), np.asarray(hi, np.float64))
    return np.prod(normal_sf(-b) - normal_sf(-a), axis=-1)


def truncated_normal(gen: np.random.Generator, lo, hi) -> np.ndarray:
    """One draw of φ truncated to each box [lo, hi) (S, D) → (S, D), by inversion."""
    a, b, flip = _toward_zero(np.asarray(lo, np.float64), np.asarray(hi, np.float64))
    pa, pb = normal_sf(-a), normal_sf(-b)
    z = np.clip(normal_quantile(pa + gen.random(a.shape) * (pb - pa)), a, b)
    return np.where(flip, -z, z)


class Cells(NamedTuple):
    """A set C of grid cells (K of them).

    Attributes:
        ids: (K, D) int64, the cells' integer vectors i (the box [h·i, h·(i + 1))).
        keys: (K,) int64, sorted, one per cell (`_keys`), for lookups.
        mass: (K,) float64, P(c).
        width: h.
    """

    ids: np.ndarray
    keys: np.ndarray
    mass: np.ndarray
    width: float


def _keys(index) -> np.ndarray:
    key = np.zeros(index.shape[0], np.int64)
    for d in range(index.shape[1]):
        key = (key << 21) | (index[:, d] + _OFFSET)
    return key


def _from_index(index, width: float) -> Cells:
    index = np.unique(np.asarray(index, np.int64).reshape(len(index), -1), axis=0)
    order = np.argsort(_keys(index), kind="stable")
    index = index[order]
    return Cells(index, _keys(index), box_mass(width * index, width * (index + 1)), float(width))


def _around(points, width: float, margin: int) -> np.ndarray:
    d = points.shape[1]
    own = np.floor(points / width).astype(np.int64)
    steps = np.arange(-margin, margin + 1)
    offsets = np.stack(np.meshgrid(*[steps] * d, indexing="ij"), -1).reshape(-1, d)
    return (own[:, None, :] + offsets[None]).reshape(-1, d)


def cells_around(points, width: float = CELL_WIDTH, margin: int = CELL_MARGIN) -> Cells:
    """C: every cell within `margin` cells (per coordinate) of a point's own, points (S, D).

    Example:
        >>> c = cells_around(np.zeros((1, 2)), 0.5, 1)
        >>> len(c.mass), round(float(c.mass.sum()), 4)    # the box [-0.5, 1)²
        (9, 0.2839)
    """
    points = np.asarray(points, np.float64)
    if points.ndim != 2 or not len(points):
        raise ValueError("cells_around needs points (S, D) with S ≥ 1")
    if points.shape[1] > CELL_DIM:
        raise ValueError(f"the cells proposal is for D ≤ {CELL_DIM}, not D = {points.shape[1]}")
    return _from_index(_around(points, width, margin), width)


def grow(cells: Cells, points, margin: int = CELL_MARGIN) -> Cells:
    """C with the cells around `points` (S, D) added."""
    points = np.asarray(points, np.float64).reshape(-1, cells.ids.shape[1])
    if not len(points):
        return cells
    return _from_index(np.concatenate([cells.ids, _around(points, cells.width, margin)]), cells.width)


def lookup(cells: Cells, z) -> np.ndarray:
    """(S,) the position in C of the cell holding each row of z, or −1 outside C."""
    z = np.asarray(z, np.float64)
    own = np.floor(z / cells.width)
    inside = np.all(np.abs(own) < _OFFSET - 1, axis=1)  # far beyond any cell: outside
    key = _keys(np.where(inside[:, None], own, 0).astype(np.int64))
    pos = np.minimum(np.searchsorted(cells.keys, key), len(cells.keys) - 1)
    return np.where(inside & (cells.keys[pos] == key), pos, -1)


def draw(gen: np.random.Generator, cells: Cells, m: int) -> np.ndarray:
    """m rows of q_C: a cell with probability P(c)/P(C), then φ truncated to it."""
    share = cells.mass / cells.mass.sum()
    which = np.minimum(np.searchsorted(np.cumsum(share), gen.random(m) * float(np.sum(share))), len(share) - 1)
    lo = cells.width * cells.ids[which]
    return truncated_normal(gen, lo, lo + cells.width)


def density_ratio(cells: Cells, z) -> tuple[np.ndarray, np.ndarray]:
    """(q_C(z)/φ(z) (S,): 1/P(C) inside C, else 0; the cell of each row (S,), −1 outside C)."""
    where = lookup(cells, z)
    return np.where(where >= 0, 1.0 / float(cells.mass.sum()), 0.0), where


__all__ = [
    "CELL_DIM",
    "CELL_MARGIN",
    "CELL_WIDTH",
    "Cells",
    "box_mass",
    "cells_around",
    "density_ratio",
    "draw",
    "grow",
    "lookup",
    "normal_quantile",
    "normal_sf",
    "truncated_normal",
]
