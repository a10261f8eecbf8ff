"""Basin-of-capture maps: every start of a grid, every controller, against the exact bound.

Notation: a grid of starts (θ_k, y_j, x_i) relative to the orbit's centre, shape
(n_θ, n_y, n_x) = G points, flattened in that (C) order: point g = (k·n_y + j)·n_x + i.  Each
point is flown R = `repeats` times under the config's disturbances (field disturbances,
noise, mismatch; the start offsets are replaced by the grid), repeat r of point g being
sample n = g·R + r with the noise key fold_in(noise, n), so that no result depends on the
chunking.  Per point and controller the maps are

    captured      the fraction of the repeats captured (in the δ-band from some time to the horizon)
    reached       the fraction that reached the δ-band within the horizon
    t_reach       the median t_reach over the repeats that reached (NaN if none)
    t_capture     the median t_capture over the captured repeats (NaN if none)
    control_cost  the median ∫u² dt up to t_reach (the whole horizon for a repeat that never reached)
    time_ratio    t_reach / T* (NaN where T* = 0 or t_reach is NaN)

and T*(point), the exact minimum time to join C tangentially (`planning.exact_join`, float64,
nominal vehicle).  t_reach counts the entry into the δ-band while T* is the tangent join of C
itself, so a ratio below 1 is possible (a start inside the band has t_reach = 0).

The controllers that follow a plan (`Controller.uses_reference`: open_loop, the trackers)
get a plan from every grid point, planned in batches by `planning.plan_starts` with the
config's `planner.method` (for `exact`, from the same float64 solution as T*).  Memory holds
one chunk of points (and its plans), never a starts × steps array.

`basin(controllers, params, grid, ...)` is the notebook form; the command line streams
`basin_chunks` into a results file, chunk by chunk and resumably (`cli.basin`).
"""

from __future__ import annotations

import math
import warnings
from collections.abc import Iterator
from functools import partial
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from .closed_loop import SimParams, as_params, dummy_reference, noise_flag, rollout, rollout_batch, with_gains
from .config import BasinConfig, Config, group_name
from .controllers import resolve
from .disturbances import has_step_noise, sample_keys, study_keys
from .dynamics import Vehicle
from .frames import Orbit
from .planning import PlannerOptions, exact_join, plan_starts
from .reference import DEFAULT_WINDOW, Reference
from .results import BASIN_GRID_KEY
from .study import Chunk, controller_of, planner_options, reference_steps, sim_params, world

#: the maps of each controller, in the order they are stored
MAP_NAMES = ("captured", "reached", "t_reach", "t_capture", "control_cost", "time_ratio")
#: the key, in a chunk's `metrics`, of the per-point values no controller owns (T*)
GRID_KEY = BASIN_GRID_KEY
#: grid points per chunk with no plan-following controller (times the repeats: rollouts)
DEFAULT_POINTS = 16384
#: ... and with one (each point carries its plan of M poses)
DEFAULT_TRACKED_POINTS = 2048


class Grid(NamedTuple):
    """The grid's axes (float64, relative to the orbit's centre): x (n_x,), y (n_y,) in m,
    theta (n_θ,) in rad."""

    x: np.ndarray
    y: np.ndarray
    theta: np.ndarray

    @property
    def shape(self) -> tuple:
        """(n_θ, n_y, n_x), the shape of every map."""
        return (len(self.theta), len(self.y), len(self.x))

    @property
    def size(self) -> int:
        return math.prod(self.shape)

    def points(self, lo: int, n: int) -> np.ndarray:
        """Points [lo, lo + n) of the flattened grid as starts (n, 3) (x, y, θ), float64."""
        k, j, i = np.unravel_index(np.arange(lo, lo + n), self.shape)
        return np.stack([self.x[i], self.y[j], self.theta[k]], axis=1)

    @classmethod
    def of(cls, config: BasinConfig) -> Grid:
        return cls(config.axis("x"), config.axis("y"), config.axis("theta"))


def uses_plan(controller) -> bool:
    """Whether a controller (a built-in's name or a `Controller`) follows a plan."""
    return bool(resolve(controller).uses_reference)


def default_points(controllers, repeats: int) -> int:
    """Grid points per chunk: `DEFAULT_POINTS` / repeats (at least 1), at most
    `DEFAULT_TRACKED_POINTS` when a controller follows a plan."""
    n = max(1, DEFAULT_POINTS // max(1, int(repeats)))
    return min(n, DEFAULT_TRACKED_POINTS) if any(uses_plan(c) for c in controllers) else n


def point_ranges(n_points: int, chunk: int) -> list:
    """The chunks as (first point, number of points) pairs."""
    return [(lo, min(chunk, n_points - lo)) for lo in range(0, n_points, chunk)]


def exact_times(starts, vehicle: Vehicle, radius: float):
    """The float64 `ExactSolution` of orbit-centred starts (n, 3) against C of radius R (NumPy
    only)."""
    return exact_join(np.asarray(starts, np.float64), vehicle, Orbit((0.0, 0.0), float(radius)))


def reduce_repeats(metrics: dict, repeats: int) -> dict:
    """Per-sample metrics (G·R,) → per-point maps (G,) (`MAP_NAMES` but time_ratio)."""
    r = int(repeats)
    m = {k: np.asarray(metrics[k]).reshape(-1, r) for k in ("captured", "reached", "t_reach", "t_capture")}
    cost = np.asarray(metrics["control_cost"], np.float64).reshape(-1, r)
    with warnings.catch_warnings():
        warnings.filterwarnings("ignore", category=RuntimeWarning)  # an all-NaN row: NaN, as meant
        return {
            "captured": m["captured"].mean(1, dtype=np.float64).astype(np.float32),
            "reached": m["reached"].mean(1, dtype=np.float64).astype(np.float32),
            "t_reach": np.nanmedian(m["t_reach"].astype(np.float64), 1).astype(np.float32),
            "t_capture": np.nanmedian(m["t_capture"].astype(np.float64), 1).astype(np.float32),
            "control_cost": np.median(cost, 1).astype(np.float32),
        }


def time_ratio(t_reach, t_star) -> np.ndarray:
    """t_reach / T*, NaN where T* is 0 or not finite, or t_reach is NaN (float32)."""
    t_reach, t_star = np.asarray(t_reach, np.float64), np.asarray(t_star, np.float64)
    ok = np.isfinite(t_star) & (t_star > 0)
    with np.errstate(invalid="ignore", divide="ignore"):
        return np.where(ok, t_reach / np.where(ok, t_star, 1.0), np.nan).astype(np.float32)


@partial(jax.jit, static_argnames=("ctrl", "n_steps", "window", "feats", "noise_kind"))
def _planned_rollouts(ctrl, params, x0s, keys, states, controls, *, n_steps, window, feats, noise_kind):
    """Metrics (G, R) of R repeats from each of G starts (G, 3), each start with its own plan
    (states (G, M, 3), controls (G, M)); the controller's `prepare` once per plan."""

    def per_point(x0, ks, st, us):
        ref = Reference(states=st, controls=us)
        data = ctrl.prepare(params.gains[ctrl.name], ref, params.vehicle, params.dt) if ctrl.prepare else None
        one = lambda k: (
            rollout(
                ctrl, params, x0, k, ref, n_steps, window=window, noisy=feats, noise_kind=noise_kind, data=data
            ).metrics
        )
        return jax.vmap(one)(ks)

    return jax.vmap(per_point)(x0s, keys, states, controls)


class _Setting(NamedTuple):
    """What every chunk of one basin shares."""

    controllers: dict  # results group → a built-in's name or a `Controller`
    params: SimParams  # orbit at the origin
    repeats: int
    n_steps: int
    window: int
    noise_kind: str
    noise_key: jnp.ndarray
    planner: PlannerOptions
    plan_steps: int
    t_star: bool


def _nominal(s: _Setting) -> tuple[Vehicle, float]:
    """The nominal vehicle (speed, turn radius) and R, as Python floats: what T* is solved for."""
    return Vehicle(float(s.params.vehicle.speed), float(s.params.vehicle.turn_radius)), float(s.params.orbit.radius)


def _evaluate(s: _Setting, grid: Grid, lo: int, n: int) -> tuple[np.ndarray, dict]:
    """(starts (n, 3) orbit-centred float64, metrics {group: maps (n,)} plus {GRID_KEY: {t_star}})
    of grid points [lo, lo + n).  The exact solver (NumPy, about 2 ms of CPU a start) is most of the time
    when T* is on; a run on 2 busy cores was measured slower with it in threads, so it is not."""
    starts = grid.points(lo, n)
    vehicle, radius = _nominal(s)
    sol = exact_times(starts, vehicle, radius) if s.t_star else None
    t_star = sol.time if sol is not None else np.full(n, np.nan)
    r = s.repeats
    idx = np.arange(lo * r, (lo + n) * r)
    keys = sample_keys(s.noise_key, idx)
    dtype = jnp.result_type(jax.tree_util.tree_leaves(s.params.vehicle)[0])
    x0s = jnp.asarray(starts, dtype)
    noisy = has_step_noise(s.params.disturbance)
    plans = None
    out: dict = {}
    for group, spec in s.controllers.items():
        if uses_plan(spec):
            if plans is None:
                plans = plan_starts(
                    starts,
                    vehicle,
                    Orbit((0.0, 0.0), radius),
                    float(s.params.dt),
                    s.plan_steps,
                    options=s.planner,
                    exact=sol if s.planner.method == "exact" else None,
                )
            ctrl, params = with_gains(spec, s.params)
            m = _planned_rollouts(
                ctrl._replace(gains=()),
                params,
                x0s,
                jnp.reshape(keys, (n, r, -1)),
                jnp.asarray(plans.states, dtype),
                jnp.asarray(np.concatenate([plans.controls, plans.controls[:, -1:]], 1), dtype),  # as `Plan.reference`
                n_steps=s.n_steps,
                window=s.window,
                feats=noise_flag(params.disturbance, noisy),
                noise_kind=s.noise_kind,
            )
            metrics = {k: np.asarray(v).reshape(-1) for k, v in m._asdict().items()}
        else:
            m = rollout_batch(
                spec,
                s.params,
                jnp.repeat(x0s, r, axis=0),
                keys,
                dummy_reference(dtype=dtype),
                s.n_steps,
                window=s.window,
                noisy=noisy,
                noise_kind=s.noise_kind,
            ).metrics
            metrics = {k: np.asarray(v) for k, v in m._asdict().items()}
        maps = reduce_repeats(metrics, r)
        maps["time_ratio"] = time_ratio(maps["t_reach"], t_star)
        out[group] = maps
    out[GRID_KEY] = {"t_star": np.asarray(t_star, np.float64)}
    return starts, out


def _setting_of(cfg: Config, basin_cfg: BasinConfig, controllers=None, dtype=jnp.float32) -> _Setting:
    specs = tuple(controllers or cfg.controllers)
    return _Setting(
        controllers={group_name(c): controller_of(cfg, c) for c in specs},
        params=sim_params(cfg, dtype),
        repeats=int(basin_cfg.repeats),
        n_steps=cfg.n_steps,
        window=cfg.tracker.window,
        noise_kind=cfg.disturbance.kind,
        noise_key=study_keys(cfg.seed).noise,
        planner=planner_options(cfg),
        plan_steps=reference_steps(cfg),
        t_star=bool(basin_cfg.t_star),
    )


def basin_chunks(
    cfg: Config,
    basin_cfg: BasinConfig,
    *,
    controllers=None,
    chunk: int | None = None,
    skip=(),
    dtype=jnp.float32,
) -> Iterator[Chunk]:
    """Yield a config's basin maps chunk by chunk, as `study.Chunk`s of grid points.

    Each chunk's `x0` is its points (n, 3) in world coordinates, `metrics` maps each results
    group to its maps (n,) (`MAP_NAMES`) and `GRID_KEY` to {"t_star": (n,)}.

    Args:
        chunk: grid points per chunk (default `default_points`); a speed and memory knob only.
        skip: the first points of chunks not to compute (a resumed run has them).
    """
    s = _setting_of(cfg, basin_cfg, controllers, dtype)
    grid = Grid.of(basin_cfg)
    size = chunk or default_points(s.controllers.values(), s.repeats)
    skip = frozenset(skip)
    for lo, n in point_ranges(grid.size, size):
        if lo in skip:
            continue
        starts, metrics = _evaluate(s, grid, lo, n)
        yield Chunk(start=lo, n=n, x0=world(cfg, starts), metrics=metrics, states={}, controls={})


def summarize_maps(maps: dict, t_star) -> dict:
    """The summary of one controller's maps over the whole grid.

    Returns:
        captured: the mean captured fraction over the grid points (the share of the grid
            captured, weighted by its capture probability); reached: the same for reaching
            the δ-band within the horizon; within_10pct: the share of the points with T* > 0
            that are captured (in most repeats) with t_reach ≤ 1.1 T*; median_time_ratio: the
            median t_reach / T* over the captured points (NaN if none).
    """
    captured = np.asarray(maps["captured"], np.float64)
    ratio = np.asarray(maps["time_ratio"], np.float64)
    t_star = np.asarray(t_star, np.float64)
    has_t = np.isfinite(t_star) & (t_star > 0)
    majority = captured >= 0.5
    fast = majority & has_t & (ratio <= 1.1)
    sel = ratio[majority & np.isfinite(ratio)]
    return {
        "captured": float(captured.mean()),
        "reached": float(np.asarray(maps["reached"], np.float64).mean()),
        "within_10pct": float(fast.sum() / has_t.sum()) if has_t.any() else math.nan,
        "median_time_ratio": float(np.median(sel)) if sel.size else math.nan,
    }


class BasinMaps(NamedTuple):
    """The result of `basin`.

    Attributes:
        grid: the `Grid` (axes relative to the orbit's centre).
        t_star: (n_θ, n_y, n_x) float64 exact minimum time T* (NaN if not computed).
        maps: results group → {name: (n_θ, n_y, n_x)} for each of `MAP_NAMES`.
        summary: results group → `summarize_maps`.
        repeats: R.
    """

    grid: Grid
    t_star: np.ndarray
    maps: dict
    summary: dict
    repeats: int


def basin(
    controllers,
    params: SimParams,
    grid,
    *,
    repeats: int = 1,
    n_steps: int = 1200,
    key=None,
    window: int = DEFAULT_WINDOW,
    noise_kind: str = "gaussian",
    planner: PlannerOptions = PlannerOptions(method="exact"),
    plan_steps: int | None = None,
    chunk: int | None = None,
    t_star: bool = True,
    dtype=jnp.float32,
    progress=None,
) -> BasinMaps:
    """Fly every controller from every start of a grid; the arrays of `dubins-jax basin`.

    Args:
        controllers: built-in names and `Controller`s (a user's own included).
        params: `SimParams` (`study.sim_params` of a config, or your own); the grid is relative
            to `params.orbit.center`, and the rollouts run centred on it.
        grid: a `Grid`, or a `config.BasinConfig` (whose `repeats` and `t_star` then apply).
        repeats: R disturbed repeats per point (the noise and mismatch of `params.disturbance`;
            its start offsets are not used).
        n_steps: the horizon H in steps of `params.dt`.
        key: the root noise key (default PRNGKey(0)); repeat r of point g gets fold_in(key, g·R + r).
        planner: how the plan-following controllers' plans are made (default the exact solution).
        plan_steps: the plans' grid length (default H + 6·window + 2, covering the trackers'
            lookahead and search).
        chunk: grid points per batch (speed and memory only).
        t_star: compute T* (float64, about 2 ms a point on one core); without it T* and
            time_ratio are NaN.
        dtype: the rollouts' float dtype (T* is float64 whatever it is).
        progress: called with the number of points of each chunk.

    Returns:
        `BasinMaps` of (n_θ, n_y, n_x) arrays.

    Example:
        >>> g = Grid(np.array([-8.0, 8.0]), np.array([0.0]), np.array([0.0]))
        >>> out = basin(["clf"], SimParams(), g, n_steps=600)
        >>> out.maps["clf"]["captured"].shape
        (1, 1, 2)
    """
    if isinstance(grid, BasinConfig):
        repeats, t_star, grid = int(grid.repeats), bool(grid.t_star), Grid.of(grid)
    specs = {}
    for c in controllers:
        name = c if isinstance(c, str) else (c.name or c.act.__name__)
        specs[name] = c
    params = as_params(params._replace(orbit=Orbit((0.0, 0.0), params.orbit.radius)), dtype)
    s = _Setting(
        controllers=specs,
        params=params,
        repeats=int(repeats),
        n_steps=int(n_steps),
        window=int(window),
        noise_kind=noise_kind,
        noise_key=jax.random.PRNGKey(0) if key is None else key,
        planner=planner,
        plan_steps=int(plan_steps or n_steps + 6 * window + 2),
        t_star=bool(t_star),
    )
    size = chunk or default_points(specs.values(), s.repeats)
    flat: dict = {g: {k: [] for k in MAP_NAMES} for g in specs}
    t_all = []
    for lo, n in point_ranges(grid.size, size):
        _, metrics = _evaluate(s, grid, lo, n)
        t_all.append(metrics[GRID_KEY]["t_star"])
        for g in specs:
            for k in MAP_NAMES:
                flat[g][k].append(metrics[g][k])
        if progress:
            progress(n)
    t_map = np.concatenate(t_all).reshape(grid.shape)
    maps = {g: {k: np.concatenate(v).reshape(grid.shape) for k, v in d.items()} for g, d in flat.items()}
    return BasinMaps(grid, t_map, maps, {g: summarize_maps(m, t_map) for g, m in maps.items()}, int(repeats))


__all__ = [
    "BasinMaps",
    "GRID_KEY",
    "Grid",
    "MAP_NAMES",
    "basin",
    "basin_chunks",
    "default_points",
    "exact_times",
    "point_ranges",
    "reduce_repeats",
    "summarize_maps",
    "time_ratio",
    "uses_plan",
]
