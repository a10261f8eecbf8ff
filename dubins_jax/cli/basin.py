"""`dubins-jax basin`: basin-of-capture maps over a grid of starts, streamed into one file.

The grid is the config's `[basin]` table (`config.basin`); the maps are computed by
`basins.basin_chunks` and written by `results.write_basin`.  Like `study`, the output is
checked before any work, never replaced without --force, written through a temporary name,
and its finished chunks are kept beside it (`chunks.ChunkStore`) so that a stopped run resumes.
"""

from __future__ import annotations

import json
import math
import time

from .. import basins, results
from ..closed_loop import dummy_reference
from ..config import MAX_STARTS, load_basin
from ..devices import is_writer
from ..study import controller_of
from .bars import bar
from .chunks import ChunkStore, study_identity
from .context import RunContext
from .errors import Refused
from .flags import int_arg
from .outputs import config_inputs, output_path


def add_parser(sub, common) -> None:
    p = sub.add_parser("basin", help="basin-of-capture maps: every controller from every start of a grid")
    p.add_argument("config", help="TOML file with a [basin] table (x, y, theta = [lo, hi, n], repeats)")
    p.add_argument("--out", help="results file (default runs/<config name>.h5)")
    p.add_argument(
        "--chunk",
        type=int_arg("--chunk", 1),
        help=f"grid points per batch (default {basins.DEFAULT_POINTS} / repeats, at most "
        f"{basins.DEFAULT_TRACKED_POINTS} with a plan-following controller); speed and memory only",
    )
    p.add_argument(
        "--force-size",
        action="store_true",
        help=f"run a grid of more than {MAX_STARTS:,} starts (grid points × repeats)",
    )
    p.add_argument(
        "--force",
        action="store_true",
        help="replace an existing output, and discard unfinished chunks of a different run kept beside it",
    )
    common(p)
    p.set_defaults(run=run)


def basin_identity(cfg, grid, points: int) -> str:
    """What makes two runs' chunks interchangeable: a study's identity (`study_identity`) with
    the grid and the points per chunk."""
    record = json.loads(study_identity(cfg))
    record["chunk"] = int(points)
    record["basin"] = grid.to_dict()
    return json.dumps(record, sort_keys=True)


def _table(summaries: dict) -> str:
    """The summary of every controller, one row each ("—" where T* was not computed)."""

    def pct(v):
        return f"{v:>9.1%}" if math.isfinite(v) else f"{'—':>9}"

    rows = [f"{'controller':<14} {'captured':>9} {'reached':>9} {'≤1.1·T*':>9} {'median t/T*':>12}"]
    for c, s in summaries.items():
        ratio = s["median_time_ratio"]
        rows.append(
            f"{c:<14} {pct(s['captured'])} {pct(s['reached'])} {pct(s['within_10pct'])} "
            + (f"{ratio:>12.3f}" if math.isfinite(ratio) else f"{'—':>12}")
        )
    return "\n".join(rows)


def run(args, ctx: RunContext) -> int:
    cfg, grid = load_basin(args.config, overrides=args.overrides, force_size=args.force_size)
    out = output_path(args, config_inputs(args.config, [cfg]))
    points = args.chunk or basins.default_points([controller_of(cfg, c) for c in cfg.controllers], grid.repeats)
    ranges = basins.point_ranges(grid.n_points, points)
    identity = basin_identity(cfg, grid, points)
    n_maps = len(cfg.controllers) * len(results.BASIN_MAPS) + 2
    disk = grid.n_points * 4 * n_maps + 2**20 * (1 + len(cfg.controllers))
    memory = grid.n_points * 8 * 2 + points * grid.repeats * 400 + 2**27
    store = ChunkStore(out, identity, len(ranges), writer=is_writer())
    store.prepare(ctx, args.force, identity, disk, memory)
    t0 = time.perf_counter()
    progress = bar(grid.n_points, args.no_progress, "basin")
    axes = {"theta": grid.axis("theta"), "y": grid.axis("y"), "x": grid.axis("x")}
    chunks = store.chunks(
        cfg,
        dummy_reference(),
        None,
        ranges=ranges,
        compute=lambda skip: basins.basin_chunks(cfg, grid, chunk=points, skip=skip),
        progress=progress,
    )
    basin_json = json.dumps(grid.to_dict(), sort_keys=True)
    try:
        with results.atomic_h5(out) as fh:
            summaries = results.write_basin(
                fh, cfg.to_json(), cfg.seed, identity, axes, cfg.groups, chunks, basins.summarize_maps
            )
            fh.attrs["basin"] = basin_json
            fh.attrs["repeats"] = int(grid.repeats)
            fh.attrs["n_steps"] = int(cfg.n_steps)
    except results.WriteFailed as err:
        if store.kept():
            raise results.WriteFailed(f"{err}; {store.kept()}") from None
        raise
    store.remove()
    progress.close()
    print(_table(summaries))
    print(
        f"wrote {out} ({grid.shape[2]} × {grid.shape[1]} × {grid.shape[0]} points × {grid.repeats} repeats × "
        f"{len(cfg.controllers)} controllers × {cfg.n_steps} steps) in {time.perf_counter() - t0:.1f} s"
    )
    return 0


def refuse_diff(text: str, groups) -> tuple[str, str]:
    """`--diff A,B` of `plot`: two controller groups of the file."""
    a, _, b = text.partition(",")
    if not a or not b or "," in b:
        raise Refused(f"--diff = {text!r}: expected two controllers A,B, e.g. --diff clf,mclf")
    for name in (a, b):
        if name not in groups:
            raise Refused(f"--diff = {text!r}: {name!r} is not a controller of the file ({', '.join(groups)})")
    return a, b
