"""An output's lock, held by the run until `main` ends it (see `results.output_lock`)."""

from __future__ import annotations

from pathlib import Path

from ..results import OutputBusy, output_lock
from .context import RunContext
from .errors import Refused


def lock(ctx: RunContext, out: Path, shared: bool = False) -> None:
    """Hold the lock of `out` until this run ends; a second run on it is refused at once
    (`shared` for `sweep --cells` jobs, which must not refuse each other)."""
    if ctx.holds_lock(out):
        return
    try:
        ctx.hold(output_lock(out, shared=shared))
    except OutputBusy as err:
        raise Refused(str(err)) from None
    ctx.locked(out)
