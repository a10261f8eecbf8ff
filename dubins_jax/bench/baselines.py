"""The loiter-CLF closed loop written the way a user would without JAX, for `bench`.

Both compute exactly what `rollout_batch("clf", ...)` computes in metrics-only mode:
u = clip(k̄(x̄)), the exact arc step, and the first index in the band, the last index
outside it and the control cost up to reaching it, plus the final distance to C.

  * `numpy_clf`: vectorised over the batch, a Python loop over time;
  * `numba_clf`: compiled, parallel over the batch (`prange`), a scalar loop over time.
    Numba is an optional benchmark extra (`pip install '.[bench]'`).

Their arithmetic runs in the dtype of the starts (float32 or float64).
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np


class LoopConstants(NamedTuple):
    """The numbers the closed loop needs (all floats, cast to the working dtype)."""

    speed: float
    u_max: float
    u_top: float
    a: float
    eps: float
    cx: float
    cy: float
    radius: float
    delta: float
    dt: float


def constants(params) -> LoopConstants:
    """The `LoopConstants` of a `closed_loop.SimParams` (CLF gains, vehicle, orbit)."""
    v, r = float(params.vehicle.speed), float(params.vehicle.turn_radius)
    big_r = float(params.orbit.radius)
    cx, cy = (float(c) for c in np.asarray(params.orbit.center))
    return LoopConstants(
        v,
        v / r,
        min(v / r, v / big_r),
        float(params.gains["clf"].a),
        float(params.gains["clf"].eps),
        cx,
        cy,
        big_r,
        float(params.delta),
        float(params.dt),
    )


def numpy_clf(x0s: np.ndarray, n_steps: int, c: LoopConstants):
    """The closed loop in NumPy.  Returns (reach_index, last_out, cost, final_error), each (S,)."""
    dt_ = x0s.dtype.type
    k = LoopConstants(*(dt_(v) for v in c))
    x, y, th = (x0s[:, j].copy() for j in range(3))
    s = len(x)

    def in_band(x, y):
        return np.abs(np.sqrt((x - k.cx) ** 2 + (y - k.cy) ** 2) - k.radius) <= k.delta

    inb = in_band(x, y)
    reach = np.where(inb, 0, -1)
    last_out = np.where(inb, -1, 0)
    cost = np.zeros(s, x0s.dtype)
    with np.errstate(over="ignore", divide="ignore", invalid="ignore"):
        for i in range(n_steps):
            xbar = np.cos(th) * (x - k.cx) + np.sin(th) * (y - k.cy)
            inside = (xbar > -k.eps) & (xbar < 0)
            xs = np.where(inside, xbar, -dt_(0.5) * k.eps)
            blend = (k.u_top - k.a) / (1 + np.exp(1 / (xs + k.eps) + 1 / xs)) + k.a
            u = np.clip(np.where(xbar >= 0, k.u_top, np.where(inside, blend, k.a)), -k.u_max, k.u_max)
            half = dt_(0.5) * u * k.dt
            chord = k.speed * k.dt * np.sinc(half / dt_(np.pi))
            mid = th + half
            x = x + chord * np.cos(mid)
            y = y + chord * np.sin(mid)
            th = th + 2 * half
            inb = in_band(x, y)
            not_yet = reach < 0
            cost += np.where(not_yet, u * u * k.dt, 0)
            reach = np.where(not_yet & inb, i + 1, reach)
            last_out = np.where(inb, last_out, i + 1)
    final_error = np.abs(np.sqrt((x - k.cx) ** 2 + (y - k.cy) ** 2) - k.radius)
    return reach, last_out, cost, final_error


_NUMBA_KERNEL = None


def numba_available() -> bool:
    try:
        import numba  # noqa: F401
    except ImportError:
        return False
    return True


def _numba_kernel():
    global _NUMBA_KERNEL
    if _NUMBA_KERNEL is None:
        import numba

        @numba.njit(parallel=True, cache=False)
        def kernel(x0s, n_steps, k, reach, last_out, cost, final_error):
            # k: `LoopConstants`, then 1 and 1/2, all in the working dtype (a Python
            # literal would promote float32 arithmetic to float64)
            v, u_max, u_top, a, eps, cx, cy, radius, delta, dt, one, half_c = (
                k[0],
                k[1],
                k[2],
                k[3],
                k[4],
                k[5],
                k[6],
                k[7],
                k[8],
                k[9],
                k[10],
                k[11],
            )
            for b in numba.prange(x0s.shape[0]):
                x, y, th = x0s[b, 0], x0s[b, 1], x0s[b, 2]
                inb = abs(np.sqrt((x - cx) ** 2 + (y - cy) ** 2) - radius) <= delta
                re = 0 if inb else -1
                lo = -1 if inb else 0
                c = 0 * one
                for i in range(n_steps):
                    xbar = np.cos(th) * (x - cx) + np.sin(th) * (y - cy)
                    if xbar >= 0:
                        u = u_top
                    elif xbar > -eps:
                        u = (u_top - a) / (one + np.exp(one / (xbar + eps) + one / xbar)) + a
                    else:
                        u = a
                    u = min(max(u, -u_max), u_max)
                    half = half_c * u * dt
                    sinc = np.sin(half) / half if half != 0 else one
                    chord = v * dt * sinc
                    mid = th + half
                    x += chord * np.cos(mid)
                    y += chord * np.sin(mid)
                    th += half + half
                    inb = abs(np.sqrt((x - cx) ** 2 + (y - cy) ** 2) - radius) <= delta
                    if re < 0:
                        c += u * u * dt
                        if inb:
                            re = i + 1
                    if not inb:
                        lo = i + 1
                reach[b], last_out[b], cost[b] = re, lo, c
                final_error[b] = abs(np.sqrt((x - cx) ** 2 + (y - cy) ** 2) - radius)

        _NUMBA_KERNEL = kernel
    return _NUMBA_KERNEL


def numba_clf(x0s: np.ndarray, n_steps: int, c: LoopConstants):
    """The closed loop in Numba (parallel over samples); same returns as `numpy_clf`.

    The first call for a dtype compiles (time it separately)."""
    s = x0s.shape[0]
    reach = np.empty(s, np.int64)
    last_out = np.empty(s, np.int64)
    cost = np.empty(s, x0s.dtype)
    final_error = np.empty(s, x0s.dtype)
    k = np.asarray(tuple(c) + (1.0, 0.5), x0s.dtype)
    _numba_kernel()(np.ascontiguousarray(x0s), n_steps, k, reach, last_out, cost, final_error)
    return reach, last_out, cost, final_error
