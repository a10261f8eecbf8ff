"""`dubins-jax study`: one Monte-Carlo study from a TOML config, streamed into one file; its
finished chunks are kept beside the output until the file is written, so that a stopped study
resumes (`chunks`).

`run_study_into` is shared with `sweep`, which runs one study per cell.  The library's
`study` and `results` are called through their modules, so that a test's stand-in for one of
their functions is the one called."""

from __future__ import annotations

import time

from .. import results
from .. import study as studies
from ..devices import is_writer
from ..disturbances import study_keys
from ..paper import format_table, plan_record
from .bars import bar
from .chunks import ChunkStore, study_identity
from .context import RunContext
from .errors import Refused
from .flags import CHUNK_HELP, int_arg, load_config, process_args, processes, start_processes
from .outputs import config_inputs, output_path
from .plans import plan_checked
from .resources import study_needs


def add_parser(sub, common) -> None:
    p = sub.add_parser("study", help="one Monte-Carlo study from a TOML config")
    p.add_argument("config", help="TOML file")
    p.add_argument("--out", help="results file (default runs/<config name>.h5)")
    p.add_argument("--chunk", type=int_arg("--chunk", 1), help=CHUNK_HELP)
    p.add_argument(
        "--keep-trajectories",
        type=int_arg("--keep-trajectories", 0),
        default=0,
        metavar="K",
        help="also store K full trajectories per controller",
    )
    p.add_argument(
        "--force",
        action="store_true",
        help="replace an existing output, and discard unfinished chunks of a different study kept beside it "
        "(a stopped run of this same study resumes, with or without --force)",
    )
    process_args(p)
    common(p)
    p.set_defaults(run=run)


def run_study_into(
    fh, cfg, progress, keep_trajectories=0, plan=None, plan_steps=None, chunk=None, check=None, store=None
):
    """Plan (unless given; checked, see `plans.plan_checked`), then stream the study's chunks
    into `fh` (None: compute only), counting them on the bar `progress`.  With `store` (a
    `chunks.ChunkStore`), the chunks it holds verified are reused and the others kept in it
    as they are computed."""
    if plan is None:
        plan = studies.nominal_plan(cfg, n_steps=plan_steps)
        check = plan_checked(cfg, plan)
    arrays, attrs = plan_record(plan, cfg.dt, cfg.planner.method, check, cfg=cfg)
    progress.clock_from_now()  # the planning above is not in the rate
    if store is not None:
        chunks = store.chunks(
            cfg,
            plan.reference(),
            study_keys(cfg.seed),
            chunk=chunk,
            keep_trajectories=keep_trajectories,
            progress=progress,
        )
        progress = None  # told by the store, a reused chunk as skipped
    else:
        chunks = studies.iter_chunks(
            cfg, plan.reference(), study_keys(cfg.seed), chunk=chunk, keep_trajectories=keep_trajectories
        )
    if fh is None:
        for ch in chunks:
            if progress is not None:
                progress.update(ch.n)
        return None
    return results.write_study(
        fh,
        cfg.to_json(),
        cfg.seed,
        arrays,
        attrs,
        chunks,
        cfg.groups,
        cfg.samples,
        cfg.n_steps,
        keep_trajectories,
        progress=progress.update if progress is not None else None,
    )


def run(args, ctx: RunContext) -> int:
    cfg, _ = load_config(args)
    if args.keep_trajectories > cfg.samples:
        raise Refused(f"--keep-trajectories = {args.keep_trajectories}: must be ≤ samples = {cfg.samples}")
    out = output_path(args, config_inputs(args.config, [cfg]))
    procs = processes(args)
    disk, memory = study_needs(cfg, args.keep_trajectories, args.chunk)

    start_processes(args, procs)
    n_chunks = len(studies.chunk_ranges(cfg, chunk=args.chunk))
    store = ChunkStore(out, study_identity(cfg, args.keep_trajectories, args.chunk), n_chunks, writer=is_writer())
    if is_writer():
        store.prepare(ctx, args.force, cfg.to_json(), disk, memory)
    t0 = time.perf_counter()
    progress = bar(cfg.samples, args.no_progress or not is_writer(), "study")
    if not is_writer():
        run_study_into(None, cfg, progress, chunk=args.chunk, store=store)
        return 0
    try:
        with results.atomic_h5(out) as fh:
            summaries = run_study_into(fh, cfg, progress, args.keep_trajectories, chunk=args.chunk, store=store)
    except results.WriteFailed as err:  # a full disk: once there is room, a rerun resumes
        if store.kept():
            raise results.WriteFailed(f"{err}; {store.kept()}") from None
        raise
    store.remove()  # the results file is in place: the chunks are in it
    progress.close()
    print(format_table(summaries))
    print(
        f"wrote {out} ({cfg.samples} samples × {len(cfg.controllers)} controllers × "
        f"{cfg.n_steps} steps) in {time.perf_counter() - t0:.1f} s"
    )
    return 0
