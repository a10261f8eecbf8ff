"""Planning: switching-time shooting (`shooting`, the default), dense shooting (`dense`),
the exact Dubins solution (`exact`) and the gap measurement (`evaluate`).

`plan(x0, vehicle, orbit, dt, n_steps, options)` dispatches on `options.method`
(static) and returns a `Plan` on the rollout grid; `plan_jit` and `plan_batch` are its
jitted and vmapped forms.
"""
from functools import partial

import jax
import jax.numpy as jnp

from .dense import plan_dense
from .exact import WORDS, ExactSolution, exact_join, exact_join_batch
from .plan import METHODS, Plan, PlannerOptions, plan_on_grid, resample
from .shooting import plan_shooting


def plan_exact(x0, vehicle, orbit, dt, n_steps: int, options: PlannerOptions = PlannerOptions()) -> Plan:
    """The exact solution as a `Plan` (knots: its three segments)."""
    sol = exact_join(x0, vehicle, orbit)
    empty = jnp.zeros((0,), x0.dtype)
    return plan_on_grid(x0, sol.segment_controls, sol.segment_lengths / vehicle.speed, vehicle, orbit,
                        dt, n_steps, converged=jnp.isfinite(sol.time), final_loss=sol.time,
                        direction=jnp.sign(sol.segment_controls), loss_history=empty,
                        grad_norm_history=empty, word=sol.word.astype(jnp.int32))


_PLANNERS = {"shooting": plan_shooting, "dense": plan_dense, "exact": plan_exact}


def plan(x0, vehicle, orbit, dt, n_steps: int, options: PlannerOptions = PlannerOptions()) -> Plan:
    """Plan the minimum-time join of C from x0 with `options.method`.

    Args:
        x0: (3,) start; vehicle, orbit: the model; dt: the rollout step.
        n_steps: N, length of the returned grid (static).
        options: `PlannerOptions` (static).

    Returns:
        `Plan` with controls (N,) and states (N+1, 3).
    """
    return _PLANNERS[options.method](x0, vehicle, orbit, dt, n_steps, options)


plan_jit = jax.jit(plan, static_argnames=("n_steps", "options"))


@partial(jax.jit, static_argnames=("n_steps", "options"))
def plan_batch(x0s, vehicle, orbit, dt, n_steps: int, options: PlannerOptions = PlannerOptions()) -> Plan:
    """`plan` vmapped over starts x0s (B, 3); every field gains a leading B axis."""
    return jax.vmap(lambda x0: plan(x0, vehicle, orbit, dt, n_steps, options))(x0s)


__all__ = ["METHODS", "WORDS", "ExactSolution", "Plan", "PlannerOptions", "exact_join",
           "exact_join_batch", "plan", "plan_batch", "plan_dense", "plan_exact", "plan_jit",
           "plan_on_grid", "plan_shooting", "resample"]
