"""From a `Config` to results: parameters, the nominal plan and chunked batches.

Everything here is computation (no files); progress is reported through an optional
callback so that the command line can drive a progress bar.

Sample n of a study always uses the keys fold_in(keys.start, n) (its start offset)
and fold_in(keys.noise, n) (its per-step noise), and every controller sees the same
draws, so the per-sample results do not depend on the chunk size.
"""
from __future__ import annotations

from typing import Callable, NamedTuple, Optional

import jax.numpy as jnp
import numpy as np

from .config import Config
from .controllers import ClfGains, TrackerGains
from .controllers.tracking import CORRECTED, PAPER
from .disturbances import Disturbance, disturbed_starts, has_step_noise, sample_keys
from .dynamics import Vehicle
from .frames import Orbit
from .metrics import METRIC_NAMES
from .planning import Plan, PlannerOptions, plan_jit
from .reference import Reference
from .rollout import SimParams, as_params, rollout_batch


def sim_params(cfg: Config, dtype=jnp.float32) -> SimParams:
    """The numeric pytree of a config."""
    t = cfg.tracker
    d = cfg.disturbance
    params = SimParams(
        vehicle=Vehicle(cfg.vehicle.speed, cfg.vehicle.turn_radius),
        orbit=Orbit(tuple(cfg.orbit.center), cfg.orbit.radius),
        clf=ClfGains(cfg.clf.a, cfg.clf.eps),
        tracker=TrackerGains(t.k_y, t.k_theta, CORRECTED if t.heading_sign == "corrected" else PAPER,
                             t.lookahead, t.closeness),
        disturbance=Disturbance(tuple(d.start_sigma), d.control_sigma, tuple(d.process_sigma),
                                tuple(d.drift)),
        dt=cfg.dt, delta=cfg.delta)
    return as_params(params, dtype)


def planner_options(cfg: Config) -> PlannerOptions:
    p = cfg.planner
    return PlannerOptions(n_intervals=p.n_intervals, iterations=p.iterations,
                          learning_rate=p.learning_rate, penalty_start=p.penalty_start,
                          penalty_end=p.penalty_end, effort_weight=p.effort_weight)


def reference_steps(cfg: Config) -> int:
    """Grid length of the plan: the horizon plus the lookahead and search margins."""
    return cfg.n_steps + cfg.tracker.lookahead + cfg.tracker.window + 2


def nominal_plan(cfg: Config, dtype=jnp.float32) -> Plan:
    """The shooting plan from the nominal start, on the rollout grid."""
    params = sim_params(cfg, dtype)
    x0 = jnp.asarray(cfg.start.nominal, dtype)
    return plan_jit(x0, params.vehicle, params.orbit, params.dt, reference_steps(cfg),
                    planner_options(cfg))


class Batch(NamedTuple):
    """Per-sample results of one controller: starts (S, 3) and metrics name → (S,)."""

    x0: np.ndarray
    metrics: dict


def run_batch(cfg: Config, controller: str, params: SimParams, ref: Reference, x0s, keys,
              keep_trajectory: bool = False):
    """Roll one controller out on given starts (S, 3) and noise keys (S, 2)."""
    return rollout_batch(controller, params, x0s, keys, ref, cfg.n_steps, cfg.tracker.window,
                         has_step_noise(cfg.disturbance), keep_trajectory)


def run_samples(cfg: Config, ref: Reference, keys, controllers=None, n_samples: Optional[int] = None,
                chunk: Optional[int] = None, dtype=jnp.float32,
                progress: Optional[Callable[[int], None]] = None) -> dict:
    """Run `n_samples` disturbed starts through each controller, in chunks.

    Args:
        cfg: the configuration (nominal start, disturbance, gains, horizon).
        ref: the reference (the nominal plan) for open_loop and the trackers.
        keys: `StudyKeys` (start and noise subkeys).
        controllers: names (default cfg.controllers).
        n_samples: S (default cfg.samples).
        chunk: samples per batch (default cfg.chunk); the last chunk is padded so that
            every chunk has one shape and compiles once.
        progress: called with the number of samples done after each chunk and controller.

    Returns:
        name → `Batch` with arrays of length S.
    """
    controllers = tuple(controllers or cfg.controllers)
    n = int(n_samples or cfg.samples)
    chunk = int(min(chunk or cfg.chunk, n))
    params = sim_params(cfg, dtype)
    x_nom = jnp.asarray(cfg.start.nominal, dtype)
    parts = {c: [] for c in controllers}
    starts = []
    for lo in range(0, n, chunk):
        idx = np.arange(lo, lo + chunk)
        x0s = disturbed_starts(keys.start, idx, x_nom, params.disturbance)
        nkeys = sample_keys(keys.noise, idx)
        valid = min(chunk, n - lo)
        starts.append(np.asarray(x0s)[:valid])
        for c in controllers:
            out = run_batch(cfg, c, params, ref, x0s, nkeys)
            parts[c].append({k: np.asarray(v)[:valid] for k, v in out.metrics._asdict().items()})
            if progress:
                progress(valid)
    x0_all = np.concatenate(starts)
    return {c: Batch(x0=x0_all, metrics={k: np.concatenate([p[k] for p in parts[c]])
                                         for k in METRIC_NAMES})
            for c in controllers}


__all__ = ["Batch", "nominal_plan", "planner_options", "reference_steps", "run_batch",
           "run_samples", "sim_params"]
