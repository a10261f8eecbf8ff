"""`dubins-jax reproduce`: the paper's Section VI as a batched study, its file and figures."""

from __future__ import annotations

import time
from pathlib import Path

from ..config import from_dict, merge, overrides_dict
from ..figures import paper_figures
from ..paper import format_table, run_paper
from ..results import atomic_h5, remove_stale_partials, write_arrays, write_provenance
from .bars import bar
from .context import RunContext
from .flags import figure_args, int_arg
from .locks import lock
from .outputs import figures_into, folder_output, make_folder, remove_on_failure
from .plans import report_plan
from .resources import check_resources, study_needs


def add_parser(sub, common) -> None:
    p = sub.add_parser("reproduce", help="the paper's Section VI as a batched study")
    p.add_argument("--out", default="runs/paper", help="output folder (default runs/paper)")
    p.add_argument("--samples", type=int_arg("--samples", 1), default=4096, help="disturbed starts (default 4096)")
    p.add_argument("--seed", type=int_arg("--seed", 0, 2**32 - 1), default=0, help="root seed (default 0)")
    p.add_argument("--force", action="store_true", help="write into a folder that already holds files")
    figure_args(p)
    common(p)
    p.set_defaults(run=run)


def run(args, ctx: RunContext) -> int:
    cfg = from_dict(merge({"samples": args.samples, "seed": args.seed}, overrides_dict(args.overrides)))
    out = Path(args.out)
    folder_output(out, args.force)
    disk, memory = study_needs(cfg, keep=11)
    memory += cfg.samples * len(cfg.controllers) * 48 * 3  # all samples held, as reproduce does
    make_folder(ctx, out.parent)
    lock(ctx, out)
    folder_output(out, args.force)  # again, now that no other run can write it
    if out.is_dir():
        remove_stale_partials(out / "paper.h5")
    check_resources(out.parent, disk + 64 * 2**20, memory, f"--out = {str(out)!r}")
    ctx.keep(f"nothing was written to {str(out)!r}")

    t0 = time.perf_counter()
    progress_bar = bar(cfg.samples, args.no_progress, "planning")
    # The stage that starts when `run_paper` reports the one that ended: the nominal and the
    # alternate starts run together (one program per controller), then the disturbed starts.
    stages = {
        "plan": "nominal and alternate starts",
        "nominal": "nominal and alternate starts",
        "alternates": "disturbed starts",
        "samples": "disturbed starts",
    }

    def progress(stage, n):
        progress_bar.set_description(stages[stage])
        progress_bar.update(n)

    res = run_paper(cfg, progress, on_plan=lambda check: report_plan(check))
    progress_bar.close()
    make_folder(ctx, out)
    h5 = out / "paper.h5"
    remove_on_failure(ctx, h5)
    with atomic_h5(h5) as fh:
        write_provenance(fh, cfg.to_json(), cfg.seed)
        write_arrays(fh.create_group("plan"), res.plan, res.plan_attrs)
        for c in cfg.controllers:
            write_arrays(fh.create_group(c), res.disturbed[c], res.summaries[c])
            write_arrays(fh.create_group(f"nominal/{c}"), res.nominal[c])
            write_arrays(fh.create_group(f"alternates/{c}"), res.alternates[c])
    figs = figures_into(ctx, out, lambda tmp: paper_figures(h5, tmp, fmt=args.format, dpi=args.dpi), (h5,))
    print(
        f"{cfg.samples} disturbed starts, start sigma {list(cfg.disturbance.start_sigma)}, "
        f"horizon {cfg.horizon} s, dt {cfg.dt}, delta {cfg.delta}"
    )
    print(format_table(res.summaries))
    print(f"wrote {h5} and {len(figs)} figures in {time.perf_counter() - t0:.1f} s")
    return 0
