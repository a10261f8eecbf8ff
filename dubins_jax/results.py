"""The HDF5 results file: atomic writing, layout, provenance and reading back.

A file is written to a hidden temporary name in the target folder and renamed onto
the target only after it is closed, so a crash or a kill never leaves a file under
the final name that looks complete; an existing file is replaced only on success.

Layout (see README "Results file"):
    /               attrs: config (JSON), seed, version, jax_version, git_commit,
                    prng_impl, device_count
    /plan           x0 (3,), controls (N,), states (N+1, 3); attrs dt, time_to_orbit, ...
    /<controller>   per-sample datasets (S,): x0 (S, 3), t_reach, control_cost, reached,
                    t_capture, captured, final_error, lag, finite; attrs: the summary
    /nominal/<controller>     states (H+1, 3), controls (H,) from the nominal start
    /alternates/<controller>  x0 (10, 3), states (10, H+1, 3), controls (10, H), metrics
"""
from __future__ import annotations

import contextlib
import os
import subprocess
from pathlib import Path

import h5py
import jax
import numpy as np

from . import __version__


@contextlib.contextmanager
def atomic_h5(path):
    """Open `path` for writing through a temporary file renamed into place on success."""
    path = Path(path)
    tmp = path.with_name(f".{path.name}.partial-{os.getpid()}")
    try:
        with h5py.File(tmp, "w") as fh:
            yield fh
        with open(tmp, "rb") as raw:
            os.fsync(raw.fileno())
        os.replace(tmp, path)
    finally:
        if tmp.exists():
            tmp.unlink()


def git_commit() -> str:
    """The checkout's commit hash, or "" when there is none."""
    try:
        here = Path(__file__).resolve().parent
        out = subprocess.run(["git", "rev-parse", "HEAD"], cwd=here, capture_output=True,
                             text=True, timeout=5)
        return out.stdout.strip() if out.returncode == 0 else ""
    except (OSError, subprocess.SubprocessError):
        return ""


def write_provenance(fh: h5py.File, config_json: str, seed: int) -> None:
    """Root attributes every results file carries."""
    fh.attrs["config"] = config_json
    fh.attrs["seed"] = int(seed)
    fh.attrs["version"] = __version__
    fh.attrs["jax_version"] = jax.__version__
    fh.attrs["git_commit"] = git_commit()
    fh.attrs["prng_impl"] = str(jax.config.jax_default_prng_impl)
    fh.attrs["device_count"] = int(jax.device_count())


def write_arrays(group: h5py.Group, arrays: dict, attrs: dict | None = None) -> None:
    """Store name → array as datasets of `group` and `attrs` as its attributes."""
    for name, value in arrays.items():
        group.create_dataset(name, data=np.asarray(value))
    for name, value in (attrs or {}).items():
        group.attrs[name] = value


def read_group(group: h5py.Group) -> dict:
    """A group as {"attrs": {...}, name: array or nested dict}."""
    out = {"attrs": dict(group.attrs)}
    for name, item in group.items():
        out[name] = read_group(item) if isinstance(item, h5py.Group) else item[()]
    return out


def read_results(path) -> dict:
    """The whole results file as nested dicts of NumPy arrays (small files only)."""
    with h5py.File(path, "r") as fh:
        return read_group(fh)


# ---------------------------------------------------------------- study files

METRIC_DTYPES = {"t_reach": "f4", "control_cost": "f4", "reached": "?", "t_capture": "f4",
                 "captured": "?", "final_error": "f4", "lag": "f4", "finite": "?"}


def write_study(fh: h5py.File, config_json: str, seed: int, plan_arrays: dict, plan_attrs: dict,
                chunks, controllers, n_samples: int, n_steps: int, keep_trajectories: int = 0,
                progress=None) -> dict:
    """Stream a study's chunks into an open file (the study layout) and add the summaries.

    Per-sample datasets are preallocated and filled chunk by chunk, so memory holds one
    chunk at a time; the summaries are computed from the stored datasets at the end,
    so the quantiles are exact.

    Args:
        fh: an open, empty file (from `atomic_h5`).
        chunks: an iterable of `study.Chunk`.
        controllers: names, one group each.
        n_samples: S; n_steps: H (for the trajectory datasets).
        keep_trajectories: K trajectories stored per controller under `trajectories/`.
        progress: called with the number of samples of each chunk.

    Returns:
        controller → summary dict.
    """
    from .statistics import summarize

    write_provenance(fh, config_json, seed)
    write_arrays(fh.create_group("plan"), plan_arrays, plan_attrs)
    groups = {}
    for c in controllers:
        g = fh.create_group(c)
        g.create_dataset("x0", shape=(n_samples, 3), dtype="f4")
        for name, dt in METRIC_DTYPES.items():
            g.create_dataset(name, shape=(n_samples,), dtype=dt)
        if keep_trajectories:
            t = g.create_group("trajectories")
            t.create_dataset("states", shape=(keep_trajectories, n_steps + 1, 3), dtype="f4")
            t.create_dataset("controls", shape=(keep_trajectories, n_steps), dtype="f4")
        groups[c] = g
    for ch in chunks:
        sl = slice(ch.start, ch.start + ch.n)
        for c in controllers:
            g = groups[c]
            g["x0"][sl] = ch.x0
            for name in METRIC_DTYPES:
                g[name][sl] = ch.metrics[c][name]
            if c in ch.states:
                k = ch.states[c].shape[0]
                g["trajectories/states"][ch.start:ch.start + k] = ch.states[c]
                g["trajectories/controls"][ch.start:ch.start + k] = ch.controls[c]
        if progress:
            progress(ch.n)
    summaries = {}
    for c in controllers:
        g = groups[c]
        summaries[c] = summarize({name: g[name][()] for name in METRIC_DTYPES})
        for k, v in summaries[c].items():
            g.attrs[k] = v
    return summaries
