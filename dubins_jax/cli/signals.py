"""Ctrl-C and SIGTERM on the command line: one line saying what was kept, exit status 130 or
143, every partial file removed on the way out.

Two phases.  While Python is still importing the library and JAX (seconds on a loaded
machine), `quiet_while_importing` makes a Ctrl-C one line and exit status 130 at once: a
KeyboardInterrupt raised there is turned by jaxlib's initialisation into an ImportError, or
swallowed by a garbage-collector callback, or once crashed it (SIGSEGV).  `main` installs it
first thing, before it imports the commands, and only when it runs as the command line
(`dubins-jax`, `python -m dubins_jax`): `import dubins_jax` installs nothing.  Once the imports
are done, `raise_interrupts` puts Python's own Ctrl-C back (raising KeyboardInterrupt, so that
the clean-ups run) and raises SIGTERM the same way.

Stdlib only: it must be importable before the library is.
"""

from __future__ import annotations

import gc
import os
import signal
import sys
import threading


def _interrupted_while_importing(signum, frame):
    sys.stderr.write("\ndubins-jax: interrupted; nothing was written\n")
    sys.stderr.flush()
    os._exit(130)


def _main_thread() -> bool:
    return threading.current_thread() is threading.main_thread()


def quiet_while_importing() -> None:
    """Until `raise_interrupts`, a Ctrl-C exits at once with one line and status 130 (not when
    SIGINT is ignored, as in a shell's background job)."""
    if _main_thread() and signal.getsignal(signal.SIGINT) is signal.default_int_handler:
        signal.signal(signal.SIGINT, _interrupted_while_importing)


class Terminated(KeyboardInterrupt):
    """SIGTERM, raised like Ctrl-C so that every partial file is removed on the way out."""


_received: list[int] = []  # the signals of this run, in order (`pending`)


def pending() -> KeyboardInterrupt:
    """The interrupt to raise for a signal that was swallowed on its way (see `raise_interrupts`):
    `Terminated` once a SIGTERM came, else KeyboardInterrupt."""
    return Terminated() if signal.SIGTERM in _received else KeyboardInterrupt()


_WEAKREF_FILES = ("weakref.py", "_weakrefset.py")  # their callbacks run where exceptions are ignored


def _swallowed_in(frame) -> bool:
    """Whether an exception raised in `frame` would be swallowed and printed, not propagated: it
    runs (directly or further down) in a garbage-collector callback, such as JAX's
    `_xla_gc_callback`, in a finaliser (`__del__`), or in the standard library's weak-reference
    code, whose callbacks (a `WeakValueDictionary` dropping a key while a collection runs) ignore
    exceptions too. Counting all of that module's frames is safe: a signal met there is only
    delivered again 50 ms later."""
    callbacks = {getattr(cb, "__code__", None) for cb in gc.callbacks}
    depth = 0
    while frame is not None and depth < 64:
        code = frame.f_code
        if (
            code in callbacks
            or code.co_name in ("_xla_gc_callback", "__del__")
            or code.co_filename.endswith(_WEAKREF_FILES)
        ):
            return True
        frame, depth = frame.f_back, depth + 1
    return False


def _deliver_again(signum: int, handler) -> None:
    """Send `signum` to this process again a moment from now, once the code that would have
    swallowed its exception has returned; not once `handler` is no longer the signal's (the run
    has ended, and the signal would reach whatever handler came back)."""

    def again():
        if signal.getsignal(signum) is handler:
            os.kill(os.getpid(), signum)

    timer = threading.Timer(0.05, again)
    timer.daemon = True
    timer.start()


def raise_interrupts(interrupted: threading.Event):
    """While a command runs: SIGTERM raises `Terminated` and Ctrl-C raises KeyboardInterrupt,
    both setting `interrupted` (`results.INTERRUPTED`, which the writers poll) first, so an
    interrupt swallowed on its way is still seen.  Returns the function that puts the previous
    handlers back."""

    def on_signal(signum, frame):
        _received.append(signum)
        interrupted.set()  # kept even if the exception below lands where it is swallowed
        if _swallowed_in(frame):
            # a garbage-collector callback or a finaliser ignores exceptions (and prints a
            # traceback for them): deliver the signal again once it has returned
            _deliver_again(signum, on_signal)
            return
        raise Terminated() if signum == signal.SIGTERM else KeyboardInterrupt()

    on_sigterm = on_sigint = on_signal

    previous = previous_int = None
    if _main_thread():
        previous = signal.signal(signal.SIGTERM, on_sigterm)
    if signal.getsignal(signal.SIGINT) is _interrupted_while_importing:
        signal.signal(signal.SIGINT, signal.default_int_handler)
    interrupted.clear()
    _received.clear()
    if _main_thread() and signal.getsignal(signal.SIGINT) is signal.default_int_handler:
        previous_int = signal.signal(signal.SIGINT, on_sigint)

    def restore():
        if previous is not None:
            signal.signal(signal.SIGTERM, previous)
        if previous_int is not None:
            signal.signal(signal.SIGINT, previous_int)

    return restore
