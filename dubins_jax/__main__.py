"""`python -m dubins_jax`: the command line, as `dubins-jax` (`cli.main.main`, which handles a
Ctrl-C from before its first import of JAX)."""

import sys

from .cli.main import main

sys.exit(main())
