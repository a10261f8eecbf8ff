"""`dubins-jax plan`: minimum-time joins of C for a file of starts, with the exact time and
the gap to it, into one file."""

from __future__ import annotations

import csv
import json
import math
import time
from pathlib import Path

import numpy as np

from .. import planning
from ..dynamics import Vehicle
from ..frames import Orbit
from ..planning import WORDS, PlannerOptions, plan_gap, plan_grid_steps, plan_starts
from ..results import atomic_h5, write_arrays, write_provenance
from ..starts import not_a_regular_file
from .context import RunContext
from .errors import Refused, one_line
from .flags import positive
from .locks import lock
from .outputs import not_an_input, refuse_existing, writable_folder
from .resources import check_resources

#: the longest grid `plan` writes (2^20 steps: 52,429 s at --dt 0.05), where float32 time and
#: centred positions still resolve a step
PLAN_MAX_STEPS = 2**20


def add_parser(sub, common) -> None:
    p = sub.add_parser("plan", help="plan minimum-time joins of C for a file of starts")
    p.add_argument("--starts", required=True, help=".npy array (B, 3) or .csv with columns x, y, theta")
    p.add_argument("--method", default="shooting", choices=("shooting", "exact", "dense"))
    p.add_argument("--turn-radius", type=float, default=2.0, help="r (default 2)")
    p.add_argument("--orbit-radius", type=float, default=2.0, help="R (default 2)")
    p.add_argument("--center", default="0,0", help="x,y of the orbit centre (default 0,0)")
    p.add_argument("--speed", type=float, default=1.0, help="v (default 1)")
    p.add_argument("--dt", type=float, default=0.05, help="grid step of the output (default 0.05)")
    p.add_argument("--out", required=True, help="results file (.h5)")
    p.add_argument("--force", action="store_true", help="replace an existing --out file")
    p.set_defaults(run=run)


def plan_file_bytes(b: int, n_grid: int) -> int:
    """An estimate of the file's size, a little above it: float64 states and float32 controls
    on the grid with their int64 step and interval scales, a few numbers per start, and about
    1 KiB of headers per HDF5 object (20) and 16 KiB of provenance."""
    return b * ((n_grid + 1) * 24 + n_grid * 4 + 128) + (2 * n_grid + 1) * 8 + 36 * 1024


def read_starts(text: str):
    """The --starts file as a float64 (B, 3) array, or one line saying what is wrong with it."""
    path = Path(text)
    problem = not_a_regular_file(text)
    if problem is not None and path.suffix in (".npy", ".csv"):
        raise Refused(f"--starts = {text!r}: {problem}; expected a .npy or .csv file of starts")
    try:
        if path.suffix == ".npy":
            arr = np.load(path, allow_pickle=False)
        elif path.suffix == ".csv":
            with open(path, newline="") as fh:
                rows = list(csv.DictReader(fh))
            if not rows or not {"x", "y", "theta"} <= set(rows[0]):
                raise Refused(f"--starts = {text!r}: a .csv needs a header with columns x, y, theta")
            values = []
            for n, r in enumerate(rows, start=2):
                row = [r.get(k) for k in ("x", "y", "theta")]
                if any(v is None or not v.strip() for v in row) or None in r:
                    raise Refused(
                        f"--starts = {text!r}: line {n} has {len(r) - (None in r)} of the 3 "
                        "columns x, y, theta (or extra ones); every row needs all three"
                    )
                try:
                    values.append([float(v) for v in row])  # type: ignore[arg-type]  # None is refused above
                except ValueError:
                    raise Refused(f"--starts = {text!r}: line {n} = {row}: expected three numbers") from None
            arr = np.array(values)
        else:
            raise Refused(f"--starts = {text!r}: must be a .npy or .csv file")
    except (OSError, ValueError, EOFError) as err:
        raise Refused(f"--starts = {text!r}: cannot be read ({one_line(err)})") from None
    except UnicodeDecodeError:
        raise Refused(f"--starts = {text!r}: a .csv must be UTF-8 text") from None
    if arr.dtype.kind not in "iuf":
        raise Refused(f"--starts = {text!r}: holds {arr.dtype} values, expected numbers (B, 3)")
    if arr.ndim != 2 or arr.shape[1] != 3 or arr.shape[0] == 0:
        raise Refused(f"--starts = {text!r}: shape {arr.shape}, expected (B, 3) with B ≥ 1")
    if not np.all(np.isfinite(arr)):
        raise Refused(f"--starts = {text!r}: contains non-finite values")
    return arr.astype(np.float64)  # as read: centred on the orbit before any float32 (`plan_starts`)


def run(args, ctx: RunContext) -> int:
    for name, value in (
        ("--turn-radius", args.turn_radius),
        ("--orbit-radius", args.orbit_radius),
        ("--speed", args.speed),
        ("--dt", args.dt),
    ):
        positive(name, value)
    try:
        center = tuple(float(v) for v in args.center.split(","))
    except ValueError:
        center = ()
    if len(center) != 2 or not all(math.isfinite(c) for c in center):
        raise Refused(f"--center = {args.center!r}: expected two finite numbers x,y")
    out = Path(args.out)
    writable_folder(out.parent, "--out", args.out)
    if out.is_dir():
        raise Refused(f"--out = {args.out!r}: is a folder, expected a .h5 file path")
    not_an_input(out, [("--starts", args.starts)])
    starts = read_starts(args.starts)
    lock(ctx, out)
    refuse_existing(out, args.force)

    vehicle = Vehicle(args.speed, args.turn_radius)
    orbit = Orbit(center, args.orbit_radius)
    t0 = time.perf_counter()
    # The ground truth, in float64 from the starts as read (not their float32 rounding), centred
    # on the orbit like the planner (`plan_starts`), so that a translated file gives the same times.
    offset = np.array([center[0], center[1], 0.0])
    exact_t = planning.exact_join(starts - offset, vehicle, Orbit((0.0, 0.0), args.orbit_radius)).time
    n_grid = plan_grid_steps(float(np.max(exact_t)), args.dt)
    b = starts.shape[0]
    if n_grid > PLAN_MAX_STEPS:
        # Centring cannot help a start that is itself far from C: beyond this, float32 times and
        # positions no longer resolve a step (a start at (1e6, 1e6) stored jumps of 229,900 units
        # in 679 MB), so refuse rather than write a wrong trajectory.
        i = int(np.argmax(exact_t))
        raise Refused(
            f"--starts = {args.starts!r}: start {i} ({', '.join(f'{v:.6g}' for v in starts[i])}) joins C "
            f"after {exact_t[i]:.6g} s, a grid of {n_grid:,} steps of --dt {args.dt:g}; at most "
            f"{PLAN_MAX_STEPS:,} steps are planned: use a larger --dt, or starts closer to the orbit"
        )
    # the /plan datasets and the planner's arrays
    check_resources(out.parent, plan_file_bytes(b, n_grid), b * (n_grid + 1) * 96 + 2**26, f"--out = {args.out!r}")
    p = plan_starts(starts, vehicle, orbit, args.dt, n_grid, options=PlannerOptions(method=args.method))
    seconds = time.perf_counter() - t0
    gap = plan_gap(np.asarray(p.time_to_orbit, np.float64), exact_t)
    config = {
        "method": args.method,
        "vehicle": {"speed": args.speed, "turn_radius": args.turn_radius},
        "orbit": {"center": list(center), "radius": args.orbit_radius},
        "dt": args.dt,
        "starts": str(args.starts),
    }
    iters = np.full(b, p.loss_history.shape[-1], np.int32)
    with atomic_h5(out) as fh:
        write_provenance(fh, json.dumps(config, sort_keys=True), 0)
        write_arrays(
            fh.create_group("plan"),
            {
                "x0": starts,
                "controls": p.controls,
                "states": p.states,
                "time_to_orbit": p.time_to_orbit,
                "join_index": p.join_index,
                "final_loss": p.final_loss,
                "iterations": iters,
                "converged": p.converged,
                "knots_controls": p.knots_controls,
                "knots_durations": p.knots_durations,
                "word": np.array([WORDS[w].encode() if w >= 0 else b"" for w in np.asarray(p.word)]),
                "exact_time": exact_t,
                "gap": gap,
            },
            {"dt": args.dt, "method": args.method},
        )
    print(
        f"planned {b} starts with {args.method} in {seconds:.1f} s: converged {np.mean(p.converged):.1%}, "
        f"gap to the exact time median {np.median(gap):.3%}, p95 {np.quantile(gap, 0.95):.3%}; wrote {out}"
    )
    return 0
