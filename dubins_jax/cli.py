"""Command line: `dubins-jax reproduce` (also `python -m dubins_jax`).

Bad input (a flag, a config value) is reported as one line naming the field, the value
and what is allowed, with exit status 2, before any work starts and before any file
is written.
"""
from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

from .config import ConfigError, from_dict, with_overrides


class _Parser(argparse.ArgumentParser):
    """argparse, but a usage error is one line and exit status 2."""

    def error(self, message):
        self.exit(2, f"{self.prog}: error: {message}\n")


def _positive_int(name):
    def conv(text):
        try:
            v = int(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"{name} = {text!r}: must be an integer > 0") from None
        if v <= 0:
            raise argparse.ArgumentTypeError(f"{name} = {v}: must be an integer > 0")
        return v
    return conv


def _nonneg_int(name):
    def conv(text):
        try:
            v = int(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"{name} = {text!r}: must be an integer ≥ 0") from None
        if v < 0:
            raise argparse.ArgumentTypeError(f"{name} = {v}: must be an integer ≥ 0")
        return v
    return conv


def build_parser() -> argparse.ArgumentParser:
    parser = _Parser(prog="dubins-jax", description=__doc__.splitlines()[0])
    sub = parser.add_subparsers(dest="command", required=True, parser_class=_Parser)
    rep = sub.add_parser("reproduce", help="the paper's Section VI as a batched study")
    rep.add_argument("--out", default="runs/paper", help="output folder (default runs/paper)")
    rep.add_argument("--samples", type=_positive_int("--samples"), default=4096,
                     help="disturbed starts (default 4096)")
    rep.add_argument("--seed", type=_nonneg_int("--seed"), default=0, help="root seed (default 0)")
    rep.add_argument("--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE",
                     help="override a config key, e.g. --set vehicle.turn_radius=1.5 (TOML value)")
    rep.add_argument("--no-progress", action="store_true", help="no progress bar")
    return parser


def _fail(message: str) -> int:
    print(f"dubins-jax: error: {message}", file=sys.stderr)
    return 2


def cmd_reproduce(args) -> int:
    try:
        cfg = with_overrides(from_dict({"samples": args.samples, "seed": args.seed}), args.overrides)
    except ConfigError as err:
        return _fail(str(err))
    out = Path(args.out)
    if out.exists() and not out.is_dir():
        return _fail(f"--out = {str(out)!r}: exists and is not a folder")

    # Heavy imports only after the input is known to be good.
    from tqdm import tqdm

    from .figures import paper_figures
    from .paper import format_table, run_paper
    from .results import atomic_h5, write_arrays, write_provenance

    t0 = time.perf_counter()
    total = cfg.samples * len(cfg.controllers)
    bar = tqdm(total=total, unit="sample", desc="planning", disable=args.no_progress,
               dynamic_ncols=True)

    def progress(stage, n):
        bar.set_description({"plan": "nominal runs", "nominal": "alternate starts",
                             "alternates": "disturbed starts", "samples": "disturbed starts"}[stage])
        bar.update(n)

    res = run_paper(cfg, progress)
    bar.close()
    out.mkdir(parents=True, exist_ok=True)
    h5 = out / "paper.h5"
    with atomic_h5(h5) as fh:
        write_provenance(fh, cfg.to_json(), cfg.seed)
        write_arrays(fh.create_group("plan"), res.plan, res.plan_attrs)
        for c in cfg.controllers:
            write_arrays(fh.create_group(c), res.disturbed[c], res.summaries[c])
            write_arrays(fh.create_group(f"nominal/{c}"), res.nominal[c])
            write_arrays(fh.create_group(f"alternates/{c}"), res.alternates[c])
    figs = paper_figures(h5, out)
    print(f"plan: time to orbit {res.plan_attrs['time_to_orbit']:.4f} s "
          f"(exact minimum 8.6895 for the paper's start), converged={res.plan_attrs['converged']}")
    print(f"{cfg.samples} disturbed starts, start sigma {list(cfg.disturbance.start_sigma)}, "
          f"horizon {cfg.horizon} s, dt {cfg.dt}, delta {cfg.delta}")
    print(format_table(res.summaries))
    print(f"wrote {h5} and {len(figs)} figures in {time.perf_counter() - t0:.1f} s")
    return 0


def main(argv=None) -> int:
    args = build_parser().parse_args(argv)
    return {"reproduce": cmd_reproduce}[args.command](args)


if __name__ == "__main__":
    sys.exit(main())
