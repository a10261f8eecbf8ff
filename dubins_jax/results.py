"""The HDF5 results file: atomic writing, layout, provenance and reading back.

A file is written to a hidden temporary name in the target folder and renamed onto
the target only after it is closed, so a crash or a kill never leaves a file under
the final name that looks complete; an existing file is replaced only on success.
A run holds the output's lock (`output_lock`) from its checks to its end, so a second
run on the same output refuses at once; partial files of dead runs are removed then.

Every dataset gets `units`, `long_name` and named dimension scales (`provenance.describe_group`).

Layout (see the docs' Results file reference):
    /               attrs: config (JSON), seed, and the run's provenance
                    (`provenance.root_attributes`: versions, commit, devices, command, time)
    /plan           x0 (3,), controls (N,), states (N+1, 3); attrs dt, time_to_orbit, ...
    /<controller>   per-sample datasets (S,): x0 (S, 3) float64, t_reach, control_cost, reached,
                    t_capture, captured, final_error, lag, finite; attrs: the summary
    /nominal/<controller>     states (H+1, 3), controls (H,) from the nominal start
    /alternates/<controller>  x0 (10, 3), states (10, H+1, 3), controls (10, H), metrics
"""

from __future__ import annotations

import contextlib
import errno
import fcntl
import glob
import io
import os
import resource
import shutil
import socket
import threading
import time
from pathlib import Path

import h5py
import numpy as np

from .provenance import describe_group, package_commit, root_attributes
from .statistics import summarize


class WriteFailed(Exception):
    """Writing a results file or a figure failed (a full disk, a file-size limit, an
    unwritable folder); the partial file is already removed.  `str(err)` is one line."""


class OutputBusy(Exception):
    """Another live run holds the lock of this output.  `str(err)` is one line."""


_HOST = socket.gethostname().replace("-", "_") or "host"


def partial_path(path) -> Path:
    """The hidden temporary name of `path` for this process: `.NAME.partial-HOST-PID`."""
    path = Path(path)
    return path.with_name(f".{path.name}.partial-{_HOST}-{os.getpid()}")


def _pid_alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True


def remove_stale_partials(path, any_name: bool = False) -> list:
    """Remove the partial files (or folders) of `path` left by dead processes of this host.

    A kill -9 or a power cut leaves `.NAME.partial-HOST-PID` (older versions:
    `.NAME.partial-PID`) behind; it never looks complete, and this removes it once its
    process is gone.  Partials of live processes and of other hosts are left alone.

    With `any_name`, the partials of every name in the folder of `path` (a sweep's work folder).

    Returns:
        the removed paths.
    """
    path = Path(path)
    removed = []
    pattern = ".*.partial-*" if any_name else f".{glob.escape(path.name)}.partial-*"
    for p in path.parent.glob(pattern):
        tag = p.name.rsplit(".partial-", 1)[1]
        host, _, pid = tag.rpartition("-")
        if not pid.isdigit() or (host and host != _HOST):
            continue
        if int(pid) == os.getpid() or _pid_alive(int(pid)):
            continue
        if p.is_dir() and not p.is_symlink():
            shutil.rmtree(p, ignore_errors=True)
        else:
            with contextlib.suppress(FileNotFoundError):
                p.unlink()
        removed.append(p)
    return removed


def lock_path(path) -> Path:
    """The lock file of an output `path`: `.NAME.lock` next to it."""
    path = Path(path)
    return path.with_name(f".{path.name}.lock")


# What a `sweep --cells` job writes into the lock it shares (every such job writes the same).
_SHARED_HOLDER = "one or more `sweep --cells` jobs"


@contextlib.contextmanager
def output_lock(path, shared: bool = False):
    """Hold the lock of output `path` (a file or a folder) for the whole run.

    A second run on the same output raises `OutputBusy` at once, naming the lock file and
    the process that holds it.  The lock is an `flock` on `.NAME.lock`, so a killed run
    releases it by dying; the file is removed when the run ends.  Stale partial files of
    dead processes are removed once the lock is held (`remove_stale_partials`).

    With `shared`, a shared lock (`sweep --cells` jobs, which write disjoint cells and must
    not refuse each other): any number of shared holders at once, none while an exclusive
    holder runs and the other way round.  The last shared holder to leave removes the file.
    """
    lock = lock_path(path)
    mode = fcntl.LOCK_SH if shared else fcntl.LOCK_EX
    departing = 0
    while True:
        try:
            fd = os.open(lock, os.O_RDWR | os.O_CREAT, 0o644)
        except OSError as err:
            raise WriteFailed(f"cannot create the lock file {str(lock)!r}: {err.strerror}") from None
        try:
            fcntl.flock(fd, mode | fcntl.LOCK_NB)
        except OSError:
            try:
                holder = os.read(fd, 200).decode(errors="replace").strip() or "process unknown"
            finally:
                os.close(fd)
            if holder == _SHARED_HOLDER and departing < 100:
                # perhaps the last shared holder, leaving: it holds the lock alone for an
                # instant (so a job, or the sweep that waited for the jobs, tries again for 1 s)
                departing += 1
                time.sleep(0.01)
                continue
            raise OutputBusy(
                f"{str(path)!r} is in use by another dubins-jax run ({holder}); it holds the lock {str(lock)!r}"
            ) from None
        try:  # the holder before us may have removed the file after we opened it
            same = os.path.samestat(os.fstat(fd), os.stat(lock))
        except FileNotFoundError:
            same = False
        if same:
            break
        os.close(fd)
    try:
        if shared:  # the same bytes from every holder, so that concurrent writes agree
            text = f"{_SHARED_HOLDER}\n".encode()
            os.pwrite(fd, text, 0)
            os.ftruncate(fd, len(text))
        else:
            os.ftruncate(fd, 0)
            os.write(fd, f"process {os.getpid()} on {socket.gethostname()}\n".encode())
        remove_stale_partials(path)
        yield lock
    finally:
        last = True
        if shared:  # only the last holder may remove the file: try to become the only one
            try:
                fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
            except OSError:
                last = False
        if last:
            with contextlib.suppress(OSError):
                os.unlink(lock)
        os.close(fd)


# Set by the command line's SIGINT/SIGTERM handler.  Python delivers the KeyboardInterrupt to
# whatever code runs, and when that is a callback that ignores exceptions (JAX's garbage-
# collection hook), the interrupt is lost and the run would go on to commit its file; the
# writers check this flag before the rename instead.
INTERRUPTED = threading.Event()


class _GuardedFile(io.RawIOBase):
    """The file object HDF5 writes through (h5py's `fileobj` driver), which never lets a
    write fail inside HDF5.

    HDF5 does not survive its own write errors: under a full disk or `ulimit -f` it fails
    again on every object it evicts, a traceback each from h5py's finalisers, and closing
    the file then crashes the interpreter (SIGSEGV), leaving the partial file and the lock
    behind.  Here the first OSError of a write or a truncate is kept in `error` and the
    rest of the file is dropped, so HDF5 carries on and closes cleanly; `atomic_h5` then
    reports the error and removes the partial file.
    """

    def __init__(self, path: Path) -> None:
        super().__init__()
        self._raw = open(path, "w+b", buffering=0)  # closed in `close`
        self.error: OSError | None = None

    def readable(self) -> bool:
        return True

    def writable(self) -> bool:
        return True

    def seekable(self) -> bool:
        return True

    def seek(self, pos: int, whence: int = 0) -> int:
        return self._raw.seek(pos, whence)

    def tell(self) -> int:
        return self._raw.tell()

    def readinto(self, buffer) -> int:
        return self._raw.readinto(buffer) or 0

    def write(self, data) -> int:
        view = memoryview(data).cast("B")
        n, done = len(view), 0
        if self.error is None:
            try:
                while done < n:  # a write cut short by a limit: the next one says why
                    written = self._raw.write(view[done:])
                    if not written:
                        raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))
                    done += written
                return n
            except OSError as err:
                self.error = err
        self._raw.seek(n - done, os.SEEK_CUR)
        return n

    def truncate(self, size=None) -> int:
        if self.error is None:
            try:
                return self._raw.truncate(size)
            except OSError as err:
                self.error = err
        return self.tell() if size is None else size

    def flush(self) -> None:
        pass

    def fsync(self) -> None:
        os.fsync(self._raw.fileno())

    def close(self) -> None:
        self._raw.close()
        super().close()


_GUARDS: dict[int, _GuardedFile] = {}


def write_error(fh) -> OSError | None:
    """The write error an open `atomic_h5` file has met so far (None: none, or not such a
    file): a long writer checks it between chunks to stop early rather than compute on for a
    file that cannot be written."""
    guard = _GUARDS.get(id(fh))
    return guard.error if guard is not None else None


@contextlib.contextmanager
def atomic_h5(path):
    """Open `path` for writing through a temporary file renamed into place on success.

    Any OSError while writing (a full disk, `ulimit -f`, an unwritable folder) becomes
    `WriteFailed`, and the temporary file is removed whatever happens.  HDF5 itself never
    sees the error (`_GuardedFile`), so it cannot crash on its way out.
    """
    path = Path(path)
    tmp = partial_path(path)
    guard = fh = None
    try:
        try:
            guard = _GuardedFile(tmp)
            fh = h5py.File(guard, "w")
        except OSError as err:
            raise WriteFailed(f"cannot write {str(path)!r}: {io_reason(err)}") from None
        _GUARDS[id(fh)] = guard
        try:
            yield fh
        except BaseException as exc:
            with contextlib.suppress(Exception):  # after a dropped write HDF5 may read back zeros
                fh.close()
            if guard.error is not None and not isinstance(exc, KeyboardInterrupt):  # the cause, not its echo
                raise WriteFailed(
                    f"cannot write {str(path)!r}: {io_reason(guard.error)}; the partial file was removed"
                ) from None
            raise
        try:
            fh.close()
            if guard.error is not None:
                raise guard.error
            guard.fsync()
            guard.close()
            if INTERRUPTED.is_set():  # a Ctrl-C that something swallowed: never commit its file
                raise KeyboardInterrupt
            os.replace(tmp, path)
        except (OSError, RuntimeError) as err:
            raise WriteFailed(f"cannot write {str(path)!r}: {io_reason(err)}; the partial file was removed") from None
    except OSError as err:  # raised by the caller's writes
        raise WriteFailed(f"cannot write {str(path)!r}: {io_reason(err)}; the partial file was removed") from None
    finally:
        _GUARDS.pop(id(fh), None)
        if guard is not None:
            guard.close()
        with contextlib.suppress(OSError):
            tmp.unlink()


def io_reason(err) -> str:
    """The one-line cause of an OSError (HDF5's messages span lines and end in the errno text)."""
    if getattr(err, "errno", None) is not None and getattr(err, "strerror", None):
        if "error message = '" in err.strerror:
            return err.strerror.split("error message = '", 1)[1].split("'", 1)[0]
        return err.strerror.strip().splitlines()[0]
    text = str(err).strip()
    if "error message = '" in text:
        return text.split("error message = '", 1)[1].split("'", 1)[0]
    return text.splitlines()[0] if text else type(err).__name__


def replace_into(files: dict, forbidden=()) -> None:
    """Move finished files into place: `files` maps a temporary path to its target.

    Raises `WriteFailed` if a target is one of `forbidden` (an input), before moving any.
    """
    for _tmp, target in files.items():
        if any(Path(target).exists() and Path(f).exists() and os.path.samefile(target, f) for f in forbidden):
            raise WriteFailed(f"{str(target)!r} is an input of this run; refusing to write over it")
    for tmp, target in files.items():
        try:
            os.replace(tmp, target)
        except OSError as err:
            raise WriteFailed(f"cannot write {str(target)!r}: {io_reason(err)}") from None


def free_space(folder):
    """(free bytes on the file system of `folder`, the file-size limit in bytes or None)."""
    free = shutil.disk_usage(folder).free
    soft, _ = resource.getrlimit(resource.RLIMIT_FSIZE)
    return free, (None if soft == resource.RLIM_INFINITY else soft)


def available_memory():
    """Bytes of memory available to a new allocation (MemAvailable), or None if unknown."""
    try:
        with open("/proc/meminfo") as fh:
            for line in fh:
                if line.startswith("MemAvailable:"):
                    return int(line.split()[1]) * 1024
    except (OSError, ValueError, IndexError):
        pass
    return None


def study_bytes(
    n_controllers: int, n_samples: int, n_steps: int, keep_trajectories: int = 0, ref_points: int = 0
) -> int:
    """An estimate of a study file's size, a little above it (measured 1.0–1.4 times the
    file on studies of 16 to 40,000 samples and 1 to 8 controllers): the per-sample datasets
    with their int64 `sample` scale, the kept trajectories with theirs, the plan, and the HDF5
    objects' own headers and attributes (under 1 KiB each, a few KiB for the root's
    provenance)."""
    per_sample = 24 + sum(4 if d == "f4" else 1 for d in METRIC_DTYPES.values()) + 8  # x0 in float64
    objects = 2 + len(METRIC_DTYPES)  # x0, sample, the metrics, the state scale, the group
    traj = 0
    if keep_trajectories:
        traj = keep_trajectories * ((n_steps + 1) * 24 + n_steps * 4 + 8) + (2 * n_steps + 1) * 8
        objects += 7
    # the plan: float64 states and their step scale, float32 controls and their interval
    # scale, and a few hundred optimiser iterations of histories
    plan = ref_points * 48 + 4096 + 16 * 1024
    return n_controllers * (n_samples * per_sample + traj + (objects + 1) * 1024) + plan + 16 * 1024


def git_commit() -> str:
    """The commit of the package's own checkout, or "" when it is not one."""

    return package_commit()[0]


def write_provenance(fh: h5py.File, config_json: str, seed: int) -> None:
    """Root attributes every results file carries (`provenance.root_attributes`)."""

    for name, value in root_attributes(config_json, seed).items():
        fh.attrs[name] = value


def write_arrays(group: h5py.Group, arrays: dict, attrs: dict | None = None) -> None:
    """Store name → array as datasets of `group` and `attrs` as its attributes."""

    for name, value in arrays.items():
        group.create_dataset(name, data=np.asarray(value))
    for name, value in (attrs or {}).items():
        group.attrs[name] = value
    describe_group(group)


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

METRIC_DTYPES = {
    "t_reach": "f4",
    "control_cost": "f4",
    "reached": "?",
    "t_capture": "f4",
    "captured": "?",
    "final_error": "f4",
    "lag": "f4",
    "finite": "?",
}


def write_study(
    fh: h5py.File,
    config_json: str,
    seed: int,
    plan_arrays: dict,
    plan_attrs: dict,
    chunks,
    controllers,
    n_samples: int,
    n_steps: int,
    keep_trajectories: int = 0,
    progress=None,
) -> dict:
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

    write_provenance(fh, config_json, seed)
    write_arrays(fh.create_group("plan"), plan_arrays, plan_attrs)
    groups = {}
    for c in controllers:
        g = fh.create_group(c)
        # float64: world coordinates, which float32 would round to 0.06 at 1e6 (`study.world`)
        g.create_dataset("x0", shape=(n_samples, 3), dtype="f8")
        for name, dt in METRIC_DTYPES.items():
            g.create_dataset(name, shape=(n_samples,), dtype=dt)
        if keep_trajectories:
            t = g.create_group("trajectories")
            t.create_dataset("states", shape=(keep_trajectories, n_steps + 1, 3), dtype="f8")
            t.create_dataset("controls", shape=(keep_trajectories, n_steps), dtype="f4")
            describe_group(t)
        describe_group(g)
        groups[c] = g
    for ch in chunks:
        if (err := write_error(fh)) is not None:  # the disk is full: stop now, not after the last chunk
            raise err
        sl = slice(ch.start, ch.start + ch.n)
        for c in controllers:
            g = groups[c]
            g["x0"][sl] = ch.x0
            for name in METRIC_DTYPES:
                g[name][sl] = ch.metrics[c][name]
            if c in ch.states:
                k = ch.states[c].shape[0]
                g["trajectories/states"][ch.start : ch.start + k] = ch.states[c]
                g["trajectories/controls"][ch.start : ch.start + k] = ch.controls[c]
        if progress:
            progress(ch.n)
    summaries = {}
    for c in controllers:
        g = groups[c]
        summaries[c] = summarize({name: g[name][()] for name in METRIC_DTYPES})
        for k, v in summaries[c].items():
            g.attrs[k] = v
    return summaries


# ---------------------------------------------------------------- basin files (`dubins-jax basin`)

#: (long_name, units, dtype) of each map of a basin file, per controller group, and of t_star at the root
BASIN_MAPS = {
    "captured": ("fraction of the repeats captured (in the δ-band from some time to the horizon)", "1", "f4"),
    "reached": ("fraction of the repeats that reached the δ-band within the horizon", "1", "f4"),
    "t_reach": ("median time to reach the δ-band over the repeats that reached it", "s", "f4"),
    "t_capture": ("median capture time over the captured repeats", "s", "f4"),
    "control_cost": ("median control cost ∫u² dt up to t_reach (the whole horizon if never reached)", "rad2 s-1", "f4"),
    "time_ratio": ("t_reach / T*, the median time to reach over the exact minimum time to join C", "1", "f4"),
}
#: the key, in a basin chunk's `metrics`, of the values no controller owns (T*)
BASIN_GRID_KEY = "@grid"
BASIN_T_STAR = ("exact minimum time T* to join C tangentially (float64 exact solver, nominal vehicle)", "s", "f8")
BASIN_AXES = {
    "theta": ("start heading θ", "rad"),
    "y": ("start y relative to the orbit's centre", "m"),
    "x": ("start x relative to the orbit's centre", "m"),
}


def _basin_axes(group: h5py.Group, axes: dict) -> list:
    """The dimension scales theta, y, x of `group` (every group has its own, so that each
    opens on its own as a dataset with named coordinates)."""
    scales = []
    for name in ("theta", "y", "x"):
        ds = group.create_dataset(name, data=np.asarray(axes[name], np.float64))
        ds.attrs["long_name"], ds.attrs["units"] = BASIN_AXES[name]
        ds.make_scale(name)
        scales.append(ds)
    return scales


def _basin_map(group: h5py.Group, name: str, spec, shape, scales) -> h5py.Dataset:
    long_name, units, dtype = spec
    ds = group.create_dataset(name, shape=shape, dtype=dtype, fillvalue=np.nan)
    ds.attrs["long_name"], ds.attrs["units"] = long_name, units
    for i, scale in enumerate(scales):
        ds.dims[i].attach_scale(scale)
    return ds


def _grid_pieces(lo: int, n: int, shape):
    """Points [lo, lo + n) of a (n_θ, n_y, n_x) grid flattened in C order, as (index of the
    map, slice of the chunk, shape of the piece): whole rows of one θ at once."""
    _, ny, nx = shape
    i, end = lo, lo + n
    while i < end:
        t, rest = divmod(i, ny * nx)
        y, x = divmod(rest, nx)
        if x == 0 and end - i >= nx:
            rows = min((end - i) // nx, ny - y)
            yield (t, slice(y, y + rows), slice(0, nx)), slice(i - lo, i - lo + rows * nx), (rows, nx)
            i += rows * nx
        else:
            k = min(nx - x, end - i)
            yield (t, slice(y, y + 1), slice(x, x + k)), slice(i - lo, i - lo + k), (1, k)
            i += k


def write_basin(
    fh: h5py.File, config_json: str, seed: int, identity: str, axes: dict, controllers, chunks, summarize, progress=None
) -> dict:
    """Stream a basin's chunks (`basins.basin_chunks`) into an open file and add the summaries.

    Layout: root attrs kind = "basin", config, identity (config and grid), provenance; root
    scales theta, y, x and t_star (θ, y, x); one group per controller with its own scales and
    the maps `BASIN_MAPS` (θ, y, x), its summary as attributes.  Memory holds one chunk.

    Args:
        axes: {"theta", "y", "x"} → the grid's axes; summarize(maps, t_star) → summary dict,
            called on the stored maps at the end (`basins.summarize_maps`).

    Returns:
        controller → summary dict.
    """
    write_provenance(fh, config_json, seed)
    fh.attrs["kind"] = "basin"
    fh.attrs["identity"] = identity
    shape = tuple(len(axes[k]) for k in ("theta", "y", "x"))
    t_star = _basin_map(fh, "t_star", BASIN_T_STAR, shape, _basin_axes(fh, axes))
    groups = {}
    for c in controllers:
        g = fh.create_group(c)
        scales = _basin_axes(g, axes)
        groups[c] = {name: _basin_map(g, name, spec, shape, scales) for name, spec in BASIN_MAPS.items()}
    for ch in chunks:
        if (err := write_error(fh)) is not None:
            raise err
        for where, part, piece in _grid_pieces(ch.start, ch.n, shape):
            t_star[where] = np.asarray(ch.metrics[BASIN_GRID_KEY]["t_star"])[part].reshape(piece)
            for c, maps in groups.items():
                for name, ds in maps.items():
                    ds[where] = np.asarray(ch.metrics[c][name])[part].reshape(piece)
        if progress:
            progress(ch.n)
    summaries = {}
    t_all = t_star[()]
    for c, maps in groups.items():
        summaries[c] = summarize({name: ds[()] for name, ds in maps.items()}, t_all)
        for k, v in summaries[c].items():
            fh[c].attrs[k] = v
    return summaries
