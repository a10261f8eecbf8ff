"""A user's own starts: `[start] file = "starts.npy"` (or `.csv`), read at the edge.

Notation: S starts (x, y, θ), shape (S, 3), float64 as read (the study casts them after
centring them on the orbit, so that large coordinates keep their precision).

    .npy  an (S, 3) array of numbers (no pickles: `allow_pickle=False`)
    .csv  a header naming the columns x, y, theta (any order, other columns ignored),
          then one start per row

Every problem (a missing file, another extension, a wrong shape, a missing column, a
value that is not a finite number) is a `ConfigError` naming the file and what is wrong.
"""

from __future__ import annotations

import csv
import os
import stat
from typing import NoReturn

import numpy as np

from .errors import ConfigError

COLUMNS = ("x", "y", "theta")


def resolve(path: str, folder: str = "") -> str:
    """`path` relative to the config file's `folder` (absolute paths as they are)."""
    return path if os.path.isabs(path) or not folder else os.path.join(folder, path)


def not_a_regular_file(path: str) -> str | None:
    """What `path` is when it is not a regular file (a folder, a FIFO, ...), else None.
    Checked before opening it: opening a FIFO would wait for a writer."""
    try:
        mode = os.stat(path).st_mode
    except FileNotFoundError:
        return "no such file"
    except OSError as err:
        return f"cannot be read ({err.strerror or err})"
    if stat.S_ISREG(mode):
        return None
    kinds = [
        (stat.S_ISDIR, "a folder"),
        (stat.S_ISFIFO, "a FIFO (named pipe)"),
        (stat.S_ISSOCK, "a socket"),
        (stat.S_ISCHR, "a character device"),
        (stat.S_ISBLK, "a block device"),
    ]
    kind = next((name for test, name in kinds if test(mode)), "not a regular file")
    return f"is {kind}, not a regular file"


def _fail(path, what) -> NoReturn:
    raise ConfigError(f"start.file = {path!r}: {what}")


def _read_csv(path: str) -> np.ndarray:
    with open(path, newline="", encoding="utf-8") as fh:
        reader = csv.reader(fh)
        header = next(reader, None)
        if header is None:
            _fail(path, "is empty; expected a header x, y, theta and one start per row")
        names = [h.strip().lower() for h in header]
        missing = [c for c in COLUMNS if c not in names]
        if missing:
            _fail(path, f"has columns {header}, missing {', '.join(missing)}; expected a header naming x, y, theta")
        cols = [names.index(c) for c in COLUMNS]
        rows = []
        for n, row in enumerate(reader, start=2):
            if not any(cell.strip() for cell in row):
                continue
            try:
                rows.append([float(row[j]) for j in cols])
            except (ValueError, IndexError):
                _fail(path, f"line {n} ({','.join(row)!r}) does not give three numbers x, y, theta")
    return np.asarray(rows, np.float64).reshape(-1, 3)


def read_starts(path: str) -> np.ndarray:
    """The starts of a `.npy` or `.csv` file, (S, 3) float64, S ≥ 1, every value finite."""
    ext = os.path.splitext(path)[1].lower()
    if ext not in (".npy", ".csv"):
        _fail(path, "must be a .npy file of shape (S, 3) or a .csv file with columns x, y, theta")
    problem = not_a_regular_file(path)
    if problem == "no such file":
        _fail(path, "no such file (a relative path is read from the config file's folder)")
    if problem is not None:
        _fail(path, f"{problem}; expected a .npy or .csv file of starts")
    try:
        if ext == ".npy":
            data = np.load(path, allow_pickle=False)
        else:
            data = _read_csv(path)
    except ConfigError:
        raise
    except EOFError:  # NumPy's answer to a file with no bytes, or one cut short
        _fail(path, "is empty or cut short; expected a .npy file of shape (S, 3)")
    except (OSError, ValueError, UnicodeDecodeError) as err:
        _fail(path, f"cannot be read ({type(err).__name__}: {err})")
    if data.dtype.kind not in "iuf" or data.ndim != 2 or data.shape[1] != 3:
        _fail(path, f"holds a {data.dtype} array of shape {data.shape}; expected numbers of shape (S, 3): x, y, theta")
    if data.shape[0] == 0:
        _fail(path, "has no starts; expected at least one row x, y, theta")
    data = data.astype(np.float64)
    bad = ~np.isfinite(data)
    if bad.any():
        row = int(np.argwhere(bad)[0][0])
        _fail(path, f"row {row} ({data[row].tolist()}) is not finite; every start must be 3 finite numbers")
    return data
