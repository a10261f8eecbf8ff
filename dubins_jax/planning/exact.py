"""The exact minimum-time join of the loiter circle: Dubins paths to tangent poses on C.

Notation: start x0 = (x, y, θ) (3,); turn radius r, speed v; C the counter-clockwise
circle of radius R around c; its tangent pose at phase φ is g(φ) = (c + R(sin φ, −cos φ), φ).

The shortest path from x0 to a pose is one of the six Dubins words LSL, RSR, LSR, RSL,
RLR, LRL (Dubins 1957), each with a closed form for its three segment lengths (here in
the normalised form of Shkel & Lumelsky 2001: lengths in units of r).  The minimum time
to join C is min over φ of that length, divided by v.  The minimum over φ is found on a
grid of `n_grid` phases and refined by golden-section search around the best one; the
phase of the pose with the start's own bearing is added as a candidate, so that a start
already on C (or next to it) gets its (near) zero time.  Works for any R and r (R ≥ r
for the orbit itself to be flyable), starts inside or outside C.

Segment controls: L = +u_max, S = 0, R = −u_max.
"""
from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp

from ..dynamics import Vehicle, wrap_angle
from ..frames import Orbit, orbit_pose

WORDS = ("LSL", "RSR", "LSR", "RSL", "RLR", "LRL")
#: control sign of each word's three segments (+1 left, 0 straight, −1 right)
WORD_SIGNS = ((1, 0, 1), (-1, 0, -1), (1, 0, -1), (-1, 0, 1), (-1, 1, -1), (1, -1, 1))
_TWO_PI = 2.0 * jnp.pi


class ExactSolution(NamedTuple):
    """Exact minimum-time join of C (scalars; (B,) leading axis when batched).

    Attributes:
        time: minimum time to join C.
        word: index into `WORDS` of the optimal word.
        segment_lengths: (3,) arc lengths of its segments (same units as R).
        segment_controls: (3,) yaw rate of each segment.
        phase: φ, the heading of the joining pose g(φ).
    """

    time: jnp.ndarray
    word: jnp.ndarray
    segment_lengths: jnp.ndarray
    segment_controls: jnp.ndarray
    phase: jnp.ndarray


def _mod2pi(a):
    return jnp.mod(a, _TWO_PI)


def word_lengths(q0, q1, rho):
    """Normalised segment lengths (6, 3) of the six words from pose q0 to pose q1.

    Infeasible words get +inf.  Multiply by rho for arc lengths.
    """
    dx, dy = q1[0] - q0[0], q1[1] - q0[1]
    d = jnp.hypot(dx, dy) / rho
    # Coincident positions (to round-off): the bearing is arbitrary; take the start's heading,
    # so that a pose to itself is the empty path rather than a full loop.  The threshold is
    # round-off, not a length: a real offset, however small, keeps its own bearing.
    tiny = 16.0 * jnp.finfo(jnp.result_type(d)).eps
    th = jnp.where(d < tiny, q0[2], jnp.arctan2(dy, dx))
    a = _mod2pi(q0[2] - th)
    b = _mod2pi(q1[2] - th)
    sa, ca, sb, cb = jnp.sin(a), jnp.cos(a), jnp.sin(b), jnp.cos(b)
    cab = jnp.cos(a - b)
    inf = jnp.inf

    def sqrt_or_nan(x):
        return jnp.sqrt(jnp.where(x >= 0.0, x, 0.0)), x >= 0.0

    # LSL
    p, ok = sqrt_or_nan(2.0 + d * d - 2.0 * cab + 2.0 * d * (sa - sb))
    tmp = jnp.arctan2(cb - ca, d + sa - sb)
    lsl = jnp.where(ok, jnp.stack([_mod2pi(tmp - a), p, _mod2pi(b - tmp)]), inf)
    # RSR
    p, ok = sqrt_or_nan(2.0 + d * d - 2.0 * cab + 2.0 * d * (sb - sa))
    tmp = jnp.arctan2(ca - cb, d - sa + sb)
    rsr = jnp.where(ok, jnp.stack([_mod2pi(a - tmp), p, _mod2pi(tmp - b)]), inf)
    # LSR
    p, ok = sqrt_or_nan(-2.0 + d * d + 2.0 * cab + 2.0 * d * (sa + sb))
    tmp = jnp.arctan2(-ca - cb, d + sa + sb) - jnp.arctan2(-2.0, p)
    lsr = jnp.where(ok, jnp.stack([_mod2pi(tmp - a), p, _mod2pi(tmp - b)]), inf)
    # RSL
    p, ok = sqrt_or_nan(-2.0 + d * d + 2.0 * cab - 2.0 * d * (sa + sb))
    tmp = jnp.arctan2(ca + cb, d - sa - sb) - jnp.arctan2(2.0, p)
    rsl = jnp.where(ok, jnp.stack([_mod2pi(a - tmp), p, _mod2pi(b - tmp)]), inf)
    # RLR
    c = (6.0 - d * d + 2.0 * cab + 2.0 * d * (sa - sb)) / 8.0
    ok = jnp.abs(c) <= 1.0
    p = _mod2pi(_TWO_PI - jnp.arccos(jnp.clip(c, -1.0, 1.0)))
    t = _mod2pi(a - jnp.arctan2(ca - cb, d - sa + sb) + 0.5 * p)
    rlr = jnp.where(ok, jnp.stack([t, p, _mod2pi(a - b - t + p)]), inf)
    # LRL
    c = (6.0 - d * d + 2.0 * cab + 2.0 * d * (sb - sa)) / 8.0
    ok = jnp.abs(c) <= 1.0
    p = _mod2pi(_TWO_PI - jnp.arccos(jnp.clip(c, -1.0, 1.0)))
    t = _mod2pi(-a - jnp.arctan2(ca - cb, d + sa - sb) + 0.5 * p)
    lrl = jnp.where(ok, jnp.stack([t, p, _mod2pi(b - a - t + p)]), inf)
    return jnp.stack([lsl, rsr, lsr, rsl, rlr, lrl])


def shortest_to_pose(q0, q1, rho):
    """(length, word index, normalised segment lengths (3,)) of the shortest Dubins path."""
    lengths = word_lengths(q0, q1, rho)
    total = jnp.sum(lengths, axis=1)
    k = jnp.argmin(total)
    return total[k] * rho, k, lengths[k]


def _length_at(x0, phase, vehicle, orbit):
    return shortest_to_pose(x0, orbit_pose(phase, orbit), vehicle.turn_radius)[0]


def exact_join(x0, vehicle: Vehicle, orbit: Orbit, n_grid: int = 720, refine: int = 48) -> ExactSolution:
    """Minimum-time join of C from x0 (see the module docstring).

    Args:
        x0: (3,) start.
        vehicle, orbit: the model.
        n_grid: phases on the initial grid (static).
        refine: golden-section iterations around the best grid phase (static).

    Returns:
        `ExactSolution`.

    Example:
        >>> exact_join(jnp.array([10., 1., jnp.pi - 0.2]), Vehicle(), Orbit()).time  # 8.6895
    """
    c = jnp.asarray(orbit.center)
    own = jnp.arctan2(x0[1] - c[1], x0[0] - c[0]) + 0.5 * jnp.pi  # tangent phase at x0's bearing
    grid = jnp.concatenate([jnp.arange(n_grid, dtype=x0.dtype) * (_TWO_PI / n_grid), own[None]])
    f = jax.vmap(lambda ph: _length_at(x0, ph, vehicle, orbit))
    vals = f(grid)
    best = grid[jnp.argmin(vals)]
    lo, hi = best - _TWO_PI / n_grid, best + _TWO_PI / n_grid
    g = 0.5 * (jnp.sqrt(5.0) - 1.0)

    def golden(carry, _):
        lo, hi = carry
        m1, m2 = hi - g * (hi - lo), lo + g * (hi - lo)
        left = _length_at(x0, m1, vehicle, orbit) <= _length_at(x0, m2, vehicle, orbit)
        return (jnp.where(left, lo, m1), jnp.where(left, m2, hi)), None

    (lo, hi), _ = jax.lax.scan(golden, (lo, hi), None, length=refine)
    cands = jnp.stack([best, 0.5 * (lo + hi), lo, hi])
    cvals = f(cands)
    phase = cands[jnp.argmin(cvals)]
    length, word, seg = shortest_to_pose(x0, orbit_pose(phase, orbit), vehicle.turn_radius)
    signs = jnp.asarray(WORD_SIGNS, x0.dtype)[word]
    return ExactSolution(time=length / vehicle.speed, word=word,
                         segment_lengths=seg * vehicle.turn_radius,
                         segment_controls=signs * vehicle.u_max, phase=wrap_angle(phase))


exact_join_batch = jax.jit(jax.vmap(exact_join, in_axes=(0, None, None, None, None)),
                           static_argnums=(3, 4))
