"""The command line, `dubins-jax` (see `main`): one module per command, and the machinery
they share.

`main` and `build_parser` are re-exported lazily (PEP 562), so that `entry` can install its
Ctrl-C handling before anything heavier than the standard library is imported. They live
in `app` (not in a module named `main`: importing a submodule binds its name on the package,
and `from dubins_jax.cli import main` would then give the module).
"""

import importlib

__all__ = ["build_parser", "main"]


def __getattr__(name):
    if name in __all__:
        value = getattr(importlib.import_module(".app", __name__), name)
        globals()[name] = value
        return value
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
