"""Open-loop replay of the plan's controls (the paper's "optimal controller").

u_i = controls[i] of the reference (the plan, then u = v/R on the orbit), clipped.
"""
from __future__ import annotations

import jax.numpy as jnp

from ..dynamics import Vehicle, clip_rate
from ..reference import Reference


def open_loop(ref: Reference, i, vehicle: Vehicle):
    """The planned rate of step i (scalar, clipped); i is clamped to the reference."""
    m = ref.controls.shape[0]
    return clip_rate(ref.controls[jnp.clip(i, 0, m - 1)], vehicle)
