"""How a command refuses: `Refused` (bad input), and the one line `fail` prints.

Stdlib only: `main` imports it before the library (see `signals`)."""

from __future__ import annotations

import sys


class Refused(Exception):
    """Bad input (a flag, a file, an output path): `main` prints it as one line, exit status 2,
    before any work starts and before any file is written."""


class Abandoned(Exception):
    """A wait given up on while the library still blocks in a thread (a multi-process run whose
    coordinator never came): `main` prints it as one line, exit status 1, and the command line
    leaves the process at once."""


def fail(message: str, code: int = 2) -> int:
    """Print `message` as the command line's one error line; returns the exit status."""
    print(f"dubins-jax: error: {message}", file=sys.stderr)
    return code


def one_line(err) -> str:
    """The last line of an exception's text (its type's name if it has none)."""
    text = str(err).strip().splitlines()
    return text[-1] if text else type(err).__name__
