"""Planning many starts at the edge of the package: fixed batch shapes, one compilation.

`plan_batch` compiles once per batch size and grid length.  A command that plans a user's
file of B starts would compile anew for every B, so `plan_starts` pads the starts to one of a
few fixed bucket sizes (and runs larger files as a loop over the largest bucket), and
`plan_grid_steps` rounds the grid length up to a power of two: 64, 1,000 and 1,024 starts,
with any exact times up to the same bucket, reuse one compiled planner (and its entry in
the persistent compilation cache, see `compile_cache`).
"""

from __future__ import annotations

import math
from functools import partial

import jax
import numpy as np

from ..devices import gather, round_chunk, shard_samples
from .dispatch import exact_plan_on_grid, plan_batch
from .exact import exact_join
from .solution import PlannerOptions

#: batch sizes the planner is compiled for (rounded up to a multiple of the device count);
#: larger files loop over chunks of the largest bucket.  At most 64, for three reasons measured
#: with jaxlib 0.10.2 on this 2-core CPU:
#: - 256 deadlocks on two host devices (its first run, with both pool threads waiting; 128, 64
#:   a device, ran).  The Newton polish solves its 5×5 KKT systems with `jnp.linalg.solve`, a
#:   LAPACK custom call.  Its CPU kernel splits a large enough batch (here 128 plans × 18
#:   starts a device) into chunks that it schedules on XLA's intra-op pool, one thread per
#:   core, and blocks its own thread until they are done: when both devices' calls run on the
#:   pool's two threads, no thread is left for the chunks.
#: - a start's bits depend on how many starts its device plans at once (XLA compiles the
#:   vmapped program into other loops): 32 and 64 a device give the same bits, 128 and more
#:   others; the bucket of 16 (8 a device) others again for about one start in six.
#: - larger batches are not faster: the planner's arithmetic, not dispatch, is the cost
#:   (about 1.3 ms of CPU a plan at 32 or 64 starts a device, no less at 128 to 1,024).
BUCKETS = (16, 64)


def plan_grid_steps(t_max: float, dt: float, minimum: int = 256) -> int:
    """A grid long enough for a plan of t_max seconds: 1.5·t_max + 2 s on C, rounded up to a
    power of two (≥ `minimum`) so that similar start files share one compilation."""
    need = max(int(math.ceil((1.5 * t_max + 2.0) / dt)), minimum)
    return 1 << (need - 1).bit_length()


def plan_gap(time, exact_time):
    """(T − T*)/T*, or the absolute T − T* where T* < 1 s (a start on C has T* = 0: gap 0)."""
    time, exact_time = np.asarray(time, np.float64), np.asarray(exact_time, np.float64)
    return (time - exact_time) / np.maximum(exact_time, 1.0)


@partial(jax.jit, static_argnames=("n_steps",))
def _exact_plans(x0s, time, word, lengths, controls, vehicle, orbit, dt, n_steps: int):
    # `*a` is the five batched arguments, which mypy cannot count
    return jax.vmap(lambda *a: exact_plan_on_grid(*a, vehicle, orbit, dt, n_steps))(  # type: ignore[call-arg]
        x0s, time, word, lengths, controls
    )


def plan_starts(starts, vehicle, orbit, dt, n_steps: int, *, options: PlannerOptions = PlannerOptions(), exact=None):
    """`plan_batch` over starts (B, 3), in fixed-size padded chunks sharded over all devices.

    With `options.method == "exact"`, `exact` may be the `ExactSolution` of these starts
    (`exact_join`, B rows), solved already by the caller: it is used instead of solving again.

    The planner runs in float32 in coordinates centred on the orbit: the starts are moved by
    −c in float64 first, and the plans' x0 and states are moved back by +c in float64 (x0 is
    `starts` as given), so that the answer does not depend on where the problem sits (CONTRIBUTING.md,
    "Numbers that must hold anywhere"; a start at 1e6 has a float32 resolution of 0.06).

    Returns:
        `Plan` of NumPy arrays with a leading (B,) axis, as `plan_batch` would give, but for x0
        (B, 3) and states (B, N+1, 3) in float64 world coordinates.
    """
    world = np.asarray(starts, np.float64)
    offset = np.array([*np.asarray(orbit.center, np.float64).reshape(2), 0.0])
    starts = (world - offset).astype(np.float32)
    orbit = orbit._replace(center=(0.0, 0.0))
    b = starts.shape[0]
    size = round_chunk(next((k for k in BUCKETS if k >= b), BUCKETS[-1]))
    parts = []
    for i in range(0, b, size):
        chunk = starts[i : i + size]
        n = chunk.shape[0]
        padded = np.concatenate([chunk, np.repeat(chunk[-1:], size - n, axis=0)])
        if options.method == "exact":
            # Solved on the host in float64 first: then the compiled program has no host
            # callback, and the persistent cache can keep it.
            if exact is None:
                sol = exact_join(padded, vehicle, orbit)
            else:  # the caller's rows of this chunk, padded like the starts
                sol = jax.tree_util.tree_map(
                    lambda a: np.concatenate([a[i : i + n], np.repeat(a[i + n - 1 : i + n], size - n, axis=0)]),  # noqa: B023
                    exact,
                )
            p = _exact_plans(
                padded,
                sol.time.astype(np.float32),
                sol.word,
                sol.segment_lengths.astype(np.float32),
                sol.segment_controls.astype(np.float32),
                vehicle,
                orbit,
                dt,
                n_steps,
            )
        else:
            p = plan_batch(shard_samples(padded), vehicle, orbit, dt, n_steps, options=options)
        parts.append(jax.tree_util.tree_map(lambda a: gather(a)[:n], p))  # noqa: B023 (applied at once)
    out = jax.tree_util.tree_map(lambda *a: np.concatenate(a), *parts)
    return out._replace(x0=world, states=out.states.astype(np.float64) + offset)
