"""The commands' progress bar."""

from __future__ import annotations

from ..progress import Progress


def bar(total, disable, desc, unit="sample", initial=0):
    """The progress bar: says "(compiling)" while XLA compiles, and its rate and time left
    leave compilation out (see `progress.Progress`)."""
    return Progress(
        total=total,
        unit=unit,
        desc=desc,
        disable=disable,
        dynamic_ncols=True,
        unit_scale=unit != "sample",
        initial=initial,
    )
