"""Closed-loop rollouts: one `lax.scan` over time, `vmap` over samples, `jit` outside.

Notation: H = n_steps steps of length dt; state s_i (3,); batch of S samples.
A reference (see `reference`) of M ≥ H + k + 2 points is needed by `open_loop` and
the trackers; the loiter CLF ignores it (pass any `Reference`, e.g. `dummy_reference`).

Static settings (hashable Python values): controller name, n_steps, window,
noisy (whether per-step noise is drawn), noise_kind, keep_trajectory.  Everything numeric lives
in the `SimParams` pytree, so sweeping a gain or a radius does not recompile.
"""
from __future__ import annotations

from functools import partial
from typing import NamedTuple, Optional

import jax
import jax.numpy as jnp

from .controllers import CONTROLLERS, ClfGains, TrackerGains
from .disturbances import Disturbance, step_noise
from .dynamics import Vehicle, clip_rate, step
from .frames import Orbit
from .metrics import Metrics, metrics_finalize, metrics_init, metrics_update
from .reference import DEFAULT_WINDOW, Reference


class SimParams(NamedTuple):
    """Every numeric parameter of a rollout."""

    vehicle: Vehicle = Vehicle()
    orbit: Orbit = Orbit()
    clf: ClfGains = ClfGains()
    tracker: TrackerGains = TrackerGains()
    disturbance: Disturbance = Disturbance()
    dt: float = 0.05
    delta: float = 0.5


class Rollout(NamedTuple):
    """Result of one rollout.

    Attributes:
        metrics: `Metrics` (scalars; (S,) when batched).
        states: (H+1, 3) states, or None unless keep_trajectory.
        controls: (H,) applied rates, or None unless keep_trajectory.
    """

    metrics: Metrics
    states: Optional[jnp.ndarray]
    controls: Optional[jnp.ndarray]


def dummy_reference(n_points: int = 2, dtype=jnp.float32) -> Reference:
    """A placeholder reference for controllers that use none (the CLF)."""
    return Reference(states=jnp.zeros((n_points, 3), dtype), controls=jnp.zeros((n_points,), dtype))


def as_params(params: SimParams, dtype=jnp.float32) -> SimParams:
    """Cast every leaf of `params` to an array of `dtype` (lookahead stays int32)."""
    def cast(path, x):
        if path and getattr(path[-1], "name", None) == "lookahead":
            return jnp.asarray(x, jnp.int32)
        return jnp.asarray(x, dtype)
    return jax.tree_util.tree_map_with_path(cast, params)


def rollout(controller: str, params: SimParams, x0, key, ref: Reference, n_steps: int,
            window: int = DEFAULT_WINDOW, noisy: bool = False,
            keep_trajectory: bool = False, noise_kind: str = "gaussian") -> Rollout:
    """Simulate one closed loop for `n_steps` steps and return its metrics.

    Args:
        controller: name in `CONTROLLERS` ("clf", "open_loop", "mclf", "mclf_paper").
        params: `SimParams` (numeric leaves).
        x0: (3,) start state (already disturbed).
        key: this sample's noise key (used only when `noisy`).
        ref: `Reference` with M points.
        n_steps: H (static).
        window: nearest-point search half-width (static).
        noisy: draw control and process noise each step (static).
        keep_trajectory: also return states (H+1, 3) and controls (H,) (static).
        noise_kind: "gaussian" or "uniform" per-step noise (static).

    Returns:
        `Rollout`.
    """
    ctrl = CONTROLLERS[controller]
    vehicle, orbit, dist, dt = params.vehicle, params.orbit, params.disturbance, params.dt
    drift = jnp.concatenate([jnp.asarray(dist.drift, x0.dtype), jnp.zeros((1,), x0.dtype)])

    def body(carry, i):
        s, c, m = carry
        u_cmd, c, lag = ctrl.act(params, c, s, ref, i, window)
        if noisy:
            du, ds = step_noise(key, i, dist, dt, noise_kind)
            u = clip_rate(u_cmd + du, vehicle)
        else:
            u, ds = u_cmd, 0.0
        s1 = step(s, u, vehicle, dt) + drift * dt + ds
        m = metrics_update(m, i, s1, u, lag, orbit, params.delta, dt, n_steps)
        out = (s1, u) if keep_trajectory else None
        return (s1, c, m), out

    init = (x0, ctrl.init(), metrics_init(x0, orbit, params.delta))
    (s_final, _, m), traj = jax.lax.scan(body, init, jnp.arange(n_steps, dtype=jnp.int32))
    metrics = metrics_finalize(m, s_final, orbit, params.delta, dt, n_steps)
    if keep_trajectory:
        return Rollout(metrics, jnp.concatenate([x0[None], traj[0]], axis=0), traj[1])
    return Rollout(metrics, None, None)


_STATIC = ("controller", "n_steps", "window", "noisy", "keep_trajectory", "noise_kind")

rollout_jit = jax.jit(rollout, static_argnames=_STATIC)
rollout_jit.__doc__ = "`rollout`, jitted (static: " + ", ".join(_STATIC) + ")."


@partial(jax.jit, static_argnames=_STATIC)
def rollout_batch(controller: str, params: SimParams, x0s, keys, ref: Reference, n_steps: int,
                  window: int = DEFAULT_WINDOW, noisy: bool = False,
                  keep_trajectory: bool = False, noise_kind: str = "gaussian") -> Rollout:
    """`rollout` vmapped over starts and keys, jitted.

    Args:
        x0s: (S, 3) start states.
        keys: (S, 2) per-sample noise keys (see `disturbances.sample_keys`).
        (the rest as in `rollout`; params and ref are shared by all samples.)

    Returns:
        `Rollout` whose metrics are (S,) arrays (trajectories (S, H+1, 3), (S, H)).

    Example:
        >>> out = rollout_batch("clf", as_params(SimParams()), x0s, keys, dummy_reference(), 1200)
        >>> out.metrics.captured.mean()
    """
    f = lambda x0, k: rollout(controller, params, x0, k, ref, n_steps, window, noisy,
                              keep_trajectory, noise_kind)
    return jax.vmap(f, in_axes=(0, 0))(x0s, keys)
