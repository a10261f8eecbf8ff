"""`dubins-jax sweep`: a Cartesian grid of studies, one cell at a time into a work folder
(resumable; `--cells I/N` jobs share it), then assembled into one file."""

from __future__ import annotations

import json
import sys
import time

import h5py
import numpy as np

from .. import study as studies
from ..devices import from_writer, is_writer
from ..paper import format_cell
from ..provenance import describe_sweep
from ..results import WriteFailed, atomic_h5, remove_stale_partials, write_provenance
from ..sweep import WorkDir, cell_configs, make_grid, read_cell_summaries, share, summary_table, sweep_identity
from . import study as study_command
from .bars import bar
from .context import RunContext
from .errors import Refused
from .flags import CHUNK_HELP, cells_arg, int_arg, load_config, process_args, processes, start_processes
from .locks import lock
from .outputs import check_existing, config_inputs, make_folder, output_path, writable_folder
from .plans import plan_checked
from .resources import check_resources, study_needs


def add_parser(sub, common) -> None:
    p = sub.add_parser("sweep", help="a Cartesian grid of studies, resumable")
    p.add_argument("config", help="TOML file (may hold a [grid] table)")
    p.add_argument(
        "--grid",
        action="append",
        default=[],
        metavar="KEY=V1,V2,...",
        help="a grid axis; repeat it for several axes, "
        "e.g. --grid vehicle.turn_radius=0.5,1,2 --grid tracker.lookahead=0,5",
    )
    p.add_argument("--out", help="results file (default runs/<config name>.h5)")
    p.add_argument("--chunk", type=int_arg("--chunk", 1), help=CHUNK_HELP)
    p.add_argument(
        "--force", action="store_true", help="recompute from scratch: replace the output and discard unfinished work"
    )
    p.add_argument(
        "--cells",
        type=cells_arg,
        metavar="I/N",
        help="one of N independent jobs (e.g. a SLURM array task): compute only the cells k "
        "(from 0) with k mod N = I into the shared work folder, and do not assemble; a plain "
        "sweep then assembles them (and computes any still missing)",
    )
    process_args(p)
    common(p)
    p.set_defaults(run=run)


def run(args, ctx: RunContext) -> int:
    base, file_grid = load_config(args, allow_grid=True)
    grid = make_grid(file_grid, args.grid)
    configs = cell_configs(base, grid)
    n_cells = len(configs)
    job = args.cells  # (I, N) of `--cells I/N`, or None for a plain sweep
    out = output_path(args, config_inputs(args.config, configs))
    work = WorkDir.for_output(out)
    if job and args.force:
        raise Refused(
            f"--force: not with --cells (a job would discard the cells of the others); to start "
            f"afresh, remove {str(work.path)!r} (and {str(out)!r}) before the jobs start"
        )
    identity = sweep_identity(base, grid)
    procs = processes(args)

    start_processes(args, procs)
    # Process 0 alone looks at the files, locks and removes; the others follow its decisions.
    writer = is_writer()

    def other_sweep():
        how = "remove it, or run a plain sweep with --force" if job else "pass --force to discard it"
        return Refused(f"--out = {str(out)!r}: unfinished work of a different sweep is in {str(work.path)!r}; {how}")

    complete = False
    if writer:
        if out.parent.exists():
            lock(ctx, out, shared=job is not None)
        complete = check_existing(out, identity, args.force) and not args.force
        old = work.identity()
        if not complete and old is not None and old != identity and not args.force:
            raise other_sweep()
        if args.force:
            work.remove()
    if from_writer(np.array(complete)):
        if writer:
            print(f"{out} is already complete for this sweep; nothing to do (--force recomputes it)")
        return 0

    mine = share(n_cells, *job) if job else list(range(n_cells))
    who = f"job {job[0]}/{job[1]}" if job else "sweep"

    def cell_name(i):
        return f"cell {i + 1}/{n_cells} ({work.cell_path(i).name})"

    def verified(i, action):
        """Whether cell i is present and verified; a damaged one is removed, with one line."""
        if not work.cell_path(i).exists():
            return False
        reason = work.check(i, configs[i].to_json())
        if reason is None:
            return True
        work.discard(i)
        print(f"dubins-jax: {cell_name(i)} {reason}; {action}", file=sys.stderr, flush=True)
        return False

    finished = np.zeros(n_cells, bool)
    if writer:
        make_folder(ctx, out.parent)  # removed again if the run fails (and empty)
        writable_folder(out.parent, "--out", out)
        lock(ctx, out, shared=job is not None)
        if work.path.exists():
            remove_stale_partials(work.path / "x", any_name=True)
            for i in mine:  # each under its lock: another job may be writing it
                with work.cell_lock(i):
                    finished[i] = verified(i, "recomputing it")
        cell_disk = [study_needs(c, chunk=args.chunk)[0] for c in configs]
        # The cells still to compute, then (a plain sweep) the assembled file while every
        # cell is on disk.
        disk = sum(cell_disk[i] for i in mine if not finished[i]) + (0 if job else sum(cell_disk))
        memory = max(study_needs(configs[i], chunk=args.chunk)[1] for i in mine) if mine else 0
        check_resources(out.parent, disk, memory, f"--out = {str(out)!r}")
        if not work.path.exists() and not job:
            # a run that fails before its first cell leaves no work folder (not a job's: the
            # folder is shared with the other jobs)
            ctx.on_failure(lambda: work.remove() if not work.done(n_cells) else None)
        if work.start(identity) != identity:  # a job of another sweep started it just now
            raise other_sweep()
    done = set(np.nonzero(from_writer(finished))[0].tolist())
    todo = [i for i in mine if i not in done]

    def kept():
        n = len(work.done(n_cells)) if work.path.exists() else 0
        return (
            f"{n} of {n_cells} cells are finished and kept in {str(work.path)!r}; run the same command again to resume"
        )

    ctx.keep_from(kept)
    t0 = time.perf_counter()
    if job:
        print(
            f"{who}: its share is cells {', '.join(str(i + 1) for i in mine) or '(none)'} of {n_cells} "
            f"(cell k + 1 for every k with k mod {job[1]} = {job[0]}); {len(mine) - len(todo)} already done",
            flush=True,
        )
    # The bar counts sample-steps: cells may differ in horizon, and the time left is the
    # sample-steps left over the rate of the cells so far (compilation left out).
    total = sum(configs[i].samples * configs[i].n_steps for i in mine)
    progress = bar(
        total,
        args.no_progress or not writer,
        f"{who} ({len(mine) - len(todo)}/{len(mine)} cells done)",
        unit="sample-step",
        initial=sum(configs[i].samples * configs[i].n_steps for i in mine if i in done),
    )
    # One reference length for the whole sweep, so that plans of equal cells are equal
    # whichever job computes them.
    max_k = max(c.tracker.lookahead for c in configs)
    plans, checks, keys = {}, {}, {}

    def plan_key(cfg):
        return json.dumps(
            [cfg.to_dict()[k] for k in ("vehicle", "orbit", "start", "planner")]
            + [cfg.dt, cfg.horizon, cfg.tracker.window]
        )

    # Every plan first, each checked, so that a failed plan stops the sweep before any cell.
    for i in todo:
        cfg = configs[i]
        keys[i] = plan_key(cfg)
        if keys[i] not in plans:
            plans[keys[i]] = studies.nominal_plan(cfg, n_steps=studies.reference_steps(cfg, max_k))
            label = "plan" if n_cells == 1 else f"plan of cell {i + 1}/{n_cells}"
            checks[keys[i]] = plan_checked(cfg, plans[keys[i]], label)
    computed = 0
    for i in todo:
        cfg = configs[i]
        progress.set_description(f"{who} cell {i + 1}/{n_cells}")
        steps = progress.per(cfg.n_steps)
        if not writer:
            study_command.run_study_into(None, cfg, steps, plan=plans[keys[i]], chunk=args.chunk, check=checks[keys[i]])
            continue
        with work.cell_lock(i):
            if job and work.check(i, cfg.to_json()) is None:  # another job (with an overlapping share) made it
                progress.skip(cfg.samples * cfg.n_steps)
                continue
            with work.write_cell(i) as fh:
                study_command.run_study_into(
                    fh, cfg, steps, plan=plans[keys[i]], chunk=args.chunk, check=checks[keys[i]]
                )
            computed += 1
    progress.close()
    if not writer:
        return 0
    if job:
        n = len(work.done(n_cells))
        print(
            f"{who}: computed {computed} cells in {time.perf_counter() - t0:.1f} s; {n} of {n_cells} cells "
            f"are in {str(work.path)!r}"
            + (
                "; run the same sweep without --cells to assemble " + repr(str(out))
                if n == n_cells
                else "; the other jobs compute the rest, then a plain sweep assembles them"
            )
        )
        return 0

    # Every cell checked again just before the assembly: an unverified cell is never assembled.
    for i in range(n_cells):
        reason = work.check(i, configs[i].to_json())
        if reason is not None:
            work.discard(i)
            raise WriteFailed(
                f"{cell_name(i)} {reason} just before the assembly; it was removed and "
                f"{str(out)!r} was not written; run the same command again to recompute it"
            )
    cells = grid.cells()
    summaries = [read_cell_summaries(work.cell_path(i), configs[i].groups) for i in range(n_cells)]
    ctx.keep_from(
        lambda: (
            f"every cell is kept in {str(work.path)!r}; {str(out)!r} was not "
            "written; run the same command again to assemble it"
        )
    )
    with atomic_h5(out) as fh:
        write_provenance(fh, base.to_json(), base.seed)
        fh.attrs["grid"] = grid.to_json()
        fh.attrs["identity"] = identity
        for i in range(n_cells):
            g = fh.create_group(f"cells/{i}")
            with h5py.File(work.cell_path(i), "r") as src:
                for name in src:
                    src.copy(src[name], g, name=name)
                g.attrs["config"] = src.attrs["config"]
            for k, v in cells[i].items():
                g.attrs[k] = v
        fh.create_dataset("summary", data=summary_table(grid, summaries))
        describe_sweep(fh, grid.keys, grid.values)
    work.remove()
    print(sweep_table(grid, cells, summaries))
    print(f"wrote {out} ({n_cells} cells) in {time.perf_counter() - t0:.1f} s")
    return 0


def sweep_table(grid, cells, summaries) -> str:
    """The table a sweep prints: one row per cell and controller, every row with the header's
    column boundaries (`paper.format_cell`; the grid values' and names' columns as wide as
    their widest)."""
    keys = list(grid.keys)
    names = [c for summ in summaries for c in summ]
    widths = [max([22, len(k) + 1, *(len(f"{cell[k]!s}") + 1 for cell in cells)]) for k in keys]
    name_width = max([12, *(len(c) + 1 for c in names)])
    head = (
        "".join(f"{k:>{w}}" for k, w in zip(keys, widths)) + f"{'controller':>{name_width}}{'captured':>10}"
        f"{'t_reach med':>13}{'cost med':>10}{'err med':>10}{'lag med':>10}"
    )
    lines = [head, "-" * len(head)]
    for cell, summ in zip(cells, summaries):
        for c, s in summ.items():
            lines.append(
                "".join(f"{cell[k]!s:>{w}}" for k, w in zip(keys, widths)) + f"{c:>{name_width}}"
                f"{format_cell('{:.1%}', s['captured_rate'], 10)}{format_cell('{:.2f}', s['t_reach_median'], 13)}"
                f"{format_cell('{:.3f}', s['control_cost_median'], 10)}"
                f"{format_cell('{:.3f}', s['final_error_median'], 10)}"
                f"{format_cell('{:.3f}', s['lag_median'], 10)}"
            )
    return "\n".join(lines)
