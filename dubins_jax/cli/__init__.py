"""The command line, `dubins-jax` (see `main`): one module per command, and the machinery
they share."""

from .main import build_parser, main

__all__ = ["build_parser", "main"]
