"""The command line's entry: `dubins-jax` (the console script) and `python -m dubins_jax`.

Stdlib only until the handler is in place: a Ctrl-C during the seconds of importing the
commands, the library and JAX is one line and exit status 130 (see `signals`), from the
first line of the package that runs.
"""

from __future__ import annotations

from .signals import quiet_while_importing


def run() -> int:
    """Run the command line (sys.argv); returns its exit status."""
    quiet_while_importing()
    from .app import main  # deliberately after the handler: it covers these imports

    return main()
