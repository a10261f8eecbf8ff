"""Loiter control-Lyapunov controller (Section III of the paper).

Notation: state s = (x, y, θ), shape (3,); shifted body frame (x̄, ȳ) (see `frames`);
V = x̄² + ȳ², and along the vehicle's motion V̇ = 2 x̄ (v − R u).

    k̄(x̄) = u_top                                       x̄ ≥ 0
           = (u_top − a) / (1 + exp(1/(x̄+ε) + 1/x̄)) + a   −ε < x̄ < 0
           = a                                          x̄ ≤ −ε

with u_top = min(u_max, v/R) (= u_max = 1/r in the paper, where R = r and v = 1) and
−u_max ≤ a < u_top.  The paper prints the range of a as a < −u_max and the blend
interval as (ε, 0): both are typos (see the docs' findings, "Deviations from the paper").
For R ≥ r, u_top = v/R: on x̄ < 0, k̄ ≤ v/R gives V̇ ≤ 0, and on x̄ ≥ 0, V̇ = 0.  For R < r
the circle is tighter than the vehicle can turn and V̇ > 0 on x̄ > 0: C cannot be flown.

Reference: the CLF follows the loiter construction cited by the paper as [1].
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp

from ..dynamics import Vehicle, clip_rate
from ..frames import Orbit, body_frame
from .contract import Controller


class ClfGains(NamedTuple):
    """Parameters of k̄.

    Attributes:
        a: rate used far on the negative side, −u_max ≤ a < u_top.
        eps: width ε > 0 of the smooth blend on (−ε, 0).
    """

    a: float = 0.0
    eps: float = 1.0


def top_rate(vehicle: Vehicle, orbit: Orbit):
    """u_top = min(u_max, v/R): the rate k̄ takes on x̄ ≥ 0."""
    return jnp.minimum(vehicle.u_max, vehicle.speed / orbit.radius)


def kbar(xbar, gains: ClfGains, u_top):
    """The feedback k̄(x̄) (scalar; shapes broadcast).

    The blend is evaluated at x̄ clipped to [−ε + c, −c], c = 10⁻³·min(ε, 1), so neither the
    value nor the gradient is ever inf/NaN, at x̄ = 0 and x̄ = −ε included.  At both clip bounds
    the sigmoid is saturated (|s| > 999), so on x̄ ∈ (−ε, −ε + c] and [−c, 0) the clipped blend
    is exactly the blend at x̄ (a, and (u_top − a)·1 + a), and its gradients are the same zeros.
    No output depends on two comparisons of x̄ that could disagree.  XLA may compute x̄ in two
    fused kernels that round it differently; with one mask choosing a safe point −ε/2 and another
    choosing the output, an x̄ within round-off of 0 gave the blend at −ε/2 instead of u_top
    (0.15 for a = −0.2, ε = 2, u_top = 0.5, under XLA's older CPU emitters).

    Example:
        >>> float(kbar(0.0, ClfGains(a=0.0, eps=1.0), 0.5))   # x̄ ≥ 0: u_top
        0.5
    """
    a, eps = gains.a, gains.eps
    c = 1e-3 * jnp.minimum(eps, 1.0)
    xs = jnp.clip(xbar, c - eps, -c)
    s = 1.0 / (xs + eps) + 1.0 / xs
    blend = (u_top - a) * jax.nn.sigmoid(-s) + a
    return jnp.where(xbar >= 0.0, u_top, jnp.where(xbar > -eps, blend, a))


def loiter_clf(gains: ClfGains, state, orbit: Orbit, vehicle: Vehicle):
    """The loiter CLF policy u = k̄(x̄(state)), already clipped.

    Args:
        gains: `ClfGains`.
        state: (3,) state.
        orbit: the loiter circle.
        vehicle: the vehicle.

    Returns:
        scalar yaw rate in [−u_max, u_max].
    """
    xbar = body_frame(state, orbit)[0]
    return clip_rate(kbar(xbar, gains, top_rate(vehicle, orbit)), vehicle)


def lyapunov(state, orbit: Orbit):
    """V = x̄² + ȳ² (scalar)."""
    xt = body_frame(state, orbit)
    return xt[0] ** 2 + (xt[1] + orbit.radius) ** 2


def lyapunov_rate(state, u, orbit: Orbit, vehicle: Vehicle):
    """V̇ = 2 x̄ (v − R u) (scalar), the closed form of ∂V/∂s · f(s, u)."""
    xbar = body_frame(state, orbit)[0]
    return 2.0 * xbar * (vehicle.speed - orbit.radius * u)


def escape_time(xbar0, ybar0, vehicle: Vehicle):
    """Time for the solution with u = u_max, started at x̄0 > 0, to leave {x̄ ≥ 0}.

    Section III-C (with R = r, so that x̄' = u ȳ, ȳ' = −u x̄):
    t = −atan(x̄0/ȳ0)/u_max if ȳ0 < 0, π/(2 u_max) if ȳ0 = 0, (π − atan(x̄0/ȳ0))/u_max if ȳ0 > 0.
    Equivalently (π − atan2(x̄0, ȳ0)) / u_max.
    """
    return (jnp.pi - jnp.arctan2(xbar0, ybar0)) / vehicle.u_max


def _act(gains: ClfGains, obs, carry):
    return loiter_clf(gains, obs.state, obs.orbit, obs.vehicle), carry


CLF = Controller(act=_act, gains=ClfGains(), name="clf", clipped=True)
"""The loiter CLF as a `Controller` (needs no plan)."""
