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
