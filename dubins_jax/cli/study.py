"""`dubins-jax study`: one Monte-Carlo study from a TOML config, streamed into one file.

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
from .context import RunContext
from .errors import Refused
from .flags import CHUNK_HELP, int_arg, load_config, process_args, processes, start_processes
from .outputs import output_path, prepare_output
from .plans import plan_checked
from .resources import check_resources, study_needs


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
    p.add_argument("--force", action="store_true", help="replace an output made from another config")
    process_args(p)
    common(p)
    p.set_defaults(run=run)


def run_study_into(fh, cfg, progress, keep_trajectories=0, plan=None, plan_steps=None, chunk=None, check=None):
    """Plan (unless given; checked, see `plans.plan_checked`), then stream the study's chunks
    into `fh` (None: compute only), counting them on the bar `progress`."""
    if plan is None:
        plan = studies.nominal_plan(cfg, n_steps=plan_steps)
        check = plan_checked(cfg, plan)
    arrays, attrs = plan_record(plan, cfg.dt, cfg.planner.method, check, cfg=cfg)
    chunks = studies.iter_chunks(
        cfg, plan.reference(), study_keys(cfg.seed), chunk=chunk, keep_trajectories=keep_trajectories
    )
    progress.clock_from_now()  # the planning above is not in the rate
    if fh is None:
        for ch in chunks:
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
        progress=progress.update,
    )


def run(args, ctx: RunContext) -> int:
    cfg, _ = load_config(args)
    if args.keep_trajectories > cfg.samples:
        raise Refused(f"--keep-trajectories = {args.keep_trajectories}: must be ≤ samples = {cfg.samples}")
    out = output_path(args, [("CONFIG", args.config)])
    procs = processes(args)
    disk, memory = study_needs(cfg, args.keep_trajectories, args.chunk)

    start_processes(args, procs)
    if is_writer():
        prepare_output(ctx, out, args.force, cfg.to_json())
        check_resources(out.parent, disk, memory, f"--out = {str(out)!r}")
        ctx.keep(
            f"no results file was written; {str(out)!r} is unchanged"
            if out.exists()
            else f"nothing was written ({str(out)!r} was not created)"
        )
    t0 = time.perf_counter()
    progress = bar(cfg.samples, args.no_progress or not is_writer(), "study")
    if not is_writer():
        run_study_into(None, cfg, progress, chunk=args.chunk)
        return 0
    with results.atomic_h5(out) as fh:
        summaries = run_study_into(fh, cfg, progress, args.keep_trajectories, chunk=args.chunk)
    progress.close()
    print(format_table(summaries))
    print(
        f"wrote {out} ({cfg.samples} samples × {len(cfg.controllers)} controllers × "
        f"{cfg.n_steps} steps) in {time.perf_counter() - t0:.1f} s"
    )
    return 0
