"""`plan` and its jitted and batched forms (`plan_jit`, `plan_batch`), dispatching on
`options.method` to the solvers (`shooting`, `dense`, `exact`); see the package's notes
(`dubins_jax.planning`)."""

from functools import partial

import jax
import jax.numpy as jnp
import numpy as np
from jax.sharding import Mesh, PartitionSpec

from ..devices import AXIS
from ..dynamics import Vehicle
from ..frames import Orbit
from .dense import solve_dense
from .exact import exact_join
from .shooting import solve_shooting
from .solution import Plan, PlannerOptions, Solution, solution_on_grid


def _exact_on_host(x0, speed, turn_radius, cx, cy, radius):
    """`exact_join` for the callback: every argument broadcast to the batch shape (...)."""
    shape = x0.shape[:-1]
    params = np.stack([np.broadcast_to(a, shape).reshape(-1) for a in (speed, turn_radius, cx, cy, radius)], 1).astype(
        np.float64
    )
    flat = np.asarray(x0, np.float64).reshape(-1, 3)
    time = np.zeros(flat.shape[0])
    word = np.zeros(flat.shape[0], np.int32)
    lengths = np.zeros((flat.shape[0], 3))
    controls = np.zeros((flat.shape[0], 3))
    # One float64 solve per distinct model (a sweep may batch several).
    uniq, which = np.unique(params, axis=0, return_inverse=True)
    for m, (v, r, x, y, big_r) in enumerate(uniq):
        rows = np.nonzero(which.reshape(-1) == m)[0]
        sol = exact_join(flat[rows], Vehicle(v, r), Orbit((x, y), big_r))
        time[rows], word[rows] = sol.time, sol.word
        lengths[rows], controls[rows] = sol.segment_lengths, sol.segment_controls
    dtype = x0.dtype
    return (
        time.reshape(shape).astype(dtype),
        word.reshape(shape),
        lengths.reshape(shape + (3,)).astype(dtype),
        controls.reshape(shape + (3,)).astype(dtype),
    )


def solve_exact(x0, vehicle, orbit, *, options: PlannerOptions = PlannerOptions()) -> Solution:
    """The exact solution as a `Solution` (knots: its three segments).

    The solution is computed in float64 on the host (`jax.pure_callback`), whatever the
    dtype of x0, and rounded to it; so it is not differentiable (`jax.grad` raises).
    """
    dtype = x0.dtype
    shapes = (
        jax.ShapeDtypeStruct((), dtype),
        jax.ShapeDtypeStruct((), jnp.int32),
        jax.ShapeDtypeStruct((3,), dtype),
        jax.ShapeDtypeStruct((3,), dtype),
    )
    c = jnp.asarray(orbit.center, dtype)
    time, word, lengths, controls = jax.pure_callback(
        _exact_on_host,
        shapes,
        x0,
        *(jnp.asarray(a, dtype) for a in (vehicle.speed, vehicle.turn_radius, c[0], c[1], orbit.radius)),
        vmap_method="broadcast_all",
    )
    return exact_solution(time, word, lengths, controls, vehicle)


def exact_solution(time, word, lengths, controls, vehicle) -> Solution:
    """The `Solution` of an exact solution (time, word, segment lengths (3,) and controls (3,))."""
    empty = jnp.zeros((0,), lengths.dtype)
    return Solution(
        knots_controls=controls,
        knots_durations=lengths / vehicle.speed,
        converged=jnp.isfinite(time),
        final_loss=time,
        direction=jnp.sign(controls),
        loss_history=empty,
        grad_norm_history=empty,
        word=jnp.asarray(word, jnp.int32),
    )


def plan_exact(x0, vehicle, orbit, dt, n_steps: int, *, options: PlannerOptions = PlannerOptions()) -> Plan:
    """The exact solution as a `Plan` (`solve_exact`, on the rollout grid)."""
    return solution_on_grid(x0, solve_exact(x0, vehicle, orbit, options=options), vehicle, orbit, dt, n_steps)


def exact_plan_on_grid(x0, time, word, lengths, controls, vehicle, orbit, dt, n_steps: int) -> Plan:
    """The `Plan` of an exact solution (time, word, segment lengths (3,) and controls (3,))."""
    return solution_on_grid(x0, exact_solution(time, word, lengths, controls, vehicle), vehicle, orbit, dt, n_steps)


_SOLVERS = {"shooting": solve_shooting, "dense": solve_dense, "exact": solve_exact}


def solve(x0, vehicle, orbit, *, options: PlannerOptions = PlannerOptions()) -> Solution:
    """The minimum-time join of C from x0 with `options.method`, before it is put on a grid.

    Returns:
        `Solution`: the knots, and how the planner got there.  `solution_on_grid` (or `plan`,
        which is the two together) puts it on a rollout grid.

    Not differentiable (see `plan`).
    """
    x0, vehicle, orbit = _not_differentiable((x0, vehicle, orbit))
    return _SOLVERS[options.method](x0, vehicle, orbit, options=options)


def plan(x0, vehicle, orbit, dt, n_steps: int, *, options: PlannerOptions = PlannerOptions()) -> Plan:
    """Plan the minimum-time join of C from x0 with `options.method`.

    Args:
        x0: (3,) start; vehicle, orbit: the model; dt: the rollout step.
        n_steps: N, length of the returned grid (static).
        options: `PlannerOptions` (static).

    Returns:
        `Plan` with controls (N,) and states (N+1, 3).

    Not differentiable: the multi-start picks a winner, the exact solver runs on the host,
    and the Newton polish clips.  `jax.grad` through a plan raises a `TypeError` that says so,
    rather than returning NaN (the derivative of the exact time, where the word does not
    change, is a possible extension).
    """
    x0, vehicle, orbit, dt = _not_differentiable((x0, vehicle, orbit, dt))
    return solution_on_grid(
        x0, _SOLVERS[options.method](x0, vehicle, orbit, options=options), vehicle, orbit, dt, n_steps
    )


@jax.custom_jvp
def _not_differentiable(inputs):
    return inputs


@_not_differentiable.defjvp
def _refuse_derivative(primals, tangents):
    raise TypeError(
        "dubins_jax.plan is not differentiable (its start, vehicle, orbit or dt were "
        "differentiated): compute the plan outside the differentiated function, or use "
        "finite differences of exact_join for the minimum time"
    )


solve_jit = jax.jit(solve, static_argnames=("options",))
_on_grid_jit = jax.jit(solution_on_grid, static_argnames=("n_steps",))


def plan_jit(x0, vehicle, orbit, dt, n_steps: int, *, options: PlannerOptions = PlannerOptions()) -> Plan:
    """`plan`, compiled as two programs: the solve (`solve_jit`, one per `options` and dtype,
    whatever the horizon, grid step or lookahead: it is most of the compilation) and its
    sampling on the N-step grid (one per N).  The answer is bitwise `jax.jit(plan)`'s, but for
    the dense planner's `time_to_orbit`, the sum of its equal durations, which one fused program
    simplifies to a product (a difference of 1–2 ulp).

    Under an outer `jax.jit` or `jax.vmap` both are traced into the caller's program."""
    x0, vehicle, orbit, dt = _not_differentiable((x0, vehicle, orbit, dt))
    return _on_grid_jit(x0, solve_jit(x0, vehicle, orbit, options=options), vehicle, orbit, dt, n_steps)


@partial(jax.jit, static_argnames=("n_steps", "options"))
def plan_batch(x0s, vehicle, orbit, dt, n_steps: int, *, options: PlannerOptions = PlannerOptions()) -> Plan:
    """`plan` vmapped over starts x0s (B, 3); every field gains a leading B axis.

    With several devices and B a multiple of their count, each device plans its own share
    (`shard_map`): no collectives, which XLA's CPU backend could leave waiting on each
    other under load (a 1,024-start plan once hung with both devices in a rendezvous).
    With jaxlib 0.10.2 the shooting planner's batched LAPACK solve can still deadlock two CPU
    host devices at 128 starts a device (`batch.BUCKETS` says why): `plan_starts` keeps every
    batch at 64 starts.
    """

    def local(x, vehicle, orbit, dt):
        return jax.vmap(lambda x0: plan(x0, vehicle, orbit, dt, n_steps, options=options))(x)

    devices = jax.devices()
    if len(devices) == 1 or x0s.shape[0] % len(devices):
        return local(x0s, vehicle, orbit, dt)
    mesh = Mesh(np.asarray(devices), (AXIS,))
    rep = PartitionSpec()
    return jax.shard_map(
        local, mesh=mesh, in_specs=(PartitionSpec(AXIS), rep, rep, rep), out_specs=PartitionSpec(AXIS), check_vma=False
    )(x0s, vehicle, orbit, dt)
