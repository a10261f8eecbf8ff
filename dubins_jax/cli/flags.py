"""Flag types and flag groups that several commands share, and the checks of their values."""

from __future__ import annotations

import argparse
import math
import os
import sys

from ..config import load_toml
from ..devices import CoordinatorError, initialize_distributed
from ..study import DEFAULT_CHUNK
from ..sweep import parse_cells
from .errors import Abandoned, Refused


def int_arg(name, minimum, maximum=None):
    """An argparse type: an integer ≥ minimum (and ≤ maximum), else one line naming the flag."""
    allowed = f"≥ {minimum}" if maximum is None else f"in [{minimum}, {maximum}]"

    def conv(text):
        try:
            v = int(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"{name} = {text!r}: must be an integer {allowed}") from None
        if v < minimum or (maximum is not None and v > maximum):
            raise argparse.ArgumentTypeError(f"{name} = {v}: must be an integer {allowed}")
        return v

    return conv


def cells_arg(text):
    try:
        return parse_cells(text)
    except ValueError as err:
        raise argparse.ArgumentTypeError(str(err)) from None


CHUNK_HELP = (
    f"samples per batch (default {DEFAULT_CHUNK}, or all samples if fewer), rounded up to a multiple "
    "of the device count; a speed and memory knob only, results do not depend on it"
)


def figure_args(p):
    p.add_argument("--format", default="png", choices=("png", "pdf", "svg"), help="figure file format (default png)")
    p.add_argument(
        "--dpi", type=int_arg("--dpi", 10), default=110, help="figure resolution, dots per inch (default 110)"
    )


PROCESS_VARS = {
    "coordinator": "DUBINS_JAX_COORDINATOR",
    "num_processes": "DUBINS_JAX_NUM_PROCESSES",
    "process_id": "DUBINS_JAX_PROCESS_ID",
}


def process_args(p):
    p.add_argument(
        "--coordinator",
        metavar="HOST:PORT",
        help="run as one of several processes (jax.distributed): the address of process 0, "
        "which alone writes (also $DUBINS_JAX_COORDINATOR)",
    )
    p.add_argument("--num-processes", metavar="N", help="the number of processes (also $DUBINS_JAX_NUM_PROCESSES)")
    p.add_argument("--process-id", metavar="I", help="this process's id in [0, N) (also $DUBINS_JAX_PROCESS_ID)")
    p.add_argument(
        "--coordinator-timeout",
        type=seconds_arg("--coordinator-timeout"),
        default=COORDINATOR_TIMEOUT,
        metavar="SECONDS",
        help="how long each process waits for the coordinator and the other processes before it "
        f"gives up, exit status 1 (default {COORDINATOR_TIMEOUT:g})",
    )


COORDINATOR_TIMEOUT = 300.0


def seconds_arg(name):
    """An argparse type: a finite number of seconds > 0, else one line naming the flag."""

    def conv(text):
        try:
            v = float(text)
        except ValueError:
            v = math.nan
        if not (v > 0 and math.isfinite(v)):
            raise argparse.ArgumentTypeError(f"{name} = {text!r}: must be a finite number of seconds > 0")
        return v

    return conv


def start_processes(args, procs) -> None:
    """`devices.initialize_distributed` for a command: after a second of waiting, one line
    saying what this process waits for; a port in use is refused (exit 2), and a coordinator
    that never comes is given up on after --coordinator-timeout (`Abandoned`, exit 1)."""
    if procs is None:
        initialize_distributed(None)
        return
    coordinator, n, i = procs
    timeout = getattr(args, "coordinator_timeout", COORDINATOR_TIMEOUT)
    others = "the other processes" if i == 0 else "the coordinator (process 0) and the other processes"

    def waiting():
        print(
            f"dubins-jax: process {i} of {n}: waiting at {coordinator} for {others} ({n} in all); "
            f"giving up after {timeout:g} s (--coordinator-timeout)",
            file=sys.stderr,
            flush=True,
        )

    try:
        initialize_distributed(procs, timeout=timeout, on_wait=waiting)
    except CoordinatorError as err:
        if err.kind == "in_use":
            raise Refused(f"--coordinator = {coordinator!r}: process 0 {err}; choose a free port") from None
        if err.kind == "timeout":
            raise Abandoned(
                f"--coordinator = {coordinator!r}: process {i} of {n} {err}; see --coordinator-timeout"
            ) from None
        raise Abandoned(f"--coordinator = {coordinator!r}: process {i} of {n}: {err}") from None


def processes(args):
    """(coordinator, N, I) of a multi-process run, from the flags or else the environment,
    checked; None when neither names any."""
    given = {}
    for field, var in PROCESS_VARS.items():
        flag = "--" + field.replace("_", "-")
        value = getattr(args, field, None)
        if value is not None:
            given[field] = (flag, value)
        elif os.environ.get(var):
            given[field] = (f"${var}", os.environ[var])
    if not given:
        return None
    missing = [("--" + f.replace("_", "-")) for f in PROCESS_VARS if f not in given]
    if missing:
        raise Refused(
            f"{', '.join(missing)}: missing; --coordinator, --num-processes and --process-id (or "
            "$DUBINS_JAX_COORDINATOR, $DUBINS_JAX_NUM_PROCESSES, $DUBINS_JAX_PROCESS_ID) go together"
        )
    (cf, coordinator), (nf, n), (pf, i) = given["coordinator"], given["num_processes"], given["process_id"]
    host, _, port = coordinator.rpartition(":")
    if not host or not port.isdigit() or not 1 <= int(port) <= 65535:
        raise Refused(f"{cf} = {coordinator!r}: expected HOST:PORT with a port in [1, 65535], e.g. node01:12345")
    if not n.strip().isdigit() or not 1 <= int(n) <= 4096:
        raise Refused(f"{nf} = {n!r}: must be an integer in [1, 4096]")
    if not i.strip().isdigit() or int(i) >= int(n):
        raise Refused(f"{pf} = {i!r}: must be an integer in [0, N - 1] = [0, {int(n) - 1}]")
    return coordinator, int(n), int(i)


def positive(name, value):
    if not (value > 0 and math.isfinite(value)):
        raise Refused(f"{name} = {value}: must be a finite number > 0")


def int_list(name, text):
    try:
        values = tuple(int(v) for v in text.split(","))
    except ValueError:
        values = ()
    if not values or min(values) < 1:
        raise Refused(f"{name} = {text!r}: expected integers ≥ 1 separated by commas, or 'none'")
    return values


def load_config(args, allow_grid=False):
    """(Config, grid) of the CONFIG argument with every --set applied."""
    # Every --set first, then one validation of the whole config (a sweep validates each
    # cell instead of its base: a grid value may be what makes the base valid).
    loaded = load_toml(args.config, allow_grid=allow_grid, overrides=args.overrides, check=not allow_grid)
    cfg, grid = loaded if allow_grid else (loaded, None)
    return cfg, grid
