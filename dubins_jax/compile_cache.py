"""JAX's persistent compilation cache, on by default for the command line.

Compiling the planner and the rollouts is most of the wall time of a short command
(`plan` for one start, a `study` rerun after changing one number).  JAX can keep compiled
programs on disk, keyed by the program, the compiler flags, the backend and the jax
version, so a second run of the same command loads instead of compiling.  The key covers
everything that decides the compiled code, so the cache never changes a result (a test
checks the output files of a cold and a warm run are bitwise equal).

Where it lives (first that applies):
    `--no-cache` or DUBINS_JAX_CACHE=0: off;
    `--cache-dir DIR` or DUBINS_JAX_CACHE_DIR=DIR;
    the platform's per-user cache folder: $XDG_CACHE_HOME/dubins_jax, ~/.cache/dubins_jax,
    ~/Library/Caches/dubins_jax on macOS, %LOCALAPPDATA%\\dubins_jax on Windows.
Only the command line turns it on; `import dubins_jax` leaves JAX's settings alone.
"""

from __future__ import annotations

import os
import sys
from pathlib import Path

ENV_DIR = "DUBINS_JAX_CACHE_DIR"
ENV_SWITCH = "DUBINS_JAX_CACHE"
_OFF = ("0", "off", "false", "no")


def default_dir() -> Path:
    """The platform's per-user cache folder for this package."""
    if sys.platform == "win32" and os.environ.get("LOCALAPPDATA"):
        return Path(os.environ["LOCALAPPDATA"]) / "dubins_jax"
    if sys.platform == "darwin":
        return Path.home() / "Library" / "Caches" / "dubins_jax"
    base = os.environ.get("XDG_CACHE_HOME") or str(Path.home() / ".cache")
    return Path(base) / "dubins_jax"


def cache_dir(flag_dir: str | None = None, disabled: bool = False) -> Path | None:
    """The folder to use, or None when the cache is off (see the module docstring)."""
    if disabled or os.environ.get(ENV_SWITCH, "").strip().lower() in _OFF:
        return None
    if flag_dir:
        return Path(flag_dir)
    if os.environ.get(ENV_DIR):
        return Path(os.environ[ENV_DIR])
    return default_dir()


def enable(path: Path | None) -> Path | None:
    """Point JAX's persistent compilation cache at `path` (None: leave it off).

    Every compilation is cached (JAX's default skips those under 1 s, which are most of
    ours).  A folder that cannot be created leaves the cache off: it is a speed-up only.
    Returns the folder in use, or None.
    """
    if path is None:
        return None
    try:
        path.mkdir(parents=True, exist_ok=True)
    except OSError:
        return None
    if not os.access(path, os.W_OK):
        return None
    import jax  # lazy: cli.app imports this module before JAX, to handle Ctrl-C first (cli.signals)

    jax.config.update("jax_compilation_cache_dir", str(path))
    jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.0)
    jax.config.update("jax_persistent_cache_min_entry_size_bytes", 0)
    return path
