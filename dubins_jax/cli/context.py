"""`RunContext`: what one run of a command holds until `main` ends it.

The locks and clean-ups of the run (released, and the clean-ups run only if the run failed,
when `main` leaves the context whatever happens), and what an interrupt leaves behind (the
line `main` prints after "interrupted;").  `main` makes one for each run and passes it to
the command; nothing outside the `cli` package sees it.

Stdlib only: `main` imports it before the library (see `signals`)."""

from __future__ import annotations

import contextlib
import os


class RunContext:
    def __init__(self) -> None:
        self.failed = True  # until the command returns
        self._kept = "nothing was written"
        self._kept_fn = None
        self._locked: set[str] = set()
        self._stack = contextlib.ExitStack()

    def __enter__(self) -> RunContext:
        self._stack.__enter__()
        return self

    def __exit__(self, *exc) -> bool | None:
        return self._stack.__exit__(*exc)

    def succeeded(self) -> None:
        """The command returned: the clean-ups registered by `on_failure` are not run."""
        self.failed = False

    # ------------------------------------------------------------ what an interrupt keeps

    def keep(self, message: str) -> None:
        """What an interrupt from now on leaves behind (the end of the line `main` prints)."""
        self._kept = message

    def keep_from(self, fn) -> None:
        """As `keep`, but the message is `fn()`, asked once the clean-ups are done."""
        self._kept_fn = fn

    @property
    def kept(self) -> str:
        return self._kept_fn() if self._kept_fn is not None else self._kept

    # ------------------------------------------------------------ locks and clean-ups

    def hold(self, cm):
        """Enter the context manager `cm` until the run ends (a lock)."""
        return self._stack.enter_context(cm)

    def on_failure(self, fn) -> None:
        """Call `fn()` when the run ends, if it failed (removing what it created)."""
        self._stack.callback(lambda: fn() if self.failed else None)

    def holds_lock(self, out) -> bool:
        return os.path.abspath(out) in self._locked

    def locked(self, out) -> None:
        self._locked.add(os.path.abspath(out))
