"""The `[basin]` table of a `dubins-jax basin` config: the grid of starts and its repeats.

    [basin]
    x = [-30.0, 30.0, 100]       # lo, hi, n: n points from lo to hi inclusive (m, from the orbit's centre)
    y = [-30.0, 30.0, 100]
    theta = [-3.14159, 3.14159, 100]   # headings (rad)
    repeats = 1                  # disturbed repeats per grid start
    t_star = true                # also the exact minimum time T* of every start (float64)

Like `[grid]` of a sweep it sits beside the study keys (`load_toml` leaves it for this module),
and the rest of the file is the study's config: its disturbances apply, with the start offsets
replaced by the grid.  Every value is checked before any work (`ConfigError`, one line).
"""

from __future__ import annotations

import math
import os
from dataclasses import dataclass

import numpy as np

from ..errors import ConfigError
from .parse import from_dict, merge, overrides_dict, read_toml
from .rules import validate
from .schema import Config

#: starts (grid points × repeats) a basin runs without --force-size
MAX_STARTS = 10**8
AXES = ("x", "y", "theta")
_UNITS = {"x": "m", "y": "m", "theta": "rad"}


@dataclass(frozen=True)
class BasinConfig:
    """The grid of a basin map: each axis (lo, hi, n), relative to the orbit's centre."""

    x: tuple = (-20.0, 20.0, 41)
    y: tuple = (-20.0, 20.0, 41)
    theta: tuple = (-math.pi, math.pi * 3 / 4, 8)
    repeats: int = 1
    t_star: bool = True

    def axis(self, name: str) -> np.ndarray:
        """The n points of axis `name` (float64), lo to hi inclusive."""
        lo, hi, n = getattr(self, name)
        return np.linspace(lo, hi, int(n))

    @property
    def shape(self) -> tuple:
        """(n_theta, n_y, n_x): the shape of every map."""
        return (int(self.theta[2]), int(self.y[2]), int(self.x[2]))

    @property
    def n_points(self) -> int:
        return math.prod(self.shape)

    @property
    def n_starts(self) -> int:
        """Rollouts per controller: grid points × repeats."""
        return self.n_points * int(self.repeats)

    def to_dict(self) -> dict:
        return {k: list(getattr(self, k)) for k in AXES} | {"repeats": self.repeats, "t_star": self.t_star}


def _count(v, said: str) -> int:
    """v as an integer ≥ 1 (an integral float accepted), or `ConfigError` "<said> must be an integer ≥ 1"."""
    if isinstance(v, float) and v.is_integer():
        v = int(v)
    if isinstance(v, bool) or not isinstance(v, int) or v < 1:
        raise ConfigError(f"{said} must be an integer ≥ 1")
    return v


def _axis(name: str, v) -> tuple:
    field = f"basin.{name}"
    if not isinstance(v, (list, tuple)) or len(v) != 3:
        raise ConfigError(f"{field} = {v!r}: must be [lo, hi, n] (two numbers in {_UNITS[name]} and a count)")
    lo, hi, n = v
    for what, x in (("lo", lo), ("hi", hi)):
        if isinstance(x, bool) or not isinstance(x, (int, float)) or not math.isfinite(float(x)):
            raise ConfigError(f"{field} = {list(v)!r}: {what} = {x!r} must be a finite number ({_UNITS[name]})")
    n = _count(n, f"{field} = {list(v)!r}: n = {n!r}")
    if not float(lo) < float(hi):
        raise ConfigError(f"{field} = {list(v)!r}: lo = {lo!r} must be below hi = {hi!r}")
    return (float(lo), float(hi), n)


def basin_config(table, *, force_size: bool = False) -> BasinConfig:
    """A checked `BasinConfig` from the `[basin]` table (missing keys take the defaults).

    Raises:
        ConfigError: an unknown key, an axis that is not [lo, hi, n] with finite lo < hi and
            an integer n ≥ 1, repeats < 1, or more than `MAX_STARTS` starts without
            `force_size`.
    """
    if not isinstance(table, dict):
        raise ConfigError(f"basin = {table!r}: must be a table of x, y, theta, repeats, t_star")
    base = BasinConfig()
    known = (*AXES, "repeats", "t_star")
    out: dict = {}
    for k, v in table.items():
        if k not in known:
            raise ConfigError(f"basin.{k} = {v!r}: unknown key; basin has {', '.join(known)}")
        if k in AXES:
            out[k] = _axis(k, v)
        elif k == "repeats":
            out[k] = _count(v, f"basin.repeats = {v!r}:")
        else:
            if not isinstance(v, bool):
                raise ConfigError(f"basin.t_star = {v!r}: must be true or false")
            out[k] = v
    cfg = BasinConfig(**{**{k: getattr(base, k) for k in known}, **out})
    if cfg.n_starts > MAX_STARTS and not force_size:
        raise ConfigError(
            f"basin = {cfg.shape[2]} × {cfg.shape[1]} × {cfg.shape[0]} points × {cfg.repeats} repeats = "
            f"{cfg.n_starts:,} starts: more than {MAX_STARTS:,}; pass --force-size to run it"
        )
    return cfg


def load_basin(path, *, overrides=(), force_size: bool = False) -> tuple[Config, BasinConfig]:
    """(Config, BasinConfig) of a basin config file with its `--set` overrides applied
    (`basin.x=[...]` and the like go to the `[basin]` table), both validated."""
    data = read_toml(path)
    if "grid" in data:
        raise ConfigError(f"grid = {data['grid']!r}: a basin config has no sweep grid; its grid is [basin]")
    more = overrides_dict(list(overrides))
    table = data.pop("basin", {})
    if not isinstance(table, dict):
        raise ConfigError(f"basin = {table!r}: must be a table of x, y, theta, repeats, t_star")
    table = merge(table, more.pop("basin", {}))
    cfg = from_dict(merge(data, more), base=Config(folder=os.path.dirname(os.path.abspath(str(path)))), check=False)
    validate(cfg)
    return cfg, basin_config(table, force_size=force_size)


__all__ = ["AXES", "MAX_STARTS", "BasinConfig", "basin_config", "load_basin"]
