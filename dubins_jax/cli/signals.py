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


def raise_interrupts(interrupted: threading.Event):
    """While a command runs: SIGTERM raises `Terminated` and Ctrl-C raises KeyboardInterrupt,
    both setting `interrupted` (`results.INTERRUPTED`, which the writers poll) first, so an
    interrupt swallowed on its way is still seen.  Returns the function that puts the previous
    handlers back."""

    def on_sigterm(signum, frame):
        interrupted.set()
        raise Terminated()

    def on_sigint(signum, frame):
        interrupted.set()  # kept even if the KeyboardInterrupt below lands where it is swallowed
        if frame is not None and frame.f_code.co_name == "_xla_gc_callback":
            # JAX's garbage-collection hook ignores exceptions (and prints a traceback for them):
            # deliver the interrupt again a moment later, once the hook has returned
            threading.Timer(0.05, os.kill, (os.getpid(), signal.SIGINT)).start()
            return
        raise KeyboardInterrupt

    previous = previous_int = None
    if _main_thread():
        previous = signal.signal(signal.SIGTERM, on_sigterm)
    if signal.getsignal(signal.SIGINT) is _interrupted_while_importing:
        signal.signal(signal.SIGINT, signal.default_int_handler)
    interrupted.clear()
    if _main_thread() and signal.getsignal(signal.SIGINT) is signal.default_int_handler:
        previous_int = signal.signal(signal.SIGINT, on_sigint)

    def restore():
        if previous is not None:
            signal.signal(signal.SIGTERM, previous)
        if previous_int is not None:
            signal.signal(signal.SIGINT, previous_int)

    return restore
