"""Gradient-based single-shooting planner on optax (replaces the paper's NLP).

Notation: start x0 (3,); n optimiser intervals of equal length h = T/n with T the free
final time; controls u_k = u_max · tanh(w_k) (bounded by construction), k < n; the
exact arc step gives the states s_0..s_n.  The loss is

    L(w, log T) = T                                   (time)
                + μ/2 · [ d(s_n)² + 2 (1 − cos e(s_n)) ]   (distance to C, heading error
                                                        to C's counter-clockwise tangent)
                + w_u · h · Σ u_k²                     (control effort)

with d = ‖p − c‖ − R and e the heading error to the tangent.  μ grows geometrically
from `penalty_start` to `penalty_end` (a continuation), Adam with a cosine-decayed
step runs inside `lax.scan`, and loss and gradient-norm histories are kept.
To find "above or below" without the paper's Δθ trick, eight starts are solved at
once: first turn left or right × last turn left or right × two turn amplitudes (tanh
argument 1, and the one giving 0.9·min(u_max, v/R)); the feasible start with the
smallest T wins.  The second amplitude matters when r ≪ R: a guess turning at a fixed
fraction of a large u_max spirals and leads to a poor local optimum (r = 0.5, R = 2:
10.87 s instead of 8.33 s).

The result is resampled onto the rollout's grid dt (each grid interval gets the
mean planned rate over it, so headings agree at the grid points) and continued on C
at u = v/R, which makes the reference of `open_loop` and the trackers.
"""
from __future__ import annotations

from functools import partial
from typing import NamedTuple

import jax
import jax.numpy as jnp
import optax

from ..dynamics import Vehicle, step
from ..frames import Orbit, orbit_distance, tangent_heading_error
from ..reference import Reference, extend_on_orbit, simulate_controls


class PlannerOptions(NamedTuple):
    """Static options of the shooting planner (hashable)."""

    n_intervals: int = 100
    iterations: int = 4000
    learning_rate: float = 0.1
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
        converged: terminal distance ≤ tol_distance·R and heading error ≤ tol_heading.
        final_loss: the optimiser's last loss.
        direction: (3,) first-turn sign, last-turn sign and tanh amplitude of the
            winning start's initial guess.
        loss_history: (iterations,) loss of the winning start.
        grad_norm_history: (iterations,) gradient norm of the winning start.
        knots_controls: (n,) the optimiser's own controls, each held for T/n.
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

    def reference(self) -> Reference:
        """The plan as a `Reference` for the rollouts."""
        return Reference(states=self.states, controls=jnp.concatenate(
            [self.controls, self.controls[-1:]]))


_SIGNS = ((1.0, 1.0), (-1.0, 1.0), (1.0, -1.0), (-1.0, -1.0))


def _initial_guesses(vehicle: Vehicle, orbit: Orbit, dtype):
    """(8, 3) rows (first-turn sign, last-turn sign, tanh amplitude) of the multi-start."""
    physical = jnp.arctanh(0.9 * jnp.minimum(1.0, vehicle.speed / orbit.radius / vehicle.u_max))
    rows = [jnp.stack([jnp.asarray(s1, dtype), jnp.asarray(s3, dtype), jnp.asarray(amp, dtype)])
            for amp in (1.0, physical) for s1, s3 in _SIGNS]
    return jnp.stack(rows)


def _terminal(x0, w, log_t, vehicle, n):
    t_final = jnp.exp(log_t)
    u = vehicle.u_max * jnp.tanh(w)
    h = t_final / n
    s_n, _ = jax.lax.scan(lambda s, uk: (step(s, uk, vehicle, h), None), x0, u)
    return s_n, u, t_final


def _loss(z, x0, mu, vehicle, orbit, opts: PlannerOptions):
    w, log_t = z
    s_n, u, t_final = _terminal(x0, w, log_t, vehicle, opts.n_intervals)
    d = orbit_distance(s_n, orbit)
    e = tangent_heading_error(s_n, orbit)
    return (t_final + 0.5 * mu * (d * d + 2.0 * (1.0 - jnp.cos(e)))
            + opts.effort_weight * t_final / opts.n_intervals * jnp.sum(u * u))


def _solve_one(x0, direction, vehicle, orbit, opts: PlannerOptions):
    n = opts.n_intervals
    # A smooth turn-straight-turn guess.  The loss is nearly flat along wiggles of the
    # straight part (their time cost is second order), so the optimiser keeps whatever
    # kinks the initial guess has: a step-shaped guess leaves visible steps behind.
    r = jnp.linspace(0.0, 1.0, n)
    w0 = direction[2] * (direction[0] * jnp.clip(1.0 - r / 0.4, 0.0, 1.0) ** 2
                         + direction[1] * jnp.clip((r - 0.6) / 0.4, 0.0, 1.0) ** 2)
    c = jnp.asarray(orbit.center)
    t0 = jnp.hypot(x0[0] - c[0], x0[1] - c[1]) / vehicle.speed + jnp.pi * vehicle.turn_radius / vehicle.speed
    z = (w0.astype(x0.dtype), jnp.log(t0).astype(x0.dtype))
    optimizer = optax.adam(optax.cosine_decay_schedule(opts.learning_rate, opts.iterations, 0.01))
    ratio = opts.penalty_end / opts.penalty_start

    def it(carry, k):
        z, st = carry
        mu = opts.penalty_start * ratio ** (k / opts.iterations)
        loss, g = jax.value_and_grad(_loss)(z, x0, mu, vehicle, orbit, opts)
        updates, st = optimizer.update(g, st, z)
        gnorm = optax.tree.norm(g)
        return (optax.apply_updates(z, updates), st), (loss, gnorm)

    (z, _), (losses, gnorms) = jax.lax.scan(it, (z, optimizer.init(z)),
                                            jnp.arange(opts.iterations, dtype=x0.dtype))
    s_n, u, t_final = _terminal(x0, z[0], z[1], vehicle, n)
    ok = ((jnp.abs(orbit_distance(s_n, orbit)) <= opts.tol_distance * orbit.radius)
          & (jnp.abs(tangent_heading_error(s_n, orbit)) <= opts.tol_heading))
    return u, t_final, ok, losses, gnorms


def resample(knots_controls, t_final, dt, n_steps: int, omega):
    """Rates on the dt grid (n_steps,) from rates held for t_final/n each, then omega.

    Each grid interval gets the mean of the planned rate over it, so the heading at
    every grid point equals the planned one.
    """
    n = knots_controls.shape[0]
    h = t_final / n
    cum = jnp.concatenate([jnp.zeros((1,), knots_controls.dtype), jnp.cumsum(knots_controls) * h])
    knots = jnp.arange(n + 1, dtype=knots_controls.dtype) * h
    t = jnp.arange(n_steps + 1, dtype=knots_controls.dtype) * dt
    big_u = jnp.where(t <= t_final, jnp.interp(t, knots, cum), cum[-1] + (t - t_final) * omega)
    return jnp.diff(big_u) / dt


def plan(x0, vehicle: Vehicle, orbit: Orbit, dt, n_steps: int,
         options: PlannerOptions = PlannerOptions()) -> Plan:
    """Plan the (near) minimum-time join of C from x0 by multi-start shooting.

    Args:
        x0: (3,) start.
        vehicle, orbit: model (numeric leaves).
        dt: rollout step.
        n_steps: N, length of the returned grid (the rollout horizon plus margin).
        options: `PlannerOptions` (static).

    Returns:
        `Plan` with controls (N,) and states (N+1, 3).

    Example:
        >>> p = plan(jnp.array([10., 1., jnp.pi - 0.2]), Vehicle(), Orbit(), 0.05, 1300)
        >>> p.time_to_orbit   # ≈ 8.71 (exact optimum 8.6895)
    """
    dirs = _initial_guesses(vehicle, orbit, x0.dtype)
    u, t_final, ok, losses, gnorms = jax.vmap(
        lambda d: _solve_one(x0, d, vehicle, orbit, options))(dirs)
    score = jnp.where(ok, t_final, jnp.inf)
    best = jnp.where(jnp.any(ok), jnp.argmin(score), jnp.argmin(losses[:, -1]))
    omega = vehicle.speed / orbit.radius
    grid_u = resample(u[best], t_final[best], dt, n_steps, omega)
    join = jnp.ceil(t_final[best] / dt - 1e-6).astype(jnp.int32)
    states = simulate_controls(x0, grid_u, vehicle, dt)
    ref = extend_on_orbit(states, grid_u, join, n_steps + 1, orbit, vehicle, dt)
    return Plan(x0=x0, controls=ref.controls[:-1], states=ref.states,
                time_to_orbit=t_final[best], join_index=join, converged=ok[best],
                final_loss=losses[best, -1], direction=dirs[best],
                loss_history=losses[best], grad_norm_history=gnorms[best],
                knots_controls=u[best])


plan_jit = jax.jit(plan, static_argnames=("n_steps", "options"))


@partial(jax.jit, static_argnames=("n_steps", "options"))
def plan_batch(x0s, vehicle: Vehicle, orbit: Orbit, dt, n_steps: int,
               options: PlannerOptions = PlannerOptions()) -> Plan:
    """`plan` vmapped over starts x0s (B, 3); every field gains a leading B axis."""
    return jax.vmap(lambda x0: plan(x0, vehicle, orbit, dt, n_steps, options))(x0s)
