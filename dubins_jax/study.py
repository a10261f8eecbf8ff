"""From a `Config` to results: parameters, the nominal plan and streamed chunks.

Everything here is computation (no files); the caller consumes chunks as they come
(`iter_chunks`) or all at once (`run_samples`).

Sample n of a study always uses the keys fold_in(keys.start, n) (its start offset)
and fold_in(keys.noise, n) (its per-step noise), and every controller sees the same
draws, so per-sample results depend neither on the chunk size nor on the number of
devices the chunk is sharded over.
"""

from __future__ import annotations

import math
import warnings
from collections.abc import Iterator
from typing import NamedTuple

import jax.numpy as jnp
import numpy as np

from . import planning
from .closed_loop import SimParams, as_params, rollout_batch
from .config import Config, builtin_gains, group_name, load_toml, user_controllers
from .devices import gather, rollout_settings, round_chunk, shard_samples
from .disturbances import Disturbance, disturbed_starts, has_step_noise, sample_keys, study_keys
from .dynamics import Vehicle
from .frames import Orbit
from .metrics import METRIC_NAMES
from .planning import Plan, PlannerOptions, plan_gap, plan_jit
from .reference import Reference
from .starts import read_starts, resolve

# samples per batch on a CPU (`devices.SETTINGS`; a GPU's are larger); results do not depend on it
DEFAULT_CHUNK = rollout_settings("cpu").chunk


# Every study runs in coordinates centred on the orbit (CONTRIBUTING.md, "Numbers that must hold
# anywhere"): a start is moved by −c in float64, before any cast to float32, and what goes out
# (results files, `Chunk`, `Batch`) is moved back by +c in float64.  In float32 a start at
# 1e6 from the origin has a resolution of 0.06 (0.5 at 1e7): uncentred, a problem shifted by
# (1e6, 1e6) captured 6% with mclf instead of 100% (the docs' Reliability page).


def orbit_offset(cfg: Config) -> np.ndarray:
    """(3,) float64 (c_x, c_y, 0): a world state minus this is the state the rollouts see."""
    cx, cy = cfg.orbit.center
    return np.array([cx, cy, 0.0], np.float64)


def centred(cfg: Config, states) -> np.ndarray:
    """World states (..., 3) in the study's orbit-centred coordinates: s − (c, 0), in float64."""
    return np.asarray(states, np.float64) - orbit_offset(cfg)


def world(cfg: Config, states) -> np.ndarray:
    """Orbit-centred states (..., 3) (any float dtype) back in world coordinates, in float64."""
    return np.asarray(states, np.float64) + orbit_offset(cfg)


def sim_params(cfg: Config, dtype=jnp.float32) -> SimParams:
    """The numeric pytree of a config (`disturbance.scale` already applied to the σ's).

    The orbit is centred at the origin (`centred`): pass starts and references in those
    coordinates, e.g. `centred(cfg, x0s)`."""
    d = cfg.disturbance
    k = d.scale
    params = SimParams(
        vehicle=Vehicle(
            cfg.vehicle.speed,
            cfg.vehicle.turn_radius,
            *((cfg.vehicle.v_min, cfg.vehicle.v_max) if cfg.vehicle.speed_authority else (math.nan, math.nan)),
        ),
        orbit=Orbit((0.0, 0.0), cfg.orbit.radius),  # centred: see `centred`
        disturbance=Disturbance(
            tuple(k * s for s in d.start_sigma),
            k * d.control_sigma,
            tuple(k * s for s in d.process_sigma),
            tuple(d.drift),
            measurement_sigma=tuple(k * s for s in d.measurement_sigma),
            speed_bias=d.speed_bias,
            speed_sigma=k * d.speed_sigma,
            turn_radius_bias=d.turn_radius_bias,
            turn_radius_sigma=k * d.turn_radius_sigma,
            actuator_delay=d.actuator_delay,
            actuator_tau=d.actuator_tau,
            wind_mean=tuple(d.wind.mean),
            wind_sigma=tuple(k * s for s in d.wind.sigma),
            gust_sigma=tuple(k * s for s in d.wind.gust_sigma),
            gust_tau=d.wind.gust_tau,
        ),
        dt=cfg.dt,
        delta=cfg.delta,
        gains={**builtin_gains(cfg), **{name: c.gains for name, c in user_controllers(cfg).items()}},
    )
    return as_params(params, dtype)


def planner_options(cfg: Config) -> PlannerOptions:
    p = cfg.planner
    return PlannerOptions(
        method=p.method,
        n_intervals=p.n_intervals,
        iterations=p.iterations or None,
        learning_rate=p.learning_rate or None,
        penalty_start=p.penalty_start,
        penalty_end=p.penalty_end,
        effort_weight=p.effort_weight,
    )


def reference_steps(cfg: Config, max_lookahead: int | None = None) -> int:
    """Grid length of the plan: the horizon plus the lookahead and search margins (pure
    pursuit looks up to 4W points past its nearest point)."""
    if max_lookahead is None:
        gains = builtin_gains(cfg)
        max_lookahead = max(int(gains[name].lookahead) for name in ("mclf", "mclf_paper"))
    k = max_lookahead
    return cfg.n_steps + max(k + cfg.tracker.window, 5 * cfg.tracker.window) + 2


def nominal_plan(cfg: Config, dtype=jnp.float32, n_steps: int | None = None) -> Plan:
    """The shooting plan from the nominal start, on the rollout grid, in orbit-centred
    coordinates (the rollouts' reference; `paper.plan_record(..., cfg=cfg)` writes it in world
    coordinates)."""
    params = sim_params(cfg, dtype)
    x0 = jnp.asarray(centred(cfg, cfg.start.nominal), dtype)
    return plan_jit(
        x0, params.vehicle, params.orbit, params.dt, n_steps or reference_steps(cfg), options=planner_options(cfg)
    )


class PlanCheck(NamedTuple):
    """How good the nominal plan is, against the exact minimum time from the same start.

    Attributes:
        time: the plan's time to orbit T (s).
        exact_time: the exact minimum time T* (s), from `planning.exact_join`.
        gap: (T − T*) / max(T*, 1 s) (`relative_gap`): 0 for a start already on C, NaN if
            either time is NaN.
        converged: the planner's own convergence flag.
        tolerance: `planner.gap_tolerance`; allowed: `planner.allow_unconverged`.
    """

    time: float
    exact_time: float
    gap: float
    converged: bool
    tolerance: float
    allowed: bool

    @property
    def ok(self) -> bool:
        """Converged and |gap| ≤ tolerance (a plan faster than T* did not really join C)."""
        return bool(self.converged) and math.isfinite(self.gap) and abs(self.gap) <= self.tolerance

    def describe(self) -> str:
        gap = f"{self.gap:.3%}" if math.isfinite(self.gap) else "undefined"
        return (
            f"time to orbit {self.time:.4f} s, exact minimum {self.exact_time:.4f} s, gap {gap} "
            f"(tolerance {self.tolerance:.2%}), converged={bool(self.converged)}"
        )


#: (T − T*) / max(T*, 1 s): 0 for a start on C, the same definition as the `plan` command's
relative_gap = plan_gap


def check_plan(cfg: Config, plan: Plan) -> PlanCheck:
    """Measure the nominal plan against the exact solution (see `PlanCheck`)."""
    x0 = centred(cfg, cfg.start.nominal)  # the same problem as the plan's
    vehicle = Vehicle(cfg.vehicle.speed, cfg.vehicle.turn_radius)
    orbit = Orbit((0.0, 0.0), cfg.orbit.radius)
    with warnings.catch_warnings():
        # float64 is what the exact solver should see; a float32-only JAX build says it
        # truncates, which is no news worth a line on every study's stderr
        warnings.filterwarnings("ignore", message="Explicitly requested dtype float64", category=UserWarning)
        exact = float(planning.exact_join(x0, vehicle, orbit).time)
    time = float(plan.time_to_orbit)
    return PlanCheck(
        time=time,
        exact_time=exact,
        gap=float(relative_gap(time, exact)),
        converged=bool(plan.converged),
        tolerance=cfg.planner.gap_tolerance,
        allowed=cfg.planner.allow_unconverged,
    )


def controller_of(cfg: Config, spec: str):
    """What `rollout_batch` takes for a `controllers` entry: a built-in's name, or the
    imported `Controller` of 'module:attribute'."""
    return user_controllers(cfg)[group_name(spec)] if ":" in spec else spec


def run_batch(
    cfg: Config, controller: str, params: SimParams, ref: Reference, x0s, keys, keep_trajectory: bool = False
):
    """Roll one controller (a `controllers` entry) out on given starts (S, 3) and noise keys (S, 2)."""
    return rollout_batch(
        controller_of(cfg, controller),
        params,
        x0s,
        keys,
        ref,
        cfg.n_steps,
        window=cfg.tracker.window,
        noisy=has_step_noise(params.disturbance),
        keep_trajectory=keep_trajectory,
        noise_kind=cfg.disturbance.kind,
    )


def nominal_starts(cfg: Config, dtype=jnp.float32):
    """The undisturbed start of each sample, orbit-centred: the nominal start (3,), or the
    rows of `start.file` (S, 3) (centred in float64 before the cast)."""
    if cfg.start.file:
        return jnp.asarray(centred(cfg, read_starts(resolve(cfg.start.file, cfg.folder))), dtype)
    return jnp.asarray(centred(cfg, cfg.start.nominal), dtype)


def study_starts(cfg: Config, key, idx, nominal, params: SimParams):
    """The disturbed starts (len(idx), 3) of samples `idx` (see `nominal_starts`)."""
    if nominal.ndim == 2:
        rows = nominal[np.minimum(np.asarray(idx), nominal.shape[0] - 1)]  # padding rows repeat the last
        return disturbed_starts(key, idx, rows, params.disturbance, cfg.disturbance.kind)
    return disturbed_starts(key, idx, nominal, params.disturbance, cfg.disturbance.kind)


class Chunk(NamedTuple):
    """Results of samples [start, start + n) for every controller."""

    start: int
    n: int
    x0: np.ndarray  # (n, 3) float64, world coordinates
    metrics: dict  # controller → {metric: (n,)}
    states: dict  # controller → (k, H+1, 3) float64 world, for the kept trajectories in this chunk, else {}
    controls: dict  # controller → (k, H)


def chunk_ranges(cfg: Config, *, n_samples: int | None = None, chunk: int | None = None, first: int = 0) -> list:
    """The chunks of `iter_chunks` with the same arguments, as (start, n) pairs: samples
    [start, start + n) each, every chunk but the last `chunk` samples long (`chunk` rounded
    up to a multiple of the device count).

    Example:
        >>> from dubins_jax.config import Config
        >>> chunk_ranges(Config(samples=10), chunk=4)
        [(0, 4), (4, 4), (8, 2)]
    """
    n = int(n_samples or cfg.samples)
    size = _chunk_size(n, chunk)
    return [(lo, min(size, first + n - lo)) for lo in range(first, first + n, size)]


def _chunk_size(n: int, chunk: int | None) -> int:
    """Samples per batch of a study of n samples: `chunk` (default the device's,
    `devices.rollout_settings`) at most n, rounded up to a multiple of the device count;
    every chunk, the last one padded, has this length."""
    return round_chunk(int(min(chunk or rollout_settings().chunk, n)))


def iter_chunks(
    cfg: Config,
    ref: Reference,
    keys,
    *,
    controllers=None,
    n_samples: int | None = None,
    chunk: int | None = None,
    first: int = 0,
    keep_trajectories: int = 0,
    dtype=jnp.float32,
    skip=(),
) -> Iterator[Chunk]:
    """Yield the results of `n_samples` disturbed starts, one chunk at a time.

    Args:
        cfg: the configuration (nominal start, disturbance, gains, horizon).
        ref: the reference (the nominal plan) for open_loop and the trackers.
        keys: `StudyKeys` (start and noise subkeys).
        controllers: names (default cfg.controllers).
        n_samples: S (default cfg.samples).
        chunk: samples per batch (default the device's: `DEFAULT_CHUNK` on a CPU), rounded up to a multiple of the
            device count; the last chunk is padded so every chunk compiles once.
        first: index of the first sample (to resume or to split a study).
        keep_trajectories: the first K samples (of the whole study) also return their
            trajectories.
        skip: the starts of chunks (see `chunk_ranges`) not to compute (a resumed study
            has them already); the others are the same as without it.
    """
    controllers = tuple(controllers or cfg.controllers)
    ranges = chunk_ranges(cfg, n_samples=n_samples, chunk=chunk, first=first)
    size = _chunk_size(int(n_samples or cfg.samples), chunk)  # the last chunk padded: one program
    skip = frozenset(skip)
    params = sim_params(cfg, dtype)
    x_nom = nominal_starts(cfg, dtype)
    for lo, valid in ranges:
        if lo in skip:
            continue
        idx = np.arange(lo, lo + size)
        x0s = study_starts(cfg, keys.start, idx, x_nom, params)
        nkeys = sample_keys(keys.noise, idx)
        x0_sh, keys_sh = shard_samples(x0s), shard_samples(nkeys)
        metrics, states, controls = {}, {}, {}
        for spec in controllers:
            c = group_name(spec)
            out = run_batch(cfg, spec, params, ref, x0_sh, keys_sh)
            metrics[c] = {k: gather(v)[:valid] for k, v in out.metrics._asdict().items()}
            n_keep = max(0, min(keep_trajectories - lo, valid))
            if n_keep:
                traj = run_batch(cfg, spec, params, ref, x0s[:n_keep], nkeys[:n_keep], keep_trajectory=True)
                states[c], controls[c] = world(cfg, traj.states), np.asarray(traj.controls)
        yield Chunk(
            start=lo, n=valid, x0=world(cfg, np.asarray(x0s)[:valid]), metrics=metrics, states=states, controls=controls
        )


class Batch(NamedTuple):
    """Per-sample results of one controller: starts (S, 3) (float64, world coordinates) and
    metrics name → (S,)."""

    x0: np.ndarray
    metrics: dict


def run_samples(
    cfg: Config,
    ref: Reference,
    keys,
    *,
    controllers=None,
    n_samples: int | None = None,
    chunk: int | None = None,
    dtype=jnp.float32,
    progress=None,
) -> dict:
    """All of `iter_chunks` gathered in memory: controller → `Batch` of length S.

    `progress`, if given, is called with the number of samples of each chunk.
    """
    controllers = tuple(controllers or cfg.controllers)
    chunks = []
    for ch in iter_chunks(cfg, ref, keys, controllers=controllers, n_samples=n_samples, chunk=chunk, dtype=dtype):
        chunks.append(ch)
        if progress:
            progress(ch.n)
    x0_all = np.concatenate([ch.x0 for ch in chunks])
    return {
        c: Batch(x0=x0_all, metrics={k: np.concatenate([ch.metrics[c][k] for ch in chunks]) for k in METRIC_NAMES})
        for c in map(group_name, controllers)
    }


class StudyInputs(NamedTuple):
    """A study's config as the arguments of `rollout_batch` (see `load_study`)."""

    config: Config
    params: SimParams
    starts: jnp.ndarray  # (S, 3) the disturbed starts of `dubins-jax study`, orbit-centred
    keys: jnp.ndarray  # (S, 2) their per-step noise keys
    plan: Plan  # the nominal plan (the reference of open_loop and the trackers)
    reference: Reference
    n_steps: int  # H
    window: int
    noisy: bool  # whether the config has per-step noise
    noise_kind: str
    offset: np.ndarray  # (3,) float64 (c_x, c_y, 0): world coordinates = starts + offset
    controllers: dict  # results group → what `rollout_batch` takes for it: a built-in's name, or
    #                    the imported `Controller`, named, with the config's gains


def load_study(path, *, overrides=(), samples: int | None = None) -> StudyInputs:
    """Read a study's TOML config into the inputs of `rollout_batch`: the same parameters,
    starts, noise keys and plan as `dubins-jax study` uses.

    Args:
        path: a TOML config (a sweep's `[grid]` is refused: take a cell's config instead).
        overrides: `--set` texts, e.g. ["samples=1000", "vehicle.turn_radius=1.5"].
        samples: S ≥ 1, the first S samples of the study (default: the config's `samples`).

    Returns:
        `StudyInputs`; starts (S, 3), keys (S, 2).  Like the study, everything is in
        coordinates centred on the orbit (`params.orbit` is at the origin): add `offset` to a
        start or a state, in float64, for world coordinates.

    Example:
        >>> import pathlib, tempfile
        >>> path = pathlib.Path(tempfile.mkdtemp()) / "s.toml"
        >>> _ = path.write_text("samples = 16\\nhorizon = 20.0\\n")
        >>> s = load_study(path)
        >>> out = rollout_batch("mclf", s.params, s.starts, s.keys, s.reference, s.n_steps,
        ...                     window=s.window, noisy=s.noisy, noise_kind=s.noise_kind)
        >>> out.metrics.captured.shape
        (16,)

    Raises:
        ValueError: `samples` is not an integer ≥ 1; `ConfigError` for a bad config.
    """
    if samples is not None and (isinstance(samples, bool) or not isinstance(samples, (int, np.integer)) or samples < 1):
        raise ValueError(f"samples = {samples!r}: must be an integer ≥ 1 (or None: the config's samples)")
    cfg = load_toml(path, overrides=list(overrides))
    params = sim_params(cfg)
    keys = study_keys(cfg.seed)
    idx = np.arange(cfg.samples if samples is None else int(samples))
    starts = study_starts(cfg, keys.start, idx, nominal_starts(cfg), params)
    plan = nominal_plan(cfg)
    return StudyInputs(
        config=cfg,
        params=params,
        starts=starts,
        keys=sample_keys(keys.noise, idx),
        plan=plan,
        reference=plan.reference(),
        n_steps=cfg.n_steps,
        window=cfg.tracker.window,
        noisy=has_step_noise(params.disturbance),
        noise_kind=cfg.disturbance.kind,
        offset=orbit_offset(cfg),
        controllers={group_name(c): controller_of(cfg, c) for c in cfg.controllers},
    )


__all__ = [
    "Batch",
    "Chunk",
    "PlanCheck",
    "check_plan",
    "chunk_ranges",
    "iter_chunks",
    "nominal_plan",
    "planner_options",
    "reference_steps",
    "relative_gap",
    "run_batch",
    "run_samples",
    "sim_params",
    "StudyInputs",
    "load_study",
    "centred",
    "world",
    "orbit_offset",
]
