"""What a run will need, checked before any work: disk, the file-size limit and memory."""

from __future__ import annotations

from pathlib import Path

from .. import results, study
from ..devices import rollout_settings
from .errors import Refused


def size_text(n: float) -> str:
    for unit in ("B", "KiB", "MiB", "GiB", "TiB", "PiB"):
        if n < 1024 or unit == "PiB":
            return f"{n:.0f} {unit}" if unit == "B" else f"{n:.1f} {unit}"
        n /= 1024
    raise AssertionError("unreachable: the last unit returns")


def check_resources(folder: Path, disk: int, memory: int, what: str, largest_file: int | None = None) -> None:
    """Refuse, before any work, a run whose results would not fit the free disk space, the
    file-size limit (ulimit -f) or the available memory.  `largest_file`: the largest one file
    of the `disk` bytes, for the file-size limit (default `disk`, one file)."""
    free, limit = results.free_space(folder)
    if disk > free:
        raise Refused(
            f"{what}: the results need about {size_text(disk)} but only {size_text(free)} is free in {str(folder)!r}"
        )
    largest = disk if largest_file is None else largest_file
    if limit is not None and largest > limit:
        raise Refused(
            f"{what}: the results need about {size_text(largest)} but the file-size limit "
            f"(ulimit -f) is {size_text(limit)}"
        )
    avail = results.available_memory()
    if avail is not None and memory > avail:
        raise Refused(
            f"{what}: the run needs about {size_text(memory)} of memory but only {size_text(avail)} is available"
        )


def study_needs(cfg, keep: int = 0, chunk=None):
    """(disk bytes, memory bytes) of one study: its file, and the per-sample arrays that
    the summaries read back plus one chunk of results and kept trajectories."""
    n_c = len(cfg.controllers)
    disk = results.study_bytes(n_c, cfg.samples, cfg.n_steps, keep, study.reference_steps(cfg))
    per_chunk = min(chunk or rollout_settings().chunk, cfg.samples)
    memory = (
        cfg.samples * 8 * 9
        + per_chunk * n_c * 200
        + keep * n_c * (cfg.n_steps + 1) * 32
        + study.reference_steps(cfg) * 64
        + 2**26
    )
    return disk, memory
