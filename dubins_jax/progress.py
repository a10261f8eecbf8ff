"""The command line's progress bar: says when it is compiling, and leaves compilation out of
its rate and time left.

On a CPU the first chunk of a study can spend most of its wall time in XLA compilation (39 of
48 s of `reproduce`), and a sweep compiles again for cells with other static settings.  A plain
tqdm bar then reads `0/4096 [?sample/s]` for as long as it compiles, and after the first sweep
cell divides the remaining work by a rate that includes the compilation (35 times too long).

`Progress` is a tqdm bar that listens to JAX's compile events (`jax.monitoring`): between the
end of a lowering and the end of its XLA compilation (or persistent-cache load) the description
gets " (compiling)"; the seconds spent lowering and compiling during each update's interval are
subtracted from it, so the rate (and the time left) is work per second of computation only.  Work
is counted in whatever unit the caller updates with: samples for a study, sample-steps
(samples × steps) for a sweep, whose cells may have different horizons.

A bar redraws itself with carriage returns, which only a terminal of known width can show: in a
log file they pile up into one long line of fragments, and in a terminal that reports 0 columns
(a pseudo-terminal nobody sized, as some CI runners and `script` give) tqdm draws an empty bar.
There (`can_draw(stream)` is False) `Progress(lines=True)` draws nothing and writes one plain
line when each stage ends (a change of description, or the close): the stage, the work it did
and its seconds, with the compile seconds among them.

This is the terminal edge of the package (it reads clocks and writes to stderr); nothing in the
computing modules uses it.
"""

from __future__ import annotations

import os
import sys
import threading
import time
import weakref

import jax.monitoring
from tqdm import tqdm

# jax._src.dispatch's event names (strings, so that importing this module does not import jax)
_LOWERED = "/jax/core/compile/jaxpr_to_mlir_module_duration"  # fires when a lowering ends: XLA compiles next
_COMPILED = "/jax/core/compile/backend_compile_duration"  # fires when the compile (or cache load) ends
_BARS: weakref.WeakSet[Progress] = weakref.WeakSet()  # the open bars
_LOCK = threading.Lock()
_LISTENING: list = []


def _on_duration(event, seconds, **_):
    if event not in (_LOWERED, _COMPILED):
        return
    for bar in list(_BARS):
        try:
            bar._compile_event(event, seconds)
        except Exception:  # a progress bar must never fail a compilation
            pass


def _listen():
    with _LOCK:
        if not _LISTENING:
            jax.monitoring.register_event_duration_secs_listener(_on_duration)
            _LISTENING.append(_on_duration)


def can_draw(stream) -> bool:
    """Whether a redrawn bar shows on `stream`: a terminal that reports a width of at least one
    column (a pseudo-terminal nobody sized reports 0; a file or a pipe is no terminal)."""
    try:
        if not stream.isatty():
            return False
        return os.get_terminal_size(stream.fileno()).columns > 0
    except (AttributeError, ValueError, OSError):  # closed, no file descriptor, or not a terminal
        return False


class Progress(tqdm):
    """A tqdm bar whose description says "(compiling)" while XLA compiles and whose rate is work
    per second of computation (compile time left out).

    Args:
        total: the work to do (samples, or sample-steps for a sweep).
        desc: the description (`set_description` changes it; " (compiling)" is added while
            compiling).
        initial: work already done before this run (a resumed sweep's finished cells): shown,
            never counted in the rate.
        lines: no bar; one line per stage on `file` (stderr by default) when the stage ends,
            "STAGE: N UNITs in S s (C s compiling)".  For a stream where `can_draw` is False.
        Other keyword arguments go to tqdm.

    Example:
        >>> bar = Progress(total=4096, desc="study", disable=True)
        >>> bar.update(1024)  # a chunk of 1,024 samples finished
        >>> bar.close()
    """

    def __init__(self, *args, desc="", lines=False, **kwargs):
        self._label = desc
        self._lines = None  # the stream of the one-line-per-stage output, when there is one
        if lines and not kwargs.get("disable", False):
            self._lines = kwargs.pop("file", None) or sys.stderr
            kwargs["disable"] = True  # tqdm draws nothing; `_end_stage` writes the lines
        self._unit = kwargs.get("unit", "it")
        self._stage_n = 0
        self._stage_compile_s = 0.0
        self._stage_since = time.perf_counter()
        self._compiling = False
        self._work = 0.0  # work counted in the rate
        self._busy = 0.0  # seconds of computation behind it (wall time less compile time)
        self._compile_s = 0.0  # compile seconds since the last update
        self._since = time.perf_counter()
        super().__init__(*args, desc=desc, **kwargs)
        _listen()  # a disabled bar too: its `rate` leaves compilation out all the same
        _BARS.add(self)

    # -- what JAX says
    def _compile_event(self, event, seconds):
        self._compile_s += seconds
        self._stage_compile_s += seconds
        compiling = event == _LOWERED
        if compiling != self._compiling:
            self._compiling = compiling
            self._show()

    @property
    def description(self) -> str:
        """What the bar says now: the caller's description, and " (compiling)" while XLA compiles."""
        return self._label + (" (compiling)" if self._compiling else "")

    def _show(self, refresh=True):
        if not self.disable:
            super().set_description(self.description, refresh=refresh)

    # -- what the caller says
    def set_description(self, desc=None, refresh=True):
        if (desc or "") != self._label:
            self._end_stage()
        self._label = desc or ""
        self._show(refresh)

    def _end_stage(self):
        """In line mode, the line of the stage that ends now; then a new stage starts."""
        now = time.perf_counter()
        if self._lines is not None:
            compiling = f" ({self._stage_compile_s:.1f} s compiling)" if self._stage_compile_s >= 0.05 else ""
            work = f"{self._stage_n:,} {self._unit}s in " if self._stage_n else ""
            try:
                print(f"{self._label}: {work}{now - self._stage_since:.1f} s{compiling}", file=self._lines, flush=True)
            except (OSError, ValueError):  # a closed or broken stream must not fail the run
                self._lines = None
        self._stage_n, self._stage_compile_s, self._stage_since = 0, 0.0, now

    def update(self, n=1):
        """`n` more units of work done since the last update (or since the bar was made)."""
        now = time.perf_counter()
        busy = now - self._since - self._compile_s
        if n > 0 and busy > 0:
            self._work += n
            self._busy += busy
        self._since, self._compile_s = now, 0.0
        self._stage_n += n
        return super().update(n)

    def clock_from_now(self):
        """Time the work from now: what ran since the last update (planning) is not in the rate."""
        self._since, self._compile_s = time.perf_counter(), 0.0

    def per(self, units: int) -> _Scaled:
        """A view whose `update(n)` counts n × `units` (a sweep cell's samples as sample-steps)."""
        return _Scaled(self, units)

    def skip(self, n):
        """`n` units of work that took no computation here (done by another job): shown, not
        counted in the rate."""
        self._since, self._compile_s = time.perf_counter(), 0.0
        self._stage_n += n
        return super().update(n)

    @property
    def format_dict(self):
        d = super().format_dict
        # 0 (shown as "?") until some work ran: never a rate that includes compilation
        d["rate"] = self._work / self._busy if self._busy > 0 else 0.0
        return d

    @property
    def rate(self):
        """Work per second of computation so far (None before any)."""
        return self._work / self._busy if self._busy > 0 else None

    def close(self):
        _BARS.discard(self)
        if self._lines is not None:
            self._end_stage()
            self._lines = None  # closed: a second close (tqdm's __del__) writes nothing
        super().close()

    def __del__(self):
        # A bar never closed belongs to a run that failed or was interrupted: no line saying how
        # long its last stage took, after the line that says why it stopped.
        self._lines = None
        super().__del__()


class _Scaled:
    def __init__(self, bar, units):
        self.bar, self.units = bar, units

    def update(self, n=1):
        return self.bar.update(n * self.units)

    def clock_from_now(self):
        self.bar.clock_from_now()


__all__ = ["Progress", "can_draw"]
