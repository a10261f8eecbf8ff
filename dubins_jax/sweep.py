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

Every cell file carries the SHA-256 of its contents (`cell_digest`: every dataset's bytes,
dtype and shape and every attribute, in name order) as its root attribute `sha256`.  A
resumed sweep checks each cell it finds and recomputes one that cannot be read (a
truncated file) or whose contents no longer match (a flipped byte); the assembly checks
every cell again just before copying it, so an unverified cell is never assembled.

Independent jobs (`sweep --cells I/N`, e.g. the tasks of a SLURM array) share one work
folder: job I computes the cells k with k mod N = I and does not assemble; a plain sweep
then assembles (computing any cell still missing).  Cell files appear by rename, each
cell is computed under its own lock (`cell-NNNNN.lock`), and the jobs share the
output's lock (`results.output_lock(shared=True)`), so they never refuse each other,
while a plain sweep on the same output refuses until they are done.
"""

from __future__ import annotations

import contextlib
import fcntl
import hashlib
import itertools
import json
import os
import shutil
import tomllib
from pathlib import Path
from typing import Any, NamedTuple

import h5py
import numpy as np

from .config import Config, ConfigError, from_dict, known_keys
from .results import atomic_h5, io_reason, partial_path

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
    cur: list[str]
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
    keys = known_keys()
    parts = key.split(".")
    if parts[0] == "gains" and len(parts) == 3 and all(parts):
        return  # a user controller's gain: checked per cell, once its module is imported
    if key not in keys:
        near = sorted(k for k in keys if k.rpartition(".")[2] == key.rpartition(".")[2])
        hint = f" (did you mean {' or '.join(near)}?)" if near else ""
        raise ConfigError(
            f"{source} {key}: unknown key{hint}; grid keys are configuration keys such as "
            f"vehicle.turn_radius or tracker.lookahead"
        )


def _example(key: str) -> str:
    """Two values of `key`'s type, for an error message: its default, then another."""
    v: Any = Config()
    for part in key.split("."):
        v = v.get(part) if isinstance(v, dict) else getattr(v, part, None)
    if v is None:  # a user controller's gain: no default known here
        return "1.0, 2.0"
    if isinstance(v, bool):
        return "false, true"
    if isinstance(v, (int, float)):
        return f"{v!r}, {v * 2 if v else 1!r}"
    if isinstance(v, str):
        return f'"{v}", ...'
    return f"{list(v)}, ..."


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


_GRID_FORMS = (
    "write a grid key as a section table, [grid.tracker] then lookahead = [0, 5], "
    'or as a quoted key under [grid], "tracker.lookahead" = [0, 5]'
)


def flatten_grid(file_grid: dict) -> dict:
    """A config file's `[grid]` table as {dotted key: values}, in the file's order.

    TOML gives the same nested table for `[grid.tracker]` then `lookahead = [0, 5]`, and for
    `tracker.lookahead = [0, 5]` under `[grid]`; the quoted `"tracker.lookahead" = [0, 5]` is
    one key.  All three are accepted (sections nest as deep as the configuration's); one key
    written twice, in two forms, is an error.
    """
    keys = known_keys()
    sections = {k.rsplit(".", i)[0] for k in keys for i in range(1, k.count(".") + 1)}
    flat = {}

    def walk(prefix, table):
        for key, value in table.items():
            name = f"{prefix}.{key}" if prefix else key
            if isinstance(value, dict):
                user_gains = name == "gains" or (name.startswith("gains.") and name.count(".") == 1)
                if name not in sections and not user_gains:
                    raise ConfigError(
                        f"[grid.{name}]: {name!r} is not a configuration section (sections: "
                        f"{', '.join(sorted(s for s in sections if '.' not in s))}); "
                        f"{_GRID_FORMS}"
                    )
                walk(name, value)
            elif name in flat:
                raise ConfigError(f"[grid] {name}: given twice (once quoted, once as a table); keep one")
            else:
                flat[name] = value

    walk("", file_grid or {})
    return flat


def make_grid(file_grid: dict, args) -> Grid:
    """The grid of a sweep: the config file's [grid] table (nested or quoted keys, see
    `flatten_grid`), then --grid flags (which win)."""
    entries = {}
    for key, values in flatten_grid(file_grid).items():
        _check_key(key, "[grid]")
        if not isinstance(values, list) or not values:
            raise ConfigError(
                f"[grid] {key} = {values!r}: must be a non-empty list of values, e.g. {key} = [{_example(key)}]"
            )
        entries[key] = tuple(values)
    for text in args:
        key, values = parse_grid_arg(text)
        entries[key] = values
    if not entries:
        raise ConfigError("--grid: a sweep needs at least one grid key (--grid KEY=V1,V2 or a [grid] table)")
    return Grid(keys=tuple(entries), values=tuple(entries.values()))


def cell_config(base: Config, cell: dict) -> Config:
    """The validated config of one cell."""
    nested: dict[str, Any] = {}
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

CHECKSUM_ATTR = "sha256"

MAX_JOBS = 100_000


def parse_cells(text: str):
    """`I/N` of `sweep --cells` → (I, N), with N ≥ 1 and 0 ≤ I < N; ValueError (one line) else."""
    job_text, sep, jobs_text = text.partition("/")
    if not sep or not _is_int(job_text) or not _is_int(jobs_text):
        raise ValueError(
            f"--cells = {text!r}: expected I/N, this job's number I of N jobs, e.g. 0/3 (cell k goes to job k mod N)"
        )
    job, jobs = int(job_text), int(jobs_text)
    if not 1 <= jobs <= MAX_JOBS:
        raise ValueError(f"--cells = {text!r}: the job count N must be in [1, {MAX_JOBS}]")
    if not 0 <= job < jobs:
        raise ValueError(f"--cells = {text!r}: the job number I must be in [0, N - 1] = [0, {jobs - 1}]")
    return job, jobs


def _is_int(text: str) -> bool:
    t = text.strip()
    return t[1:].isdigit() if t[:1] in "+-" and t[:1] else t.isdigit()


def share(n_cells: int, job: int, jobs: int) -> list:
    """The cells of job `job` of `jobs`: every k in [0, n_cells) with k mod jobs = job."""
    return list(range(job, n_cells, jobs))


def _attr_bytes(value) -> bytes:
    if isinstance(value, str):
        return value.encode()
    arr = np.asarray(value)
    if arr.dtype.hasobject:  # references, variable-length strings: their values, not pointers
        return repr(arr.tolist()).encode()
    return arr.dtype.str.encode() + repr(arr.shape).encode() + np.ascontiguousarray(arr).tobytes()


def cell_digest(fh: h5py.File) -> str:
    """SHA-256 (hex) of an open cell file's contents, but for its own `sha256` attribute.

    Every group and dataset in name order: its path, its attributes (name and value), and
    for a dataset its dtype, shape and bytes.  A file whose data or summaries changed after
    it was written no longer matches the digest stored in it.
    """
    h = hashlib.sha256()

    def attrs(obj):
        for name in sorted(obj.attrs):
            if obj.name == "/" and name == CHECKSUM_ATTR:
                continue
            h.update(b"\0attr\0" + name.encode() + b"\0" + _attr_bytes(obj.attrs[name]))

    def visit(group):
        attrs(group)
        for name in sorted(group):
            item = group[name]
            h.update(b"\0item\0" + item.name.encode())
            if isinstance(item, h5py.Group):
                visit(item)
            else:
                data = np.ascontiguousarray(item[()])
                h.update(data.dtype.str.encode() + repr(data.shape).encode())
                h.update(repr(data.tolist()).encode() if data.dtype.hasobject else data.tobytes())
                attrs(item)

    visit(fh)
    return h.hexdigest()


class WorkDir(NamedTuple):
    path: Path

    @classmethod
    def for_output(cls, out: Path) -> WorkDir:
        return cls(out.with_name(f".{out.name}.cells"))

    def identity(self):
        f = self.path / "sweep.json"
        return f.read_text() if f.exists() else None

    def start(self, identity: str) -> str:
        """Create the folder and record the sweep unless one is recorded already; returns
        the recorded identity (the caller refuses another's).  Concurrent jobs start the same
        folder: the record is created once, by a hard link from a name of this process's own,
        so of two different sweeps started at once exactly one is recorded."""

        self.path.mkdir(exist_ok=True)
        target = self.path / "sweep.json"
        if not target.exists():
            tmp = partial_path(target)
            tmp.write_text(identity)
            try:
                os.link(tmp, target)
            except FileExistsError:
                pass
            except OSError:  # a file system without hard links
                tmp.replace(target)
            finally:
                with contextlib.suppress(FileNotFoundError):
                    tmp.unlink()
        return target.read_text()

    def cell_path(self, i: int) -> Path:
        return self.path / f"cell-{i:05d}.h5"

    def done(self, n_cells: int):
        """The cells whose file is present (not necessarily verified, see `check`)."""
        return [i for i in range(n_cells) if self.cell_path(i).exists()]

    @contextlib.contextmanager
    def cell_lock(self, i: int):
        """Hold cell i's lock (blocking): one process at a time checks, removes or writes it.
        The lock files stay until the folder is removed (removing one would race)."""
        fd = os.open(self.path / f"cell-{i:05d}.lock", os.O_RDWR | os.O_CREAT, 0o644)
        try:
            fcntl.flock(fd, fcntl.LOCK_EX)
            yield
        finally:
            os.close(fd)

    @contextlib.contextmanager
    def write_cell(self, i: int):
        """Write cell i through `results.atomic_h5`, its digest stored before it is closed."""

        with atomic_h5(self.cell_path(i)) as fh:
            yield fh
            fh.attrs[CHECKSUM_ATTR] = cell_digest(fh)

    def check(self, i: int, config_json: str | None = None):
        """None if cell i's file is present, matches its stored digest and (given the cell's
        `Config.to_json()`) was made from that config, else why not.  The digest shows that
        a file is unchanged, the config that it is this cell's and not a copy of another's."""

        path = self.cell_path(i)
        if not path.exists():
            return "is missing"
        try:
            with h5py.File(path, "r") as fh:
                stored = fh.attrs.get(CHECKSUM_ATTR)
                if stored is None:
                    return "has no checksum (written by an older dubins-jax, or damaged)"
                actual = cell_digest(fh)
                made_from = fh.attrs.get("config")
        except (OSError, RuntimeError, KeyError, ValueError, TypeError) as err:
            return f"cannot be read ({io_reason(err)})"
        if actual != stored:
            return "does not match its checksum (its contents changed after it was written)"
        if config_json is not None and made_from != config_json:
            return "holds the results of another grid point (the config stored in it is not this cell's)"
        return None

    def discard(self, i: int):
        with contextlib.suppress(FileNotFoundError):
            self.cell_path(i).unlink()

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
