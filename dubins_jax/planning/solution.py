"""The plan every planner returns, on the rollout's grid, and the conversion to it.

Notation: a planner's own solution is a sequence of n "knots": constant yaw rates
knots_controls (n,) held for knots_durations (n,), summing to T, the time at which
the plan joins C.  On the rollout grid dt each interval gets the mean planned rate over
it, so the headings agree at every grid point; from the join index on, the reference is
projected onto C and continued at u = v/R (see `reference.extend_on_orbit`).
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp
import optax

from ..dynamics import Vehicle, clip_rate
from ..frames import Orbit, orbit_distance, tangent_heading_error
from ..reference import Reference, extend_on_orbit, simulate_controls

METHODS = ("shooting", "dense", "exact")


class PlannerOptions(NamedTuple):
    """Static options of the planners (hashable).

    method: "shooting" (switching times, the default), "dense" (one control per
    interval) or "exact" (the closed-form Dubins solution).  `iterations` and
    `learning_rate` of None take the method's own default.
    """

    method: str = "shooting"
    n_intervals: int = 100  # dense only
    iterations: int | None = None
    learning_rate: float | None = None
    penalty_start: float = 10.0
    penalty_end: float = 1.0e4
    effort_weight: float = 1.0e-3
    tol_distance: float = 0.02  # times R
    tol_heading: float = 0.02  # rad


class Plan(NamedTuple):
    """A plan on the rollout grid, continued on the orbit.

    Attributes:
        x0: (3,) start.
        controls: (N,) rates on the dt grid (plan, then v/R on C).
        states: (N+1, 3) states on the dt grid (plan, then poses on C).
        time_to_orbit: T, the time at which the plan joins C.
        join_index: ceil(T/dt), first grid index on C.
        converged: the planner's terminal residuals are within its tolerances.
        final_loss: the optimiser's last loss (T for the exact solver).
        direction: (3,) the winning start's initial guess (method-specific; see each planner).
        loss_history: (iterations,) loss of the winning start (empty for the exact solver).
        grad_norm_history: (iterations,) its gradient norm.
        knots_controls: (n,) the planner's own controls ...
        knots_durations: (n,) ... and how long each is held.
        word: index into `exact.WORDS` of the word (−1 when the plan has no word).
    """

    x0: jnp.ndarray
    controls: jnp.ndarray
    states: jnp.ndarray
    time_to_orbit: jnp.ndarray
    join_index: jnp.ndarray
    converged: jnp.ndarray
    final_loss: jnp.ndarray
    direction: jnp.ndarray
    loss_history: jnp.ndarray
    grad_norm_history: jnp.ndarray
    knots_controls: jnp.ndarray
    knots_durations: jnp.ndarray
    word: jnp.ndarray

    def reference(self) -> Reference:
        """The plan as a `Reference` for the rollouts."""
        return Reference(states=self.states, controls=jnp.concatenate([self.controls, self.controls[-1:]]))


class Solution(NamedTuple):
    """A planner's answer before it is put on a grid: the `Plan` fields that depend on
    neither dt nor N (see `Plan` for each).  `planning.solve` returns it; `solution_on_grid`
    makes the `Plan`.  Splitting the two lets one compiled solve serve every horizon, grid
    step and lookahead (`plan_jit` compiles them as two programs)."""

    knots_controls: jnp.ndarray
    knots_durations: jnp.ndarray
    converged: jnp.ndarray
    final_loss: jnp.ndarray
    direction: jnp.ndarray
    loss_history: jnp.ndarray
    grad_norm_history: jnp.ndarray
    word: jnp.ndarray


def solution_on_grid(x0, solution: Solution, vehicle: Vehicle, orbit: Orbit, dt, n_steps: int) -> Plan:
    """The `Plan` of `solution` from x0 on the dt grid of N = `n_steps` steps."""
    fields = solution._asdict()
    return plan_on_grid(
        x0, fields.pop("knots_controls"), fields.pop("knots_durations"), vehicle, orbit, dt, n_steps, **fields
    )


def on_orbit(state, orbit: Orbit, opts: PlannerOptions):
    """Whether a terminal state is on C within the planner's tolerances (bool scalar)."""
    return (jnp.abs(orbit_distance(state, orbit)) <= opts.tol_distance * orbit.radius) & (
        jnp.abs(tangent_heading_error(state, orbit)) <= opts.tol_heading
    )


def minimise_with_penalty(loss, z0, opts: PlannerOptions, iterations: int, learning_rate: float, value_and_grad=None):
    """Adam (cosine-decayed step) on loss(z, μ), μ geometric from penalty_start to penalty_end.

    The optax transformation is built once and iterated inside `lax.scan`.  `value_and_grad`
    (z, μ) -> (loss, gradient) replaces `jax.value_and_grad(loss)` where a closed form is known.

    Returns:
        (z, loss history (iterations,), gradient-norm history (iterations,)).
    """
    optimizer = optax.adam(optax.cosine_decay_schedule(learning_rate, iterations, 0.01))
    ratio = opts.penalty_end / opts.penalty_start
    dtype = jax.tree_util.tree_leaves(z0)[0].dtype

    def it(carry, k):
        z, st = carry
        value, g = (value_and_grad or jax.value_and_grad(loss))(z, opts.penalty_start * ratio ** (k / iterations))
        updates, st = optimizer.update(g, st, z)
        return (optax.apply_updates(z, updates), st), (value, optax.tree.norm(g))

    (z, _), (losses, gnorms) = jax.lax.scan(it, (z0, optimizer.init(z0)), jnp.arange(iterations, dtype=dtype))
    return z, losses, gnorms


def resample(knots_controls, knots_durations, dt, n_steps: int, omega):
    """Rates on the dt grid (n_steps,) from rates held for the given durations, then omega.

    Each grid interval gets the mean of the planned rate over it, so the heading at every
    grid point equals the planned one.
    """
    dtype = knots_controls.dtype
    zero = jnp.zeros((1,), dtype)
    knots = jnp.concatenate([zero, jnp.cumsum(knots_durations)])
    cum = jnp.concatenate([zero, jnp.cumsum(knots_controls * knots_durations)])
    t_final = knots[-1]
    t = jnp.arange(n_steps + 1, dtype=dtype) * dt
    big_u = jnp.where(t <= t_final, jnp.interp(t, knots, cum), cum[-1] + (t - t_final) * omega)
    return jnp.diff(big_u) / dt


def plan_on_grid(
    x0, knots_controls, knots_durations, vehicle: Vehicle, orbit: Orbit, dt, n_steps: int, **fields
) -> Plan:
    """Build the `Plan` (controls (N,), states (N+1, 3)) from a planner's knots."""
    omega = vehicle.speed / orbit.radius
    t_final = jnp.sum(knots_durations)
    # A mean of bounded rates is bounded; the clip only removes float32 round-off of cumsum.
    grid_u = clip_rate(resample(knots_controls, knots_durations, dt, n_steps, omega), vehicle)
    join = jnp.ceil(t_final / dt - 1e-6).astype(jnp.int32)
    states = simulate_controls(x0, grid_u, vehicle, dt)
    ref = extend_on_orbit(states, grid_u, join, n_steps + 1, orbit, vehicle, dt)
    return Plan(
        x0=x0,
        controls=ref.controls[:-1],
        states=ref.states,
        time_to_orbit=t_final,
        join_index=join,
        knots_controls=knots_controls,
        knots_durations=knots_durations,
        **fields,
    )
