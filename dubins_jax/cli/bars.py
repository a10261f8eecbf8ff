"""The commands' progress bar."""

from __future__ import annotations

import sys

from ..progress import Progress, can_draw


def bar(total, disable, desc, unit="sample", initial=0):
    """The progress bar on stderr: says "(compiling)" while XLA compiles, and its rate and time
    left leave compilation out (see `progress.Progress`).  Where stderr cannot show a redrawn
    bar (a log file, a pipe, a terminal of 0 columns) it is one line per stage instead."""
    return Progress(
        total=total,
        unit=unit,
        desc=desc,
        disable=disable,
        dynamic_ncols=True,
        unit_scale=unit != "sample",
        initial=initial,
        file=sys.stderr,
        lines=not can_draw(sys.stderr),
    )
