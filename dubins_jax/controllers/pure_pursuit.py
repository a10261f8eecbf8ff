"""Pure pursuit of the plan (Coulter, "Implementation of the pure pursuit path tracking
algorithm", CMU-RI-TR-92-01, 1992).

Notation: reference points q_k of the plan (then the orbit), lookahead distance L.
Each step: the nearest reference index j, searched in a window around the previous j
(`reference.nearest_in_window`), then the aim point: the first q_k, k ≥ j, at distance at
least L from the vehicle (within the next `AHEAD_FACTOR`·W points; the last of them if none
is that far).  With α the angle from the heading to the aim point,

    κ = 2 sin α / L,   u = clip(v κ).
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp

from ..dynamics import Vehicle, clip_rate, sincos
from ..reference import Reference
from ..window_search import nearest_then_beyond
from .contract import Controller

AHEAD_FACTOR = 4  # aim points are searched among the 4W points after the nearest one


class PurePursuitGains(NamedTuple):
    """Attributes:
    distance: lookahead distance L (> 0); at most 4W·v·dt for the search to reach it.
    """

    distance: float = 1.5


def pursuit_target(ref: Reference, j_prev, state, distance, window: int):
    """(aim index, nearest index j) for a vehicle at `state` (int scalars)."""
    xs, ys = ref.states[:, 0], ref.states[:, 1]
    j, aim = nearest_then_beyond(xs, ys, state[0], state[1], j_prev, window, distance * distance, AHEAD_FACTOR * window)
    return aim, j


@jax.custom_jvp
def _aim_point(states, aim):
    """(x, y) of `states[aim]` ((M, 3) states, int scalar index), as two scalar lookups: vmapped,
    a row lookup is a gather of slices, slower on a CPU.  Its derivative is the row lookup's, so
    that a gradient through the reference has the same bits as with the row."""
    return states[:, 0][aim], states[:, 1][aim]


@_aim_point.defjvp
def _aim_point_jvp(primals, tangents):
    states, aim = primals
    row = tangents[0][aim]
    return _aim_point(states, aim), (row[0], row[1])


def pure_pursuit_law(gains: PurePursuitGains, state, aim_xy, vehicle: Vehicle):
    """u = clip(v · 2 sin α / L) toward the aim point (x, y) (scalar)."""
    s, c = sincos(state[2])
    dx, dy = aim_xy[0] - state[0], aim_xy[1] - state[1]
    lateral = -s * dx + c * dy  # aim point in the vehicle frame: (c dx + s dy, lateral)
    dist = jnp.sqrt(dx * dx + dy * dy)
    sin_alpha = lateral / jnp.maximum(dist, 1e-9)
    return clip_rate(vehicle.speed * 2.0 * sin_alpha / gains.distance, vehicle)


def _init():
    return jnp.asarray(0, jnp.int32)  # the nearest reference index j


def _act(gains: PurePursuitGains, obs, carry):
    aim, j = pursuit_target(obs.ref, carry, obs.state, gains.distance, obs.window)
    return pure_pursuit_law(gains, obs.state, _aim_point(obs.ref.states, aim), obs.vehicle), j.astype(jnp.int32)


PURE_PURSUIT = Controller(
    act=_act, gains=PurePursuitGains(), init=_init, name="pure_pursuit", uses_reference=True, clipped=True
)
"""Pure pursuit of the plan as a `Controller`."""
