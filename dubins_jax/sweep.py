"""Sweeps: the Cartesian product of grid values, run cell by cell, resumable.

A grid is an ordered list of (key, values), with keys such as `vehicle.turn_radius` or
`tracker.lookahead` (any configuration key works).  Cell i is the i-th combination in
row-major order (the last key varies fastest).

Crash safety and resume: each finished cell is written as its own small file
`cell-NNNNN.h5` in a hidden work folder next to the output (`.NAME.cells/`), through a
temporary name and a rename, so a cell file is complete or absent.  The final file is
assembled from the cell files only when every cell is done, again through a temporary
name, and the work folder is then removed.  Killing a sweep (even with kill -9) and
running the same command again therefore carries on with the unfinished cells, and
the final file is the same as that of an uninterrupted run.
"""
from __future__ import annotations

import itertools
import json
import shutil
import tomllib
from pathlib import Path
from typing import NamedTuple

import h5py
import numpy as np

from .config import Config, ConfigError, from_dict, known_keys

MAIN_AXES = ("vehicle.turn_radius", "tracker.lookahead")


class Grid(NamedTuple):
    """Ordered grid: keys (K,) and the values of each key."""

    keys: tuple
    values: tuple  # tuple of tuples

    def cells(self):
        """All combinations, row-major: a list of {key: value}."""
        return [dict(zip(self.keys, combo)) for combo in itertools.product(*self.values)]

    def to_json(self) -> str:
        return json.dumps({"keys": list(self.keys), "values": [list(v) for v in self.values]})


def _split_top_level(text: str):
    """Split on commas that are not inside brackets or quotes."""
    parts, depth, quote, cur = [], 0, None, []
    for ch in text:
        if quote:
            cur.append(ch)
            if ch == quote:
                quote = None
            continue
        if ch in "\"'":
            quote = ch
        elif ch in "[{":
            depth += 1
        elif ch in "]}":
            depth -= 1
        elif ch == "," and depth == 0:
            parts.append("".join(cur))
            cur = []
            continue
        cur.append(ch)
    parts.append("".join(cur))
    return [p.strip() for p in parts]


def _toml_value(raw: str):
    try:
        return tomllib.loads(f"v = {raw}")["v"]
    except tomllib.TOMLDecodeError:
        return raw  # a bare word such as paper is read as a string


def _check_key(key: str, source: str):
    if key not in known_keys():
        raise ConfigError(f"{source} {key}: unknown key; grid keys are configuration keys such as "
                          f"vehicle.turn_radius or tracker.lookahead")


def parse_grid_arg(text: str):
    """`KEY=V1,V2,...` → (key, values); each value read as a TOML value."""
    if "=" not in text:
        raise ConfigError(f"--grid {text!r}: expected KEY=V1,V2,..., e.g. vehicle.turn_radius=0.5,1,2")
    key, raw = text.split("=", 1)
    key = key.strip()
    _check_key(key, "--grid")
    values = [_toml_value(v) for v in _split_top_level(raw)]
    if not raw.strip() or any(v == "" for v in values):
        raise ConfigError(f"--grid {key} = {raw!r}: needs one or more comma-separated values")
    return key, tuple(values)


def make_grid(file_grid: dict, args) -> Grid:
    """The grid of a sweep: the config file's [grid] table, then --grid flags (which win)."""
    entries = {}
    for key, values in (file_grid or {}).items():
        _check_key(key, "[grid]")
        if not isinstance(values, list) or not values:
            raise ConfigError(f"[grid] {key} = {values!r}: must be a non-empty list of values")
        entries[key] = tuple(values)
    for text in args:
        key, values = parse_grid_arg(text)
        entries[key] = values
    if not entries:
        raise ConfigError("--grid: a sweep needs at least one grid key (--grid KEY=V1,V2 or a [grid] table)")
    return Grid(keys=tuple(entries), values=tuple(entries.values()))


def cell_config(base: Config, cell: dict) -> Config:
    """The validated config of one cell."""
    nested = {}
    for key, value in cell.items():
        if "." in key:
            section, sub = key.split(".", 1)
            nested.setdefault(section, {})[sub] = value
        else:
            nested[key] = value
    return from_dict(nested, base=base)


def cell_configs(base: Config, grid: Grid):
    """Every cell's config, validated before any work starts."""
    out = []
    for cell in grid.cells():
        try:
            out.append(cell_config(base, cell))
        except ConfigError as err:
            where = ", ".join(f"{k}={v!r}" for k, v in cell.items())
            raise ConfigError(f"grid cell ({where}): {err}") from None
    return out


def sweep_identity(base: Config, grid: Grid) -> str:
    """What makes two sweeps the same sweep (stored in the output and the work folder)."""
    return json.dumps({"config": base.to_dict(), "grid": json.loads(grid.to_json())}, sort_keys=True)


# ---------------------------------------------------------------- work folder

class WorkDir(NamedTuple):
    path: Path

    @classmethod
    def for_output(cls, out: Path) -> "WorkDir":
        return cls(out.with_name(f".{out.name}.cells"))

    def identity(self):
        f = self.path / "sweep.json"
        return f.read_text() if f.exists() else None

    def start(self, identity: str):
        self.path.mkdir(exist_ok=True)
        tmp = self.path / "sweep.json.tmp"
        tmp.write_text(identity)
        tmp.replace(self.path / "sweep.json")

    def cell_path(self, i: int) -> Path:
        return self.path / f"cell-{i:05d}.h5"

    def done(self, n_cells: int):
        return [i for i in range(n_cells) if self.cell_path(i).exists()]

    def remove(self):
        shutil.rmtree(self.path, ignore_errors=True)


# ---------------------------------------------------------------- summary table

def summary_table(grid: Grid, cell_summaries: list) -> np.ndarray:
    """One row per (cell, controller): cell, controller, grid keys, summary statistics.

    Args:
        cell_summaries: for each cell, controller → summary dict.

    Returns:
        a structured array (an HDF5 compound dataset; `pandas.DataFrame(arr)` reads it).
    """
    stats = sorted({k for s in cell_summaries for c in s.values() for k in c})
    cols = [("cell", "i4"), ("controller", "S32")]
    for key, values in zip(grid.keys, grid.values):
        numeric = all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in values)
        cols.append((key, "f8" if numeric else "S64"))
    cols += [(s, "f8") for s in stats]
    rows = []
    for i, (cell, summ) in enumerate(zip(grid.cells(), cell_summaries)):
        for c, s in summ.items():
            vals = [cell[k] if dict(cols)[k] == "f8" else str(cell[k]).encode() for k in grid.keys]
            rows.append(tuple([i, c.encode(), *vals, *[s.get(k, np.nan) for k in stats]]))
    return np.array(rows, dtype=cols)


def read_cell_summaries(path: Path, controllers) -> dict:
    with h5py.File(path, "r") as fh:
        return {c: dict(fh[c].attrs) for c in controllers}
