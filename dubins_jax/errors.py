"""The package's one error type for bad input, in a module of its own so that every module
that reads input (`config`, `starts`) can raise it without importing the others."""

from __future__ import annotations


class ConfigError(ValueError):
    """A bad configuration value: `str(err)` is the one line shown to the user."""
