"""Vehicle model: the constant-speed Dubins car and its exact one-step map.

Notation used throughout the package:
    state  s = (x, y, θ), shape (3,): position (x, y) and heading θ (rad).
    u      yaw rate (rad/s), |u| ≤ u_max = v / r.
    dt     step length (s); time index i, state s_i at t = i·dt.
    A trajectory of N steps has states (N+1, 3) and controls (N,).

    ẋ = v cos θ,  ẏ = v sin θ,  θ̇ = u.

The helpers every other module uses: `clip_rate` (the only clip to ±u_max),
`wrap_angle` (the only angle wrap) and `sincos` (the sine and cosine of the rollout's
inner loop, see its docstring for why it is not `jnp.sin`/`jnp.cos`).
"""

from __future__ import annotations

from typing import NamedTuple

import jax.numpy as jnp
import numpy as np


class Vehicle(NamedTuple):
    """Dubins vehicle: constant speed, unless it is given speed authority.

    Attributes:
        speed: nominal forward speed v (> 0), the speed of every controller that commands
            none (all but `kanayama_v`).
        turn_radius: minimum turn radius r (> 0); u_max = v / r at speed v.
        v_min, v_max: the speed range of a speed-commanding controller.  NaN (the default)
            means no speed authority: the range is [v, v].  Always numbers, so switching
            the authority on or off does not recompile.
    """

    speed: float = 1.0
    turn_radius: float = 2.0
    v_min: float = float("nan")
    v_max: float = float("nan")

    @property
    def u_max(self):
        """Largest yaw rate v / r at the nominal speed."""
        return self.speed / self.turn_radius

    def speed_range(self):
        """(v_lo, v_hi): [v_min, v_max], or [v, v] without speed authority."""
        lo = jnp.where(jnp.isnan(self.v_min), self.speed, self.v_min)
        hi = jnp.where(jnp.isnan(self.v_max), self.speed, self.v_max)
        return lo, hi


def clip_rate(u, vehicle: Vehicle, speed=None, limit=None):
    """Clip a yaw rate to [-v/r, v/r] (v the nominal speed unless `speed` is given). Shapes broadcast.

    The constraint is the minimum turn radius, so at a commanded speed v the limit is v/r.
    `limit`, if given, is that v/r computed already (a loop computes it once, not per step).
    """
    if limit is None:
        limit = vehicle.u_max if speed is None else speed / vehicle.turn_radius
    return jnp.clip(u, -limit, limit)


def wrap_angle(a):
    """Wrap an angle to [-π, π). Shapes broadcast.

    Written with `floor` rather than `jnp.mod`: XLA's CPU backend vectorises the former
    and calls fmod element by element for the latter (3 ns/element on our machine).
    """
    two_pi = 2.0 * jnp.pi
    return a - two_pi * jnp.floor((a + jnp.pi) * (1.0 / two_pi))


# Cody–Waite split of π/2 and the minimax polynomials on [−π/4, π/4] of Cephes
# (sinf/cosf for float32, sin/cos for float64), Moshier, "Methods and Programs for
# Mathematical Functions" (1989).
_PIO2 = {
    4: (1.5703125, 4.837512969970703125e-4, 7.54978995489188216e-8),
    8: (1.57079625129699707031, 7.54978941586159635335e-8, 5.39030252995776476554e-15),
}
_SIN = {
    4: (-1.9515295891e-4, 8.3321608736e-3, -1.6666654611e-1),
    8: (
        1.58962301576546568060e-10,
        -2.50507477628578072866e-8,
        2.75573136213857245213e-6,
        -1.98412698295895385996e-4,
        8.33333333332211858878e-3,
        -1.66666666666666307295e-1,
    ),
}
_COS = {
    4: (2.443315711809948e-5, -1.388731625493765e-3, 4.166664568298827e-2),
    8: (
        -1.13585365213876817300e-11,
        2.08757008419747316778e-9,
        -2.75573141792967388112e-7,
        2.48015872888517045348e-5,
        -1.38888888888730564116e-3,
        4.16666666666665929218e-2,
    ),
}


def _horner(z, coefs):
    acc = jnp.asarray(coefs[0], z.dtype)
    for c in coefs[1:]:
        acc = acc * z + c
    return acc


def sincos(a):
    """(sin a, cos a), float32 or float64, shapes broadcast.

    XLA's CPU backend evaluates `jnp.sin`/`jnp.cos` one element at a time (about 5 ns
    each on our machine, where `exp` is vectorised at 0.7 ns), and they dominated the
    rollout's step.  This is the textbook vectorisable version: reduce by the nearest
    multiple q of π/2 in three parts (Cody–Waite), evaluate the Cephes minimax
    polynomials on [−π/4, π/4], and pick sign and swap from q mod 4.  Accurate to a few
    ulp for |a| < 1e4 (float32) and 1e9 (float64), which `tests/test_dynamics.py` checks
    against `numpy`; the rollout's headings stay far inside that.
    """
    a = jnp.asarray(a)
    if not jnp.issubdtype(a.dtype, jnp.floating):
        a = a.astype(jnp.result_type(float))
    size = 8 if np.dtype(a.dtype).itemsize >= 8 else 4
    p1, p2, p3 = _PIO2[size]
    q = jnp.round(a * (2.0 / np.pi))
    r = ((a - q * p1) - q * p2) - q * p3
    z = r * r
    s = r + r * z * _horner(z, _SIN[size])
    c = 1.0 - 0.5 * z + z * z * _horner(z, _COS[size])
    quadrant = q.astype(jnp.int32) & 3
    swap = (quadrant & 1) == 1
    sin = jnp.where(swap, c, s)
    cos = jnp.where(swap, s, c)
    sin = jnp.where(quadrant >= 2, -sin, sin)
    cos = jnp.where((quadrant == 1) | (quadrant == 2), -cos, cos)
    return sin, cos


_ATAN = (8.05374449538e-2, -1.38776856032e-1, 1.99777106478e-1, -3.33329491539e-1)  # Cephes atanf
_TAN_PI_8 = 0.4142135623730950488


def arctan2(y, x):
    """atan2(y, x) in (−π, π], shapes broadcast; vectorised in float32, `jnp.arctan2` in float64.

    XLA's CPU backend evaluates `jnp.arctan2` one element at a time (24 ns each on our machine,
    40x `exp`), as it does `sin`.  In float32 this is Cephes' `atanf` on t = min(|x|, |y|) /
    max(|x|, |y|) ∈ [0, 1] (reduced by π/4 above tan(π/8), a degree-4 polynomial in t²), then
    unfolded to the octant and quadrant: within 3 ulp of the float64 `numpy.arctan2` (`tests/test_dynamics.py`),
    atan2(±0, +0) = ±0 and atan2(±0, −0) = ±π as numpy; NaN in, NaN out.  float64 keeps XLA's
    own function, so ground truths computed in float64 do not move.
    """
    y, x = jnp.asarray(y), jnp.asarray(x)
    dtype = jnp.result_type(y, x)
    if not jnp.issubdtype(dtype, jnp.floating) or np.dtype(dtype).itemsize >= 8:
        return jnp.arctan2(y, x)
    y, x = y.astype(dtype), x.astype(dtype)
    ax, ay = jnp.abs(x), jnp.abs(y)
    big, small = jnp.maximum(ax, ay), jnp.minimum(ax, ay)
    t = small / jnp.where(big == 0, 1, big)
    high = t > _TAN_PI_8
    r = jnp.where(high, (t - 1) / (t + 1), t)
    z = r * r
    a = _horner(z, _ATAN) * z * r + r
    a = jnp.where(high, a + np.pi / 4, a)
    a = jnp.where(ay > ax, np.pi / 2 - a, a)
    a = jnp.where(jnp.signbit(x), np.pi - a, a)
    a = jnp.where(jnp.signbit(y), -a, a)
    return jnp.where(jnp.isnan(x) | jnp.isnan(y), jnp.nan, a).astype(dtype)


def arctan(a):
    """atan(a) (shapes broadcast): `arctan2(a, 1)`, vectorised in float32 (see `arctan2`)."""
    a = jnp.asarray(a)
    return arctan2(a, jnp.ones_like(a))


def plain_sincos(a):
    """(jnp.sin a, jnp.cos a): XLA's own functions, for code that is differentiated.

    The planners differentiate the step twice (Newton–KKT); `sincos`'s polynomials make
    those derivative graphs many times larger and slow to compile, while speed per
    element does not matter there.
    """
    return jnp.sin(a), jnp.cos(a)


def step(state, u, vehicle: Vehicle, dt, speed=None, trig=sincos):
    """Advance one step of length dt with the yaw rate u held constant.

    The motion is an exact circular arc: the chord has length v·dt·sinc(h), h = u·dt/2,
    and points along θ + h, which reduces to the straight line as u → 0.
    There is no discretisation error.  The direction θ + h is the rotation of θ by h,
    so the step needs the sine and cosine of θ (shared with the controllers' frames,
    XLA computes them once) and of h only.

    Args:
        state: (3,) state (x, y, θ).
        u: scalar yaw rate, used as given (clip it first with `clip_rate`).
        vehicle: the `Vehicle`.
        dt: scalar step length.
        speed: the speed held over the step (default the vehicle's nominal speed).
        trig: the (sin, cos) function: `sincos` (vectorised, for rollouts) or
            `plain_sincos` (small derivative graphs, for the planners).

    Returns:
        (3,) next state; θ is not wrapped (it stays continuous).

    Example:
        >>> step(jnp.zeros(3), 0.0, Vehicle(), 1.0)   # u = 0: a straight line of length v·dt
        Array([1., 0., 0.], dtype=float32)
    """
    x, y, th = state[0], state[1], state[2]
    half = 0.5 * u * dt
    sh, ch = trig(half)
    st, ct = trig(th)
    small = jnp.abs(half) < 1e-4
    safe = jnp.where(small, 1.0, half)
    sinc = jnp.where(small, 1.0 - half * half * (1.0 / 6.0), sh / safe)
    chord = (vehicle.speed if speed is None else speed) * dt * sinc
    return jnp.stack([x + chord * (ct * ch - st * sh), y + chord * (st * ch + ct * sh), th + 2.0 * half])


def vector_field(state, u, vehicle: Vehicle):
    """Continuous-time right-hand side f(s, u), shape (3,) (for reference integrators)."""
    st, ct = sincos(state[2])
    return jnp.stack(
        [
            vehicle.speed * ct,
            vehicle.speed * st,
            jnp.asarray(u, dtype=jnp.result_type(state)),
        ]
    )
