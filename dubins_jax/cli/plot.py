"""`dubins-jax plot`: the figures of a results file (reproduce, study, sweep, tune, falsify,
failure), drawn from the file alone."""

from __future__ import annotations

import errno
import json
from pathlib import Path

import h5py

from ..basin_figures import basin_figures, is_basin_file
from ..figures import plot_file
from .basin import refuse_diff
from .context import RunContext
from .errors import Refused, one_line
from .flags import figure_args
from .locks import lock
from .outputs import figures_into, folder_output, make_folder


def add_parser(sub, common) -> None:
    p = sub.add_parser("plot", help="figures from a results file")
    p.add_argument("file", help="a results file written by reproduce, study or sweep")
    p.add_argument("--out", help="output folder (default: next to the file, <name>_figures)")
    p.add_argument("--force", action="store_true", help="write into a folder that already holds files")
    p.add_argument("--diff", metavar="A,B", help="a basin file: also the map of A's capture probability minus B's")
    figure_args(p)
    p.set_defaults(run=run)


def plottable(path: Path, text: str) -> None:
    """Refuse a file `plot` cannot draw: not HDF5, not ours, a `plan` file, or missing the
    groups its config names (a truncated or damaged file)."""
    try:
        with h5py.File(path, "r") as fh:
            if "config" not in fh.attrs:
                raise Refused(f"FILE = {text!r}: not a dubins-jax results file (no config attribute)")
            try:
                cfg = json.loads(fh.attrs["config"])
            except (TypeError, ValueError):
                raise Refused(f"FILE = {text!r}: its config attribute is not JSON; the file is damaged") from None
            if fh.attrs.get("kind") in ("falsify", "failure"):  # their figures read these
                for g in ("falsify/states", "failure/g"):
                    if g.split("/")[0] in fh:
                        fh[g][()]
                return
            if is_basin_file(fh):  # `dubins-jax basin`: its figures read these
                for c in cfg["controllers"]:
                    fh[c.rpartition(":")[2]]["captured"][()]
                fh["t_star"][()]
                return
            if fh.attrs.get("kind") == "tune":  # `dubins-jax tune`: its figure reads these
                for g in ("gradient/rollouts", "random_search/best_so_far", "validation/tuned/values"):
                    fh[g][()]
                return
            if "cells" in fh:
                groups = [f"cells/{i}" for i in range(len(fh["cells"]))]
                if not groups or "summary" not in fh:
                    raise Refused(f"FILE = {text!r}: a sweep file without cells or summary; it is incomplete")
                names = [
                    (g, c.rpartition(":")[2]) for g in groups for c in json.loads(fh[g].attrs["config"])["controllers"]
                ]
            elif isinstance(cfg, dict) and "controllers" in cfg:
                names = [("", c.rpartition(":")[2]) for c in cfg["controllers"]]
            elif "plan" in fh:
                raise Refused(
                    f"FILE = {text!r}: is a `dubins-jax plan` file; plot draws the files of reproduce, study and sweep"
                )
            else:
                raise Refused(f"FILE = {text!r}: not a results file of reproduce, study or sweep")
            for g, c in names:
                grp = fh[g] if g else fh
                if c not in grp or "final_error" not in grp[c]:
                    raise Refused(
                        f"FILE = {text!r}: group {(g + '/' + c).lstrip('/')!r} is missing or "
                        "incomplete; the file is damaged"
                    )
                grp[c]["final_error"][()]  # reads the data: a truncated file fails here
    except (OSError, KeyError, ValueError, TypeError, RuntimeError) as err:  # RuntimeError: HDF5 on damaged bytes
        raise Refused(f"FILE = {text!r}: cannot be read as a results file ({one_line(err)})") from None


#: the errors of a write that name no file (matplotlib's savefig writes through an open handle)
WRITE_ERRNOS = frozenset({errno.ENOSPC, errno.EFBIG, errno.EDQUOT, errno.EROFS, errno.EACCES, errno.EPERM})


def run(args, ctx: RunContext) -> int:
    path = Path(args.file)
    plottable(path, args.file)
    with h5py.File(path, "r") as fh:
        basin = is_basin_file(fh)
        groups = [c.rpartition(":")[2] for c in json.loads(fh.attrs["config"])["controllers"]]
    if args.diff and not basin:
        raise Refused(f"--diff = {args.diff!r}: only for a basin file (`dubins-jax basin`); {args.file!r} is not one")
    diff = refuse_diff(args.diff, groups) if args.diff else None
    out = Path(args.out) if args.out else path.with_name(path.stem + "_figures")
    folder_output(out, args.force)
    make_folder(ctx, out.parent)
    lock(ctx, out)
    folder_output(out, args.force)
    ctx.keep(f"no figures were written to {str(out)!r}")

    def draw(tmp):
        try:
            if basin:
                return basin_figures(path, tmp, args.format, args.dpi, diff=diff)
            return plot_file(path, tmp, args.format, args.dpi)
        except OSError as err:
            if str(getattr(err, "filename", "") or "").startswith(str(tmp)) or err.errno in WRITE_ERRNOS:
                # writing a figure failed (a full disk or a file-size limit names no file): a
                # write error naming the output, not a fault of the input, which was read whole
                raise
            raise Refused(
                f"FILE = {args.file!r}: cannot be drawn ({one_line(err)}); the file is damaged or incomplete"
            ) from None
        except (KeyError, ValueError, TypeError, IndexError, RuntimeError) as err:
            raise Refused(
                f"FILE = {args.file!r}: cannot be drawn ({one_line(err)}); the file is damaged or incomplete"
            ) from None

    written = figures_into(ctx, out, draw, (path,))
    print(f"wrote {len(written)} figures to {out}")
    return 0
