"""How far a plan is from the optimum, measured the way the planner's targets define it.

The plan's own knots (rates held for given durations) are flown with the exact arc
step, then u = v/R for `hold` seconds after the plan ends.  The pose at any time is
exact (each knot is one arc), sampled every `dt_eval`.  A sample is "on C" when
| ‖p − c‖ − R | ≤ tol_distance·R and the heading error to the tangent is ≤ tol_heading.
The join time is the start of the final run of on-C samples, provided that run lasts
to the end of the hold; otherwise the plan failed to join (NaN).  The gap is
(join time − exact time) / exact time.
"""

from __future__ import annotations

from functools import partial

import jax
import jax.numpy as jnp

from ..dynamics import Vehicle, step
from ..frames import Orbit, orbit_distance, tangent_heading_error


def knot_poses(x0, knots_controls, knots_durations, vehicle: Vehicle):
    """Poses at the knot boundaries, (n+1, 3)."""

    def body(s, k):
        s1 = step(s, k[0], vehicle, k[1])
        return s1, s1

    _, poses = jax.lax.scan(body, x0, jnp.stack([knots_controls, knots_durations], axis=1))
    return jnp.concatenate([x0[None], poses], axis=0)


@partial(jax.jit, static_argnames=("n_samples",))
def join_time(
    x0,
    knots_controls,
    knots_durations,
    vehicle: Vehicle,
    orbit: Orbit,
    dt_eval=0.002,
    n_samples: int = 20000,
    hold=2.0,
    tol_distance=0.02,
    tol_heading=0.02,
):
    """The time from which the flown plan stays on C through `hold` s past its end (NaN if never).

    Args:
        x0: (3,) start; knots_controls, knots_durations: (n,) the plan's own controls.
        n_samples: samples of the flight (static); they cover [0, T + hold], at most
            n_samples·dt_eval seconds.
    """
    poses = knot_poses(x0, knots_controls, knots_durations, vehicle)
    starts = jnp.concatenate([jnp.zeros((1,), x0.dtype), jnp.cumsum(knots_durations)])
    t_plan = starts[-1]
    omega = vehicle.speed / orbit.radius
    t = jnp.arange(n_samples, dtype=x0.dtype) * dt_eval
    k = jnp.clip(jnp.searchsorted(starts, t, side="right") - 1, 0, knots_controls.shape[0])
    u = jnp.where(k < knots_controls.shape[0], knots_controls[jnp.minimum(k, knots_controls.shape[0] - 1)], omega)
    pose = jax.vmap(lambda p, uu, tau: step(p, uu, vehicle, tau))(poses[k], u, t - starts[k])
    on = (jnp.abs(jax.vmap(lambda s: orbit_distance(s, orbit))(pose)) <= tol_distance * orbit.radius) & (
        jnp.abs(jax.vmap(lambda s: tangent_heading_error(s, orbit))(pose)) <= tol_heading
    )
    inside = t <= t_plan + hold
    off = inside & ~on
    last_off = jnp.max(jnp.where(off, jnp.arange(n_samples), -1))
    end = jnp.max(jnp.where(inside, jnp.arange(n_samples), -1))
    joined = last_off < end
    return jnp.where(joined, (last_off + 1) * dt_eval, jnp.nan)
