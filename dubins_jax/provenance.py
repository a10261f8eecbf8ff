"""What a results file says about itself: the run's provenance, and each dataset's
units, description and named dimensions.

Root attributes (`root_attributes`): the configuration and seed; the package's own version
and, only when the installed package is its own git checkout, that checkout's commit
(`git_commit`, "" otherwise: a copy inside some other repository must not record that
repository's commit) and whether it had uncommitted changes; the versions of Python, jax,
jaxlib, numpy, h5py and optax; the JAX backend, device kind and count, process count, PRNG
implementation; the command line and a UTC timestamp.

Datasets (`describe_group`): every dataset whose name the package writes gets `units` and
`long_name` attributes, and HDF5 dimension scales name its axes (`sample`, `alternate` or
`start` for the batch axis, `step` for the H+1 time indices of a trajectory, `interval` for
the H control intervals, `state` for (x, y, theta), `knot`, `iteration`), so netCDF readers
(h5netcdf, xarray) see named dimensions. A sweep also gets a `/grid` group: each summary
statistic as an array over (controller, grid key 1, grid key 2, ...) with the grid values as
coordinates (`describe_sweep`).
"""

from __future__ import annotations

import datetime
import importlib.metadata
import platform
import shlex
import subprocess
import sys
from pathlib import Path

import h5py
import jax
import numpy as np

from . import __version__

# Attributes that differ between two runs of the same computation; equality checks skip them.
RUN_ATTRS = (
    "command_line",
    "created_utc",
    "device_count",
    "device_kind",
    "backend",
    "process_count",
    "git_commit",
    "git_dirty",
)

_COMMAND_LINE = None


def record_command_line(argv) -> None:
    """Remember the command line (program name first) that `root_attributes` records."""
    global _COMMAND_LINE
    _COMMAND_LINE = [str(a) for a in argv]


def _git(folder: Path, *args) -> str | None:
    try:
        out = subprocess.run(["git", "-C", str(folder), *args], capture_output=True, text=True, timeout=5)
    except (OSError, subprocess.SubprocessError):
        return None
    return out.stdout.strip() if out.returncode == 0 else None


def checkout_of(package_dir) -> Path | None:
    """The git work tree whose own package is `package_dir`, or None.

    It is the package's checkout only if the tree's top holds this package's pyproject.toml
    and `package_dir` is its `dubins_jax/` folder; a copy of the package inside another
    repository (or outside any) has none.
    """
    package_dir = Path(package_dir).resolve()
    found = _git(package_dir, "rev-parse", "--show-toplevel")
    if not found:
        return None
    top = Path(found).resolve()
    try:
        pyproject = (top / "pyproject.toml").read_text()
    except OSError:
        return None
    if package_dir != top / "dubins_jax" or 'name = "dubins_jax"' not in pyproject:
        return None
    return top


def package_commit(package_dir=None) -> tuple:
    """(commit, dirty) of the package's own checkout; ("", False) when it is not one."""
    top = checkout_of(package_dir or Path(__file__).parent)
    if top is None:
        return "", False
    commit = _git(top, "rev-parse", "HEAD") or ""
    status = _git(top, "status", "--porcelain", "--untracked-files=no")
    return commit, bool(status)


def _version_of(dist: str) -> str:
    try:
        return importlib.metadata.version(dist)
    except importlib.metadata.PackageNotFoundError:
        return ""


def root_attributes(config_json: str, seed: int) -> dict:
    """Every root attribute of a results file (see the module docstring)."""

    commit, dirty = package_commit()
    argv = _COMMAND_LINE if _COMMAND_LINE is not None else sys.argv
    return {
        "config": config_json,
        "seed": int(seed),
        "version": __version__,
        "git_commit": commit,
        "git_dirty": dirty,
        "python_version": platform.python_version(),
        "jax_version": jax.__version__,
        "jaxlib_version": _version_of("jaxlib"),
        "numpy_version": np.__version__,
        "h5py_version": h5py.__version__,
        "optax_version": _version_of("optax"),
        "backend": jax.default_backend(),
        "device_kind": jax.devices()[0].device_kind,
        "device_count": int(jax.device_count()),
        "process_count": int(jax.process_count()),
        "prng_impl": str(jax.config.jax_default_prng_impl),  # type: ignore[attr-defined]  # a flag, set at run time
        "command_line": shlex.join(argv),
        "created_utc": datetime.datetime.now(datetime.UTC).strftime("%Y-%m-%dT%H:%M:%SZ"),
    }


# ---------------------------------------------------------------- datasets

POSE_UNITS = "m, m, rad"  # per component of the `state` axis (x, y, theta)

# name → (long_name, units, the names of its trailing axes); a leading batch axis, if the
# dataset has one more axis, is named by the group (sample, alternate or start).
DATASETS = {
    "x0": ("start pose (x, y, theta)", POSE_UNITS, ("state",)),
    "t_reach": ("first time with | |p - c| - R | <= delta (NaN: never)", "s", ()),
    "control_cost": (
        "integral of u^2 dt of the applied rate up to t_reach (over the whole horizon if never reached)",
        "rad2 s-1",
        (),
    ),
    "reached": ("t_reach is finite", "1", ()),
    "t_capture": ("time from which the state stays in the delta-band up to the horizon (NaN: not captured)", "s", ()),
    "captured": ("t_capture is finite", "1", ()),
    "final_error": ("| |p - c| - R | at the horizon", "m", ()),
    "lag": (
        "mean |x~| against the synchronous reference point over the last quarter of the horizon (NaN for clf)",
        "m",
        (),
    ),
    "finite": ("no state became inf or NaN", "1", ()),
    "states": ("pose (x, y, theta) at time index i, t = i dt", POSE_UNITS, ("step", "state")),
    "controls": ("yaw rate u held over [i dt, (i + 1) dt)", "rad s-1", ("interval",)),
    "knots_controls": ("yaw rate of each planner segment", "rad s-1", ("knot",)),
    "knots_durations": ("duration of each planner segment", "s", ("knot",)),
    "loss_history": ("planner loss at each optimiser iteration", "1", ("iteration",)),
    "grad_norm_history": ("norm of the planner loss gradient at each iteration", "1", ("iteration",)),
    "time_to_orbit": ("planned time to join C", "s", ()),
    "join_index": ("index of the first grid point on C", "1", ()),
    "final_loss": ("planner loss at the end", "1", ()),
    "iterations": ("optimiser iterations", "1", ()),
    "converged": ("the planner met its tolerances", "1", ()),
    "word": ("Dubins word of the plan", "", ()),
    "exact_time": ("exact minimum time to join C", "s", ()),
    "gap": ("(time_to_orbit - exact_time) / exact_time", "1", ()),
}

SCALES = {
    "sample": "disturbed sample n (its keys are fold_in(key, n))",
    "alternate": "alternate start",
    "start": "start (row of the starts file)",
    "state": "pose component",
    "step": "time index i, t = i dt",
    "interval": "control interval i, [i dt, (i + 1) dt)",
    "knot": "planner segment",
    "iteration": "optimiser iteration",
}


def _lead_axis(group: h5py.Group) -> str:
    if group.name.startswith("/alternates/") or "/alternates/" in group.name:
        return "alternate"
    if group.name.rsplit("/", 1)[-1] == "plan":
        return "start"
    return "sample"


def _scale(group: h5py.Group, name: str, n: int):
    """The dimension scale `name` of length n in `group` (made if missing), or None when
    the name is taken by something else."""
    if name in group:
        ds = group[name]
        ok = isinstance(ds, h5py.Dataset) and ds.shape == (n,)
        if ok and not ds.is_scale:
            ds.make_scale(name)
        return ds if ok else None
    if name == "state" and n == 3:
        ds = group.create_dataset(name, data=np.array(["x", "y", "theta"], dtype=object), dtype=h5py.string_dtype())
    else:
        ds = group.create_dataset(name, data=np.arange(n, dtype=np.int64))
        ds.attrs["units"] = "1"
    ds.attrs["long_name"] = SCALES.get(name, name)
    ds.make_scale(name)
    return ds


def describe_group(group: h5py.Group, lead: str | None = None) -> None:
    """Give each known dataset of `group` (not of its subgroups) units, a long name and
    dimension scales. Idempotent; unknown datasets are left as they are.

    Args:
        group: an open, writable group.
        lead: the name of a leading batch axis (default: from the group's path).
    """
    lead = lead or _lead_axis(group)
    for name in list(group):
        ds = group[name]
        if not isinstance(ds, h5py.Dataset) or name not in DATASETS or ds.is_scale:
            continue
        long_name, units, trailing = DATASETS[name]
        ds.attrs["long_name"] = long_name
        ds.attrs["units"] = units
        extra = ds.ndim - len(trailing)
        if extra not in (0, 1):
            continue
        dims = ((lead,) if extra else ()) + trailing
        for i, dim in enumerate(dims):
            scale = _scale(group, dim, ds.shape[i])
            if scale is not None and not ds.dims[i].keys():
                ds.dims[i].attach_scale(scale)
                ds.dims[i].label = dim


def _drop_dimension_attrs(group: h5py.Group) -> None:
    """Remove the dimension-scale bookkeeping a cross-file copy leaves dangling."""

    def visit(_, obj):
        if isinstance(obj, h5py.Dataset):
            for attr in ("DIMENSION_LIST", "REFERENCE_LIST"):
                if attr in obj.attrs:
                    del obj.attrs[attr]

    group.visititems(visit)


def describe_tree(group: h5py.Group) -> None:
    """`describe_group` on `group` and every group below it."""
    groups = [group]
    group.visititems(lambda _, obj: groups.append(obj) if isinstance(obj, h5py.Group) else None)
    for g in groups:
        describe_group(g)


_STAT_UNITS = {"t_reach": "s", "t_capture": "s", "control_cost": "rad2 s-1", "final_error": "m", "lag": "m"}
_STAT_WORDS = {"median": "median", "p05": "5th percentile", "p95": "95th percentile"}


def _stat_description(name: str):
    if name == "n":
        return "samples", "1"
    for metric, units in _STAT_UNITS.items():
        if name.startswith(metric + "_"):
            q = name[len(metric) + 1 :]
            over = {"t_reach": " over reached samples", "t_capture": " over captured samples"}.get(metric, "")
            return f"{_STAT_WORDS.get(q, q)} of {metric}{over}", units
    if "_rate" in name:
        base, _, bound = name.partition("_rate")
        what = {"_lo": ", Wilson 95% lower bound", "_hi": ", Wilson 95% upper bound"}.get(bound, "")
        return f"fraction of samples {base}{what}", "1"
    return name, "1"


def _text(col) -> np.ndarray:
    return np.array([v.decode() if isinstance(v, bytes) else str(v) for v in col], dtype=object)


def describe_sweep(fh: h5py.File, keys, values) -> None:
    """Describe a sweep file: the cells' datasets (re-attaching the dimension scales that a
    copy from the cell files cannot carry), `/summary`, and a `/grid` group with each
    summary statistic over (controller, *keys).

    Args:
        fh: the open sweep file, with `/cells` and `/summary` written.
        keys: the grid keys (K,); values: the values of each key.
    """
    if "cells" in fh:
        _drop_dimension_attrs(fh["cells"])
        describe_tree(fh["cells"])
    table = fh["summary"][()]
    summary = fh["summary"]
    summary.attrs["long_name"] = (
        "one row per (cell, controller): the grid values and the summary statistics of that cell"
    )
    if not summary.dims[0].keys():
        row = fh.create_dataset("row", data=np.arange(len(table), dtype=np.int64))
        row.attrs["long_name"] = "row of /summary"
        row.make_scale("row")
        summary.dims[0].attach_scale(row)
        summary.dims[0].label = "row"
    g = fh.create_group("grid")
    g.attrs["long_name"] = "summary statistics over the grid (from /summary)"
    controllers = list(dict.fromkeys(_text(table["controller"])))
    scales = [g.create_dataset("controller", data=np.array(controllers, dtype=object), dtype=h5py.string_dtype())]
    scales[0].attrs["long_name"] = "controller"
    index = [{c: i for i, c in enumerate(controllers)}]
    columns = [_text(table["controller"])]
    for key, vals in zip(keys, values):
        numeric = table.dtype[key].kind == "f"
        data = np.array(vals, float) if numeric else np.array([str(v) for v in vals], dtype=object)
        ds = g.create_dataset(key, data=data, dtype=None if numeric else h5py.string_dtype())
        ds.attrs["long_name"] = f"grid key {key}"
        scales.append(ds)
        index.append({(float(v) if numeric else v): i for i, v in enumerate(data)})
        columns.append(table[key].astype(float) if numeric else _text(table[key]))
    for s, name in zip(scales, ["controller", *keys]):
        s.make_scale(name)
    shape = tuple(len(ix) for ix in index)
    where = tuple(np.array([ix[v] for v in col]) for ix, col in zip(index, columns))
    stats = [n for n in table.dtype.names if n not in ("cell", "controller", *keys) and table.dtype[n].kind == "f"]
    for stat in stats:
        z = np.full(shape, np.nan)
        z[where] = table[stat]
        ds = g.create_dataset(stat, data=z)
        ds.attrs["long_name"], ds.attrs["units"] = _stat_description(stat)
        for i, (s, name) in enumerate(zip(scales, ["controller", *keys])):
            ds.dims[i].attach_scale(s)
            ds.dims[i].label = name
