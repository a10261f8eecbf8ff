"""The exact minimum-time join of the loiter circle: Dubins paths to tangent poses on C.

Notation: start x0 = (x, y, θ) (3,), or a batch (B, 3); turn radius r, speed v; C the
counter-clockwise circle of radius R around c; its tangent pose at phase φ is
g(φ) = (c + R(sin φ, −cos φ), φ).

The shortest path from x0 to a pose is one of the six Dubins words LSL, RSR, LSR, RSL,
RLR, LRL (Dubins 1957), each with a closed form for its three segment lengths (here in
the normalised form of Shkel & Lumelsky 2001: lengths in units of r).  The minimum time
to join C is min over φ of min over words of L_w(φ), divided by v.

Why this is exact by construction rather than by resolution.  Each L_w(φ) is smooth
except at finitely many breakpoints: where the word stops being feasible (a square root's
argument, or the CCC cosine, crosses its bound) and where one of its segments reaches
zero length and wraps to 2π (a jump of 2πr in L_w).  The start's own bearing, where the
goal position passes through the start, is one more.  The global minimum is therefore
either the one-sided limit of some word at a breakpoint or a stationary point inside a
smooth piece.  The solver

1. samples every word on a grid of phases (uniform, plus points geometrically close to the
   start's own bearing, where the pieces are narrow when the start is near C);
2. brackets every breakpoint between neighbouring samples and bisects it down to round-off,
   keeping the limit of the word from both sides as candidates;
3. refines every discrete local minimum of a smooth piece, and the stretch of each piece
   next to each of its breakpoints, by golden section (the piece is smooth there, so this
   converges to its stationary point; the value is exact to round-off since it is
   quadratic in the phase error);
4. returns the smallest candidate, with the word pinned (at a breakpoint the argmin over
   words at the same phase may be another branch).

Everything is NumPy float64, whatever dtype the rollouts use: it is the ground truth.
The steps above run in two forms that give the same numbers to the bit: the original, on
chunks of 128 starts (`_solve_chunk_reference`, `exact_join(..., reference=True)`), and the
default block solver (`_solve_fast`), several times faster on large batches.  It performs the
same floating-point operations on the same values, only organised differently: the dense
stage on sub-blocks of 32 starts with each word's segments in contiguous arrays, the
bisections and golden sections once per block of 512 starts, sorted by word, an entry leaving
the loop once a step leaves its state bitwise unchanged (a fixed point: every later step
would too), and the candidates compared in the original order, so ties resolve the same way.
Tested against a dense brute force over phases with every word's breakpoints included, and
the word's segments flown with the exact step land on g(φ).  Inside jitted code (the
`exact` planner) it is reached through `jax.pure_callback`.

Segment controls: L = +u_max, S = 0, R = −u_max.
"""

from __future__ import annotations

import itertools
from concurrent.futures import ThreadPoolExecutor
from typing import NamedTuple

import numpy as np

WORDS = ("LSL", "RSR", "LSR", "RSL", "RLR", "LRL")
#: control sign of each word's three segments (+1 left, 0 straight, −1 right)
WORD_SIGNS = ((1, 0, 1), (-1, 0, -1), (1, 0, -1), (-1, 0, 1), (-1, 1, -1), (1, -1, 1))
_TWO_PI = 2.0 * np.pi
_GRID = 1024  # uniform phases; the pieces are smooth between breakpoints, see the docstring
_NEAR = np.geomspace(1e-13, 0.05, 44)  # offsets from each closed-form breakpoint
_TOP, _SUB = 64, 16  # grid intervals refined, and into how many parts
_BISECT = 48  # halvings of a breakpoint bracket: 2π/1024 · 2⁻⁴⁸ is below round-off
#: only candidates whose sampled length is within this (units of r) of the best sample are
#: refined: within a smooth piece, samples this dense cannot miss a dip that deep
_MARGIN = 0.25
_GOLDEN = 44  # golden-section steps: a bracket of two grid steps shrinks to ~1e-12, the
# length's error (quadratic in it at a stationary point) to far below round-off
_CHUNK = 128  # starts per vectorised pass of the reference (memory: chunk × grid × 18 float64)
_BLOCK = 512  # starts per block of the fast path: its bisections and golden sections run at once
_DENSE = 32  # starts per dense-sampling pass of the fast path (its temporaries stay in cache)


class ExactSolution(NamedTuple):
    """Exact minimum-time join of C (float64 NumPy; scalars, or a leading (B,) axis).

    Attributes:
        time: minimum time to join C.
        word: index into `WORDS` of the optimal word.
        segment_lengths: (3,) arc lengths of its segments (same units as R).
        segment_controls: (3,) yaw rate of each segment.
        phase: φ in [−π, π), the heading of the joining pose g(φ).
    """

    time: np.ndarray
    word: np.ndarray
    segment_lengths: np.ndarray
    segment_controls: np.ndarray
    phase: np.ndarray


def _mod2pi(a):
    # floor rather than np.mod: the same [0, 2π) to round-off, several times faster
    return a - _TWO_PI * np.floor(a * (1.0 / _TWO_PI))


def _lsl(d, a, b, sa, ca, sb, cb, cab):
    arg = 2.0 + d * d - 2.0 * cab + 2.0 * d * (sa - sb)
    tmp = np.arctan2(cb - ca, d + sa - sb)
    return arg >= 0.0, _mod2pi(tmp - a), np.sqrt(np.maximum(arg, 0.0)), _mod2pi(b - tmp)


def _rsr(d, a, b, sa, ca, sb, cb, cab):
    arg = 2.0 + d * d - 2.0 * cab + 2.0 * d * (sb - sa)
    tmp = np.arctan2(ca - cb, d - sa + sb)
    return arg >= 0.0, _mod2pi(a - tmp), np.sqrt(np.maximum(arg, 0.0)), _mod2pi(tmp - b)


def _lsr(d, a, b, sa, ca, sb, cb, cab):
    arg = -2.0 + d * d + 2.0 * cab + 2.0 * d * (sa + sb)
    p = np.sqrt(np.maximum(arg, 0.0))
    tmp = np.arctan2(-ca - cb, d + sa + sb) - np.arctan2(-2.0, p)
    return arg >= 0.0, _mod2pi(tmp - a), p, _mod2pi(tmp - b)


def _rsl(d, a, b, sa, ca, sb, cb, cab):
    arg = -2.0 + d * d + 2.0 * cab - 2.0 * d * (sa + sb)
    p = np.sqrt(np.maximum(arg, 0.0))
    tmp = np.arctan2(ca + cb, d - sa - sb) - np.arctan2(2.0, p)
    return arg >= 0.0, _mod2pi(a - tmp), p, _mod2pi(b - tmp)


def _rlr(d, a, b, sa, ca, sb, cb, cab):
    c = (6.0 - d * d + 2.0 * cab + 2.0 * d * (sa - sb)) / 8.0
    p = _mod2pi(_TWO_PI - np.arccos(np.clip(c, -1.0, 1.0)))
    t = _mod2pi(a - np.arctan2(ca - cb, d - sa + sb) + 0.5 * p)
    return np.abs(c) <= 1.0, t, p, _mod2pi(a - b - t + p)


def _lrl(d, a, b, sa, ca, sb, cb, cab):
    c = (6.0 - d * d + 2.0 * cab + 2.0 * d * (sb - sa)) / 8.0
    p = _mod2pi(_TWO_PI - np.arccos(np.clip(c, -1.0, 1.0)))
    t = _mod2pi(-a - np.arctan2(ca - cb, d + sa - sb) + 0.5 * p)
    return np.abs(c) <= 1.0, t, p, _mod2pi(b - a - t + p)


_WORD_FNS = (_lsl, _rsr, _lsr, _rsl, _rlr, _lrl)  # Shkel & Lumelsky's closed forms, in `WORDS` order


def word_lengths(q0, q1, rho, words=tuple(range(6))):
    """Normalised segment lengths (..., len(words), 3) of Dubins words from poses q0 to q1 (..., 3).

    Float64 NumPy; the leading axes broadcast.  Infeasible words get +inf.  Multiply by
    rho (the turn radius) for arc lengths.  `words` picks which (indices into `WORDS`).

    Example:
        >>> word_lengths(np.zeros(3), np.array([4.0, 0.0, 0.0]), 1.0)[0]   # LSL: a straight 4
        array([0., 4., 0.])
    """
    q0 = np.asarray(q0, np.float64)
    q1 = np.asarray(q1, np.float64)
    dx, dy = q1[..., 0] - q0[..., 0], q1[..., 1] - q0[..., 1]
    d = np.hypot(dx, dy) / rho
    # Coincident positions (to round-off): the bearing is arbitrary; take the start's heading,
    # so that a pose to itself is the empty path rather than a full loop.
    th = np.where(d < 16.0 * np.finfo(np.float64).eps, q0[..., 2], np.arctan2(dy, dx))
    a = _mod2pi(q0[..., 2] - th)
    b = _mod2pi(q1[..., 2] - th)
    args = (d, a, b, np.sin(a), np.cos(a), np.sin(b), np.cos(b), np.cos(a - b))
    out = np.empty(d.shape + (len(words), 3))
    with np.errstate(invalid="ignore"):
        for i, w in enumerate(words):
            ok, t, p, q = _WORD_FNS[w](*args)
            out[..., i, 0] = np.where(ok, t, np.inf)
            out[..., i, 1] = np.where(ok, p, np.inf)
            out[..., i, 2] = np.where(ok, q, np.inf)
    return out


def orbit_pose_np(phase, center, radius):
    """g(φ) in float64: (..., 3) poses c + R(sin φ, −cos φ), heading φ."""
    phase = np.asarray(phase, np.float64)
    return np.stack([center[0] + radius * np.sin(phase), center[1] - radius * np.cos(phase), phase], -1)


class _Model(NamedTuple):
    center: np.ndarray
    radius: float
    rho: float


def _segments(x0, phase, model: _Model):
    """Segments (B, K, 6, 3) of every word from starts x0 (B, 3) to g(phase (B, K))."""
    return word_lengths(x0[:, None, :], orbit_pose_np(phase, model.center, model.radius), model.rho)


def _one_word(x0, phase, word, model: _Model):
    """Segments (n, 3) of word[n] from x0[n] to g(phase[n]); start, phase, word flat (n,)."""
    out = np.empty((phase.shape[0], 3))
    goal = orbit_pose_np(phase, model.center, model.radius)
    for w in np.unique(word):
        rows = word == w
        out[rows] = word_lengths(x0[rows], goal[rows], model.rho, (int(w),))[:, 0]
    return out


def _jump(s0, s1):
    """A breakpoint lies between two samples of one word: feasibility changes or a segment wraps."""
    f0, f1 = np.isfinite(s0[..., 0]), np.isfinite(s1[..., 0])
    with np.errstate(invalid="ignore"):
        wrap = np.any(np.abs(s1 - s0) > np.pi, axis=-1)
    return (f0 != f1) | (f0 & f1 & wrap)


def _golden(x0, lo, hi, word, model: _Model):
    """Golden-section minimum of one word's length on [lo, hi] (flat arrays); (phase, length)."""
    g = 0.5 * (np.sqrt(5.0) - 1.0)
    m1, m2 = hi - g * (hi - lo), lo + g * (hi - lo)
    f1 = _one_word(x0, m1, word, model).sum(-1)
    f2 = _one_word(x0, m2, word, model).sum(-1)
    for _ in range(_GOLDEN):
        left = f1 <= f2  # keep [lo, m2]
        hi = np.where(left, m2, hi)
        lo = np.where(left, lo, m1)
        new = np.where(left, hi - g * (hi - lo), lo + g * (hi - lo))
        fn = _one_word(x0, new, word, model).sum(-1)
        m2, f2, m1, f1 = (
            np.where(left, m1, new),
            np.where(left, f1, fn),
            np.where(left, new, m2),
            np.where(left, fn, f2),
        )
    return np.where(f1 <= f2, m1, m2), np.minimum(f1, f2)


def _phase_of_center(f, center):
    """The phase φ whose final-arc circle has centre f: f − c ∥ (sin φ, −cos φ)."""
    return np.arctan2(f[..., 0] - center[0], -(f[..., 1] - center[1]))


def _circle_meets(c_a, r_a, c_b, r_b):
    """The two points (2, B, 2) where circles (c_a (2,), r_a) and (c_b (B, 2), r_b) meet.

    Where they do not meet, the two nearest points instead (the argument is clamped): near
    misses are where the narrow pieces are, so they are worth sampling too.
    """
    d_vec = c_b - c_a
    d = np.maximum(np.hypot(d_vec[:, 0], d_vec[:, 1]), 1e-300)
    u = d_vec / d[:, None]
    a = (r_a * r_a - r_b * r_b + d * d) / (2.0 * d)
    a = np.clip(a, -r_a, r_a)
    h = np.sqrt(np.maximum(r_a * r_a - a * a, 0.0))
    perp = np.stack([-u[:, 1], u[:, 0]], 1)
    base = c_a + a[:, None] * u
    return np.stack([base + h[:, None] * perp, base - h[:, None] * perp])


def breakpoint_phases(x0, model: _Model):
    """Phases (B, 17) where some word's segment is zero or its feasibility ends, in closed form.

    With one segment zero a word is a two-segment path to g(φ), and each kind has a
    closed form (ρ_m = R − r for a final left arc, R + r for a final right arc, whose
    centre is c + ρ_m(sin φ, −cos φ); c_k the start's turning centres):
      * CC (LR, RL; also LSR/RSL with no straight): the final centre is 2r from c_k;
      * the CCC feasibility limit (RLR, LRL): the final centre is 4r from c_k (same side);
      * CS (the final arc zero): the straight is tangent to C and to the start's circle,
        |c_k − c| sin(β − φ) = ±r − R;
      * SC (the first arc zero): the final circle is tangent to the start's heading line,
        ρ_m cos(φ − θ₀) = (c − p₀)·n₀ ∓ r;
      * and the start's own bearing (the goal passes through the start).
    """
    c, big_r, r = model.center, model.radius, model.rho
    p0, th = x0[:, :2], x0[:, 2]
    n0 = np.stack([-np.sin(th), np.cos(th)], 1)  # left normal of the start heading
    centres = {1: p0 + r * n0, -1: p0 - r * n0}  # left, right turning centres
    rho = {1: big_r - r, -1: big_r + r}
    out = [np.arctan2(x0[:, 1] - c[1], x0[:, 0] - c[0]) + 0.5 * np.pi]
    for k, m, dist in ((1, -1, 2 * r), (-1, 1, 2 * r), (1, 1, 4 * r), (-1, -1, 4 * r)):
        pts = _circle_meets(c, rho[m], centres[k], dist)
        out.extend(_phase_of_center(pts[i], c) for i in range(2))
    for k in (1, -1):
        w = centres[k] - c
        beta = np.arctan2(w[:, 1], w[:, 0])
        s = np.arcsin(np.clip((k * r - big_r) / np.maximum(np.hypot(w[:, 0], w[:, 1]), 1e-300), -1.0, 1.0))
        out.extend([beta - s, beta - np.pi + s])
    for m in (1, -1):
        cphi = ((c - p0) * n0).sum(1) - m * r
        a = np.arccos(np.clip(cphi / max(rho[m], 1e-300), -1.0, 1.0))
        out.extend([th + a, th - a])
    return np.stack(out, 1)


def _phase_grid(x0, own, uniform, coarse, model: _Model):
    """The phases every word is sampled at (B, K), from the uniform grid (B, G+1) and each
    start's lowest sample of any word there, `coarse` (B, G+1): the _TOP grid intervals with
    the lowest sample subdivided _SUB times, and points geometrically close to each
    closed-form breakpoint; unwrapped into one period [own − π, own + π], sorted, closed at
    both ends."""
    n = x0.shape[0]
    low = np.argsort(np.minimum(coarse[:, :-1], coarse[:, 1:]), axis=1)[:, :_TOP]  # (B, TOP)
    fine = (
        np.take_along_axis(uniform, low, 1)[:, :, None] + (np.arange(1, _SUB) / _SUB * (_TWO_PI / _GRID))[None, None, :]
    ).reshape(n, -1)
    offsets = np.concatenate([-_NEAR[::-1], [0.0], _NEAR])
    near = (breakpoint_phases(x0, model)[:, :, None] + offsets[None, None, :]).reshape(n, -1)
    grid = np.sort(
        own[:, None] - np.pi + _mod2pi(np.concatenate([uniform[:, :-1], fine, near], 1) - own[:, None] + np.pi), 1
    )
    return np.concatenate([grid, grid[:, :1] + _TWO_PI], 1)


def _solve_chunk_reference(x0, model: _Model):
    """(length/r (B,), word (B,), phase (B,)) of the minimum for starts x0 (B, 3)."""
    n = x0.shape[0]
    own = np.arctan2(x0[:, 1] - model.center[1], x0[:, 0] - model.center[0]) + 0.5 * np.pi
    uniform = own[:, None] - np.pi + np.arange(_GRID + 1)[None, :] * (_TWO_PI / _GRID)  # (B, G+1)
    # Refine where the optimum can be: the _TOP grid intervals with the lowest sample of any
    # word are subdivided _SUB times (narrow dips of CCC words hide between coarse samples).
    coarse = np.min(_segments(x0, uniform, model).sum(-1), axis=2)  # (B, G+1)
    grid = _phase_grid(x0, own, uniform, coarse, model)
    seg = _segments(x0, grid, model)  # (B, K, 6, 3)
    total = seg.sum(-1)  # (B, K, 6), inf where infeasible
    words = np.broadcast_to(np.arange(6), total.shape)
    cand_v = [total.reshape(n, -1)]
    cand_p = [np.broadcast_to(grid[:, :, None], total.shape).reshape(n, -1)]
    cand_w = [words.reshape(n, -1)]

    # Breakpoints between neighbouring samples, bisected down to round-off.
    brk = _jump(seg[:, :-1], seg[:, 1:])  # (B, K-1, 6)
    # Every breakpoint is bisected: its lower limit can be 2πr below both neighbouring samples.
    level = np.min(total, axis=(1, 2))[:, None, None] + _MARGIN
    bi, bk, bw = np.nonzero(brk)
    if bi.size:
        lo, hi = grid[bi, bk], grid[bi, bk + 1]
        s_lo = seg[bi, bk, bw]
        x_b = x0[bi]
        for _ in range(_BISECT):
            mid = 0.5 * (lo + hi)
            s_mid = _one_word(x_b, mid, bw, model)
            left = _jump(s_lo, s_mid)  # the breakpoint is in [lo, mid]
            hi = np.where(left, mid, hi)
            lo = np.where(left, lo, mid)
            s_lo = np.where(left[:, None], s_lo, s_mid)
        v_lo = _one_word(x_b, lo, bw, model).sum(-1)
        v_hi = _one_word(x_b, hi, bw, model).sum(-1)
        # The stretch of each piece next to the breakpoint, out to two grid steps.
        k_left = np.maximum(bk - 1, 0)
        k_right = np.minimum(bk + 2, grid.shape[1] - 1)
        p_l, v_l = _golden(x_b, grid[bi, k_left], lo, bw, model)
        p_r, v_r = _golden(x_b, hi, grid[bi, k_right], bw, model)
        for p, v in ((lo, v_lo), (hi, v_hi), (p_l, v_l), (p_r, v_r)):
            vals = np.full((n, bi.size), np.inf)
            vals[bi, np.arange(bi.size)] = v
            cand_v.append(vals)
            cand_p.append(np.broadcast_to(p, (n, bi.size)))
            cand_w.append(np.broadcast_to(bw, (n, bi.size)))

    # Discrete local minima inside smooth pieces, refined by golden section.
    inner = total[:, 1:-1]
    smooth = ~brk[:, :-1] & ~brk[:, 1:]
    is_min = (inner <= level) & smooth & (inner <= total[:, :-2]) & (inner <= total[:, 2:])
    mi, mk, mw = np.nonzero(is_min)
    if mi.size:
        p_m, v_m = _golden(x0[mi], grid[mi, mk], grid[mi, mk + 2], mw, model)
        vals = np.full((n, mi.size), np.inf)
        vals[mi, np.arange(mi.size)] = v_m
        cand_v.append(vals)
        cand_p.append(np.broadcast_to(p_m, (n, mi.size)))
        cand_w.append(np.broadcast_to(mw, (n, mi.size)))

    # A start that is its own joining pose to round-off has time 0 (there the closed forms
    # are 0/0: the bearing between two coincident points is arbitrary).
    for cand, part in zip((cand_v, cand_p, cand_w), _on_c_candidate(x0, model)):
        cand.append(part[:, None])

    v = np.concatenate(cand_v, 1)
    best = np.argmin(v, 1)
    r = np.arange(n)
    return v[r, best], np.concatenate(cand_w, 1)[r, best], np.concatenate(cand_p, 1)[r, best]


def _word_args(x, y, heading, phase, model: _Model):
    """The closed forms' arguments from starts (x, y, heading) to g(phase), broadcast.

    The same operations as `word_lengths(start, orbit_pose_np(phase, ...), rho)`, in the
    same order, so the same numbers; without the stacking into (..., 3) poses and out of them.
    """
    phase = np.asarray(phase, np.float64)
    dx = (model.center[0] + model.radius * np.sin(phase)) - x
    dy = (model.center[1] - model.radius * np.cos(phase)) - y
    d = np.hypot(dx, dy) / model.rho
    th = np.where(d < 16.0 * np.finfo(np.float64).eps, heading, np.arctan2(dy, dx))
    a = _mod2pi(heading - th)
    b = _mod2pi(phase - th)
    return (d, a, b, np.sin(a), np.cos(a), np.sin(b), np.cos(b), np.cos(a - b))


def _word_segments(args, w):
    """(t, p, q) of word w from `_word_args`, +inf where the word is infeasible."""
    ok, t, p, q = _WORD_FNS[w](*args)
    return np.where(ok, t, np.inf), np.where(ok, p, np.inf), np.where(ok, q, np.inf)


def _one_word_sorted(x0, phase, groups, model: _Model, total: bool = False):
    """`_one_word` for entries already sorted by word (`_slices`): one call per word, on
    contiguous slices, without np.unique and boolean masks (the same numbers).  (n, 3)
    segments, or (n,) their sums with `total` (`.sum(-1)` of three adds left to right)."""
    out = np.empty(phase.shape[0]) if total else np.empty((phase.shape[0], 3))
    with np.errstate(invalid="ignore"):
        for w, a, b in groups:
            t, p, q = _word_segments(_word_args(x0[a:b, 0], x0[a:b, 1], x0[a:b, 2], phase[a:b], model), w)
            if total:
                out[a:b] = t + p + q
            else:
                out[a:b, 0], out[a:b, 1], out[a:b, 2] = t, p, q
    return out


def _slices(ws):
    """The slices (word, start, stop) of a word-sorted array of word indices."""
    cuts = np.flatnonzero(np.diff(ws)) + 1
    bounds = np.concatenate([[0], cuts, [ws.size]])
    return [(int(ws[a]), int(a), int(b)) for a, b in itertools.pairwise(bounds) if b > a]


def _same(a, b):
    """Bitwise equality of float64 arrays, row by row (so −0 ≠ +0, and +inf = +inf)."""
    eq = a.view(np.int64) == b.view(np.int64)
    return eq if eq.ndim == 1 else eq.all(1)


def _bisect_sorted(x0, lo, hi, s_lo, words, model: _Model):
    """The reference's `_BISECT` halvings of breakpoint brackets (entries sorted by word).

    An entry whose state (lo, hi, s_lo) comes out of a halving bitwise unchanged is at a
    fixed point of the (deterministic) halving, so every later halving would leave it as it
    is: it leaves the loop, and the result is the reference's to the bit.
    """
    lo, hi, s_lo = lo.copy(), hi.copy(), s_lo.copy()
    act = np.arange(lo.size)
    for _ in range(_BISECT):
        if not act.size:
            break
        lo_a, hi_a, s_a = lo[act], hi[act], s_lo[act]
        mid = 0.5 * (lo_a + hi_a)
        s_mid = _one_word_sorted(x0[act], mid, _slices(words[act]), model)
        left = _jump(s_a, s_mid)
        hi_n = np.where(left, mid, hi_a)
        lo_n = np.where(left, lo_a, mid)
        s_n = np.where(left[:, None], s_a, s_mid)
        moved = ~(_same(hi_n, hi_a) & _same(lo_n, lo_a) & _same(s_n, s_a))
        lo[act], hi[act], s_lo[act] = lo_n, hi_n, s_n
        act = act[moved]
    return lo, hi


def _golden_sorted(x0, lo, hi, words, model: _Model):
    """`_golden` on entries sorted by word; (phase, length).  Entries at a fixed point of the
    step (state bitwise unchanged) leave the loop, as in `_bisect_sorted`."""
    g = 0.5 * (np.sqrt(5.0) - 1.0)
    groups = _slices(words)
    m1, m2 = hi - g * (hi - lo), lo + g * (hi - lo)
    f1 = _one_word_sorted(x0, m1, groups, model, total=True)
    f2 = _one_word_sorted(x0, m2, groups, model, total=True)
    lo, hi = lo.copy(), hi.copy()
    act = np.arange(lo.size)
    for _ in range(_GOLDEN):
        if not act.size:
            break
        lo_a, hi_a, m1_a, m2_a, f1_a, f2_a = lo[act], hi[act], m1[act], m2[act], f1[act], f2[act]
        left = f1_a <= f2_a  # keep [lo, m2]
        hi_n = np.where(left, m2_a, hi_a)
        lo_n = np.where(left, lo_a, m1_a)
        new = np.where(left, hi_n - g * (hi_n - lo_n), lo_n + g * (hi_n - lo_n))
        fn = _one_word_sorted(x0[act], new, _slices(words[act]), model, total=True)
        m2_n, f2_n, m1_n, f1_n = (
            np.where(left, m1_a, new),
            np.where(left, f1_a, fn),
            np.where(left, new, m2_a),
            np.where(left, fn, f2_a),
        )
        moved = ~(
            _same(lo_n, lo_a)
            & _same(hi_n, hi_a)
            & _same(m1_n, m1_a)
            & _same(m2_n, m2_a)
            & _same(f1_n, f1_a)
            & _same(f2_n, f2_a)
        )
        lo[act], hi[act], m1[act], m2[act], f1[act], f2[act] = lo_n, hi_n, m1_n, m2_n, f1_n, f2_n
        act = act[moved]
    return np.where(f1 <= f2, m1, m2), np.minimum(f1, f2)


class _Dense(NamedTuple):
    """What the dense stage of `_solve_fast` keeps of a block of starts (flat entries in the
    order np.nonzero gives them: by start, then phase, then word)."""

    best_v: np.ndarray  # (B,) the first smallest sampled length of each start
    best_w: np.ndarray
    best_p: np.ndarray
    b_i: np.ndarray  # breakpoints: start, word, bracket [lo, hi], first segments, golden ends
    b_w: np.ndarray
    b_lo: np.ndarray
    b_hi: np.ndarray
    b_s: np.ndarray
    b_left: np.ndarray
    b_right: np.ndarray
    m_i: np.ndarray  # discrete minima: start, word, bracket
    m_w: np.ndarray
    m_lo: np.ndarray
    m_hi: np.ndarray


def _dense(x0, model: _Model) -> _Dense:
    """The sampling stage of `_solve_chunk_reference`, reduced to what the later stages use.

    Every word's three segments are kept as separate contiguous (B, K) arrays rather than
    one (B, K, 6, 3) array: the same numbers (a sum of three is the same adds left to right),
    without the strided writes and the reductions over short axes.
    """
    n = x0.shape[0]
    xs, ys, hs = x0[:, 0:1], x0[:, 1:2], x0[:, 2:3]
    own = np.arctan2(x0[:, 1] - model.center[1], x0[:, 0] - model.center[0]) + 0.5 * np.pi
    uniform = own[:, None] - np.pi + np.arange(_GRID + 1)[None, :] * (_TWO_PI / _GRID)
    with np.errstate(invalid="ignore"):
        args = _word_args(xs, ys, hs, uniform, model)
        coarse = np.full(uniform.shape, np.inf)
        for w in range(6):
            ok, t, p, q = _WORD_FNS[w](*args)
            # = the sum of the three +inf-masked segments; min is exact in any order
            np.minimum(coarse, np.where(ok, t + p + q, np.inf), out=coarse)
    grid = _phase_grid(x0, own, uniform, coarse, model)
    k_all = grid.shape[1]
    totals = np.empty((6, n, k_all))
    brk = np.empty((6, n, k_all - 1), bool)
    segs = []
    with np.errstate(invalid="ignore"):
        args = _word_args(xs, ys, hs, grid, model)
        for w in range(6):
            # The unmasked segments: `_jump` reads them only where the word is feasible on both
            # sides (there they are finite), so its answer is the same as on the masked ones.
            f, t, p, q = _WORD_FNS[w](*args)
            segs.append((f, t, p, q))
            np.copyto(totals[w], np.where(f, t + p + q, np.inf))
            wrap = (np.abs(t[:, 1:] - t[:, :-1]) > np.pi) | (np.abs(p[:, 1:] - p[:, :-1]) > np.pi)
            wrap |= np.abs(q[:, 1:] - q[:, :-1]) > np.pi
            brk[w] = (f[:, :-1] != f[:, 1:]) | (f[:, :-1] & f[:, 1:] & wrap)
    m = totals.min(0)  # (B, K)
    k_best = np.argmin(m, 1)
    r = np.arange(n)
    w_best = np.argmax(totals[:, r, k_best] == m[r, k_best], 0)  # the first word at that phase
    level = m.min(1)[:, None] + _MARGIN
    bw, bi, bk = np.nonzero(brk)
    o = np.lexsort((bw, bk, bi))  # np.nonzero's order of the reference's (B, K-1, 6) array
    bw, bi, bk = bw[o], bi[o], bk[o]
    inner = totals[:, :, 1:-1]
    smooth = ~brk[:, :, :-1] & ~brk[:, :, 1:]
    is_min = (inner <= level[None]) & smooth & (inner <= totals[:, :, :-2]) & (inner <= totals[:, :, 2:])
    mw, mi, mk = np.nonzero(is_min)
    o = np.lexsort((mw, mk, mi))
    mw, mi, mk = mw[o], mi[o], mk[o]
    b_s = np.empty((bi.size, 3))
    for w in range(6):
        rows = bw == w
        ok = segs[w][0][bi[rows], bk[rows]]
        for j in range(3):
            b_s[rows, j] = np.where(ok, segs[w][j + 1][bi[rows], bk[rows]], np.inf)
    return _Dense(
        best_v=m[r, k_best],
        best_w=w_best,
        best_p=grid[r, k_best],
        b_i=bi,
        b_w=bw,
        b_lo=grid[bi, bk],
        b_hi=grid[bi, bk + 1],
        b_s=b_s,
        b_left=grid[bi, np.maximum(bk - 1, 0)],
        b_right=grid[bi, np.minimum(bk + 2, k_all - 1)],
        m_i=mi,
        m_w=mw,
        m_lo=grid[mi, mk],
        m_hi=grid[mi, mk + 2],
    )


def _cat(parts, offsets, field):
    """One field of the sub-blocks' `_Dense`s, concatenated (start indices shifted to the block's)."""
    shift = field in ("b_i", "m_i")
    return np.concatenate([getattr(p, field) + o if shift else getattr(p, field) for p, o in zip(parts, offsets)])


def _first_min(n, start, v, p, w):
    """Per start (n,), the first smallest of flat candidates (start, value, phase, word)
    whose `start` is non-decreasing; +inf where a start has none (np.argmin's order)."""
    bv, bp, bw = np.full(n, np.inf), np.zeros(n), np.zeros(n, np.int64)
    if start.size:
        order = np.lexsort((np.arange(start.size), v, start))
        first = order[np.concatenate([[True], start[order][1:] != start[order][:-1]])]
        s = start[first]
        bv[s], bp[s], bw[s] = v[first], p[first], w[first]
    return bv, bp, bw


def _solve_fast(x0, model: _Model, dense_chunk: int = _DENSE):
    """`_solve_chunk_reference` on a large block of starts, to the same numbers.

    The dense sampling runs on small sub-blocks (its temporaries stay in cache), and keeps
    only what the later stages read; the bisections and golden sections then run once for
    the whole block, the entries sorted by word, which removes most of the per-call work.
    The candidates are compared in the reference's order, so ties resolve the same way.
    """
    n = x0.shape[0]
    parts = [_dense(x0[i : i + dense_chunk], model) for i in range(0, n, dense_chunk)]
    offs = list(range(0, n, dense_chunk))
    d = _Dense(*(_cat(parts, offs, f) for f in _Dense._fields))
    cand = [(d.best_v, d.best_p, d.best_w)]
    if d.b_i.size:
        order = np.argsort(d.b_w, kind="stable")
        bi, bw = d.b_i[order], d.b_w[order]
        x_b = x0[bi]
        lo, hi = _bisect_sorted(x_b, d.b_lo[order], d.b_hi[order], d.b_s[order], bw, model)
        groups = _slices(bw)
        v_lo = _one_word_sorted(x_b, lo, groups, model, total=True)
        v_hi = _one_word_sorted(x_b, hi, groups, model, total=True)
    nb = d.b_i.size
    # The golden sections next to the breakpoints and inside the smooth pieces, in one pass.
    g_x = np.concatenate([x0[bi], x0[bi], x0[d.m_i]]) if nb else x0[d.m_i]
    g_lo = np.concatenate([d.b_left[order], hi, d.m_lo]) if nb else d.m_lo
    g_hi = np.concatenate([lo, d.b_right[order], d.m_hi]) if nb else d.m_hi
    g_w = np.concatenate([bw, bw, d.m_w]) if nb else d.m_w
    if g_w.size:
        g_order = np.argsort(g_w, kind="stable")
        gp, gv = np.empty(g_w.size), np.empty(g_w.size)
        gp[g_order], gv[g_order] = _golden_sorted(g_x[g_order], g_lo[g_order], g_hi[g_order], g_w[g_order], model)
    if nb:
        # back to np.nonzero's order (by start, then phase, then word), as the reference scatters
        back = np.empty(nb, np.int64)
        back[order] = np.arange(nb)
        b_i = d.b_i
        for p, v in ((lo, v_lo), (hi, v_hi), (gp[:nb], gv[:nb]), (gp[nb : 2 * nb], gv[nb : 2 * nb])):
            cand.append(_first_min(n, b_i, v[back], p[back], d.b_w))
    if d.m_i.size:
        cand.append(_first_min(n, d.m_i, gv[2 * nb :], gp[2 * nb :], d.m_w))
    cand.append(_on_c_candidate(x0, model))
    v, p, w = cand[0]
    v, p, w = v.copy(), p.copy(), w.copy()
    for cv, cp, cw in cand[1:]:
        better = cv < v  # strict: an earlier candidate wins a tie, as np.argmin's first index
        v, p, w = np.where(better, cv, v), np.where(better, cp, p), np.where(better, cw, w)
    return v, w, p


def _on_c_candidate(x0, model: _Model):
    """(value, phase, word) of "already on C": 0 where the start is its own joining pose to
    round-off (there the closed forms are 0/0), +inf elsewhere."""
    n = x0.shape[0]
    own = np.arctan2(x0[:, 1] - model.center[1], x0[:, 0] - model.center[0]) + 0.5 * np.pi
    scale = np.maximum.reduce(
        [np.abs(x0[:, 0]), np.abs(x0[:, 1]), np.full(n, model.radius), np.full(n, np.abs(model.center).max())]
    )
    gap_pos = np.abs(np.hypot(x0[:, 0] - model.center[0], x0[:, 1] - model.center[1]) - model.radius)
    gap_head = np.abs(_mod2pi(x0[:, 2] - own + np.pi) - np.pi)
    on_c = (gap_pos <= 8 * np.finfo(np.float64).eps * scale) & (
        gap_head <= 8 * np.finfo(np.float64).eps * np.maximum(1.0, np.abs(x0[:, 2]))
    )
    return np.where(on_c, 0.0, np.inf), own, np.zeros(n, np.int64)


def exact_join(x0, vehicle, orbit, *, reference: bool = False, threads: int = 1) -> ExactSolution:
    """Minimum-time join of C from x0, exact to round-off, in float64 (module docstring).

    Args:
        x0: (3,) start or (B, 3) starts (any array type; converted to float64).
        vehicle: the `Vehicle` (speed v, turn radius r); orbit: the `Orbit` (R ≥ r).
        reference: solve with the original chunk-of-128 code (`_solve_chunk_reference`)
            instead of the faster one (`_solve_fast`); the two give the same numbers.
        threads: blocks of 512 starts solved at once on this many threads (NumPy releases
            the GIL in its loops).  The result does not depend on it.  Default 1: on two
            cores busy with other work, two threads were measured slower than one; on an
            idle machine with several cores, more pay (`dubins-jax bench planner` shows both).

    Returns:
        `ExactSolution` of float64 NumPy arrays, scalars for one start, (B,) leading axis
        for a batch.

    Example:
        >>> round(float(exact_join([10., 1., np.pi - 0.2], Vehicle(), Orbit()).time), 4)
        8.6895
    """
    x = np.asarray(x0, np.float64)
    single = x.ndim == 1
    x = np.atleast_2d(x)
    if x.ndim != 2 or x.shape[1] != 3:
        raise ValueError(f"exact_join: starts of shape {np.shape(x0)}, expected (3,) or (B, 3)")
    rho = float(vehicle.turn_radius)
    model = _Model(np.asarray(orbit.center, np.float64), float(orbit.radius), rho)
    if reference:
        parts = [_solve_chunk_reference(x[i : i + _CHUNK], model) for i in range(0, x.shape[0], _CHUNK)]
    else:
        blocks = [x[i : i + _BLOCK] for i in range(0, x.shape[0], _BLOCK)]
        workers = min(len(blocks), max(1, int(threads)))
        if workers > 1:
            with ThreadPoolExecutor(workers) as pool:
                parts = list(pool.map(lambda b: _solve_fast(b, model), blocks))
        else:
            parts = [_solve_fast(b, model) for b in blocks]
    length = np.concatenate([p[0] for p in parts]) if parts else np.zeros(0)
    word = np.concatenate([p[1] for p in parts]).astype(np.int32) if parts else np.zeros(0, np.int32)
    phase = np.concatenate([p[2] for p in parts]) if parts else np.zeros(0)
    seg = _one_word(x, phase, word, model) if x.shape[0] else np.zeros((0, 3))
    seg = np.where(length[:, None] == 0.0, 0.0, seg)  # on C already: the empty path
    signs = np.asarray(WORD_SIGNS, np.float64)[word]
    u_max = float(vehicle.speed) / rho
    sol = ExactSolution(
        time=length * rho / float(vehicle.speed),
        word=word,
        segment_lengths=seg * rho,
        segment_controls=signs * u_max,
        phase=np.mod(phase + np.pi, _TWO_PI) - np.pi,
    )
    return ExactSolution(*(f[0] for f in sol)) if single else sol


def exact_join_batch(x0s, vehicle, orbit) -> ExactSolution:
    """`exact_join` over starts x0s (B, 3) (the same function; kept for its name)."""
    return exact_join(np.atleast_2d(np.asarray(x0s, np.float64)), vehicle, orbit)
