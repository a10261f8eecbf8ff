"""Dense single shooting on optax: one bounded control per interval (method "dense").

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

This was the project's first planner; the default is now the switching-time method
of `shooting`, which reaches the exact optimum at a fraction of the cost.  The dense
method is kept because it can represent any bounded control (it is the one to extend
with other running costs), and as the smoother alternative for comparison.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

from ..dynamics import Vehicle, plain_sincos, step
from ..frames import Orbit, orbit_distance, tangent_heading_error
from .solution import Plan, PlannerOptions, Solution, minimise_with_penalty, on_orbit, solution_on_grid

DEFAULT_ITERATIONS = 4000
DEFAULT_LEARNING_RATE = 0.1

_SIGNS = ((1.0, 1.0), (-1.0, 1.0), (1.0, -1.0), (-1.0, -1.0))


def _initial_guesses(vehicle: Vehicle, orbit: Orbit, dtype):
    """(8, 3) rows (first-turn sign, last-turn sign, tanh amplitude) of the multi-start."""
    physical = jnp.arctanh(0.9 * jnp.minimum(1.0, vehicle.speed / orbit.radius / vehicle.u_max))
    rows = [
        jnp.stack([jnp.asarray(s1, dtype), jnp.asarray(s3, dtype), jnp.asarray(amp, dtype)])
        for amp in (1.0, physical)
        for s1, s3 in _SIGNS
    ]
    return jnp.stack(rows)


def _terminal(x0, w, log_t, vehicle, n):
    t_final = jnp.exp(log_t)
    u = vehicle.u_max * jnp.tanh(w)
    h = t_final / n
    s_n, _ = jax.lax.scan(lambda s, uk: (step(s, uk, vehicle, h, trig=plain_sincos), None), x0, u)
    return s_n, u, t_final


def _loss(z, x0, mu, vehicle, orbit, opts: PlannerOptions):
    w, log_t = z
    s_n, u, t_final = _terminal(x0, w, log_t, vehicle, opts.n_intervals)
    d = orbit_distance(s_n, orbit)
    e = tangent_heading_error(s_n, orbit)
    return (
        t_final
        + 0.5 * mu * (d * d + 2.0 * (1.0 - jnp.cos(e)))
        + opts.effort_weight * t_final / opts.n_intervals * jnp.sum(u * u)
    )


def _solve_one(x0, direction, vehicle, orbit, opts: PlannerOptions):
    n = opts.n_intervals
    # A smooth turn-straight-turn guess.  The loss is nearly flat along wiggles of the
    # straight part (their time cost is second order), so the optimiser keeps whatever
    # kinks the initial guess has: a step-shaped guess leaves visible steps behind.
    r = jnp.linspace(0.0, 1.0, n)
    w0 = direction[2] * (
        direction[0] * jnp.clip(1.0 - r / 0.4, 0.0, 1.0) ** 2 + direction[1] * jnp.clip((r - 0.6) / 0.4, 0.0, 1.0) ** 2
    )
    c = jnp.asarray(orbit.center)
    t0 = jnp.hypot(x0[0] - c[0], x0[1] - c[1]) / vehicle.speed + jnp.pi * vehicle.turn_radius / vehicle.speed
    z = (w0.astype(x0.dtype), jnp.log(t0).astype(x0.dtype))
    z, losses, gnorms = minimise_with_penalty(
        lambda z, mu: _loss(z, x0, mu, vehicle, orbit, opts),
        z,
        opts,
        opts.iterations or DEFAULT_ITERATIONS,
        opts.learning_rate or DEFAULT_LEARNING_RATE,
    )
    s_n, u, t_final = _terminal(x0, z[0], z[1], vehicle, n)
    return u, t_final, on_orbit(s_n, orbit, opts), losses, gnorms


def solve_dense(x0, vehicle: Vehicle, orbit: Orbit, *, options: PlannerOptions = PlannerOptions()) -> Solution:
    """The (near) minimum-time join of C from x0 by dense multi-start shooting.

    Args:
        x0: (3,) start.
        vehicle, orbit: model (numeric leaves).
        options: `PlannerOptions` (static).

    Returns:
        `Solution` with `options.n_intervals` knots of equal duration; `direction` holds the
        first-turn sign, last-turn sign and tanh amplitude of the winning initial guess.
    """
    dirs = _initial_guesses(vehicle, orbit, x0.dtype)
    u, t_final, ok, losses, gnorms = jax.vmap(lambda d: _solve_one(x0, d, vehicle, orbit, options))(dirs)
    score = jnp.where(ok, t_final, jnp.inf)
    best = jnp.where(jnp.any(ok), jnp.argmin(score), jnp.argmin(losses[:, -1]))
    n = options.n_intervals
    return Solution(
        knots_controls=u[best],
        knots_durations=jnp.full((n,), t_final[best] / n),
        converged=ok[best],
        final_loss=losses[best, -1],
        direction=dirs[best],
        loss_history=losses[best],
        grad_norm_history=gnorms[best],
        word=jnp.asarray(-1, jnp.int32),
    )


def plan_dense(
    x0, vehicle: Vehicle, orbit: Orbit, dt, n_steps: int, *, options: PlannerOptions = PlannerOptions()
) -> Plan:
    """Plan the (near) minimum-time join of C from x0 by dense multi-start shooting
    (`solve_dense`, on the rollout grid).

    Args:
        x0: (3,) start.
        vehicle, orbit: model (numeric leaves).
        dt: rollout step.
        n_steps: N, length of the returned grid (the rollout horizon plus margin).
        options: `PlannerOptions` (static).

    Returns:
        `Plan` with controls (N,) and states (N+1, 3); `direction` holds the first-turn
        sign, last-turn sign and tanh amplitude of the winning initial guess.

    Example:
        >>> x0 = jnp.array([10., 1., jnp.pi - 0.2])
        >>> p = jax.jit(plan_dense, static_argnums=4)(x0, Vehicle(), Orbit(), 0.05, 300)  # one program, N static
        >>> abs(float(p.time_to_orbit) - 8.6895) < 0.05   # ≈ 8.698, the exact optimum 8.6895
        True
    """
    return solution_on_grid(x0, solve_dense(x0, vehicle, orbit, options=options), vehicle, orbit, dt, n_steps)
