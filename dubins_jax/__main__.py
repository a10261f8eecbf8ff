"""`python -m dubins_jax`: the command line, as `dubins-jax` (`cli.entry.run`, which handles a
Ctrl-C from before its first import of the library)."""

import sys

from .cli.entry import run

sys.exit(run())
