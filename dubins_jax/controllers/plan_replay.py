"""Open-loop replay of the plan's controls (the paper's "optimal controller").

u_i = controls[i] of the reference (the plan, then u = v/R on the orbit), clipped.
"""

from __future__ import annotations

from ..dynamics import Vehicle, clip_rate
from ..reference import Reference, time_index
from .contract import Controller


def open_loop(ref: Reference, i, vehicle: Vehicle):
    """The planned rate of step i (scalar, clipped); i is clamped to the reference."""
    return clip_rate(ref.controls[time_index(ref, i)], vehicle)


def _act(gains, obs, carry):
    return open_loop(obs.ref, obs.i, obs.vehicle), carry


OPEN_LOOP = Controller(act=_act, name="open_loop", uses_reference=True, clipped=True)
"""The plan's replay as a `Controller` (the paper's "optimal controller")."""
