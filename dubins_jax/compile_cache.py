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

JAX writes a cache entry in place, so a run killed or stopped by a full disk or `ulimit -f`
mid-write leaves an entry cut short, which every later run warns about, recompiles, and
cannot replace (JAX never rewrites an entry that exists).  `enable` gives JAX a cache of the
same layout that writes each entry to a hidden temporary name and renames it into place
once whole, drops an entry that does not decompress (a miss, written again), and reports a
write error once instead of a warning per entry (`_AtomicCache`).
"""

from __future__ import annotations

import contextlib
import functools
import os
import socket
import sys
import time
from pathlib import Path
from typing import Any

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


_CHOSEN: list = []  # [the folder the command line chose (None: the cache off)], once it has


def chosen_dir() -> Path | None:
    """The folder the command line chose with `enable` (`--cache-dir`, `--no-cache`), else
    `cache_dir()`: where the package's other caches (built kernels) go."""
    return _CHOSEN[-1] if _CHOSEN else cache_dir()


def enable(path: Path | None, on_write_error=None) -> Path | None:
    """Point JAX's persistent compilation cache at `path` (None: leave it off).

    Every compilation is cached (JAX's default skips those under 1 s, which are most of
    ours).  A folder that cannot be created leaves the cache off: it is a speed-up only, and
    so is an entry that cannot be written: `on_write_error(err)` is called for the first
    (an OSError), and the run goes on.  Returns the folder in use, or None.
    """
    _CHOSEN[:] = [path]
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
    _install_atomic_cache(path, on_write_error)
    return path


_HOST = socket.gethostname().replace("-", "_") or "host"


def _partial_path(path: Path) -> Path:
    """The hidden name an entry is written under by this process: `.NAME.partial-HOST-PID`
    (the results files' scheme; the folder may be shared by several hosts)."""
    return path.with_name(f".{path.name}.partial-{_HOST}-{os.getpid()}")


def _remove_stale_partials(folder: Path) -> None:
    """Remove the partial entries of `folder` left by dead processes of this host (a kill
    between the write and the rename)."""
    for p in folder.glob(".*.partial-*"):
        host, _, pid = p.name.rsplit(".partial-", 1)[1].rpartition("-")
        if host != _HOST or not pid.isdigit() or int(pid) == os.getpid():
            continue
        try:
            os.kill(int(pid), 0)
            continue  # alive
        except ProcessLookupError:
            pass
        except PermissionError:
            continue  # alive, another user's
        with contextlib.suppress(OSError):
            p.unlink()


def _install_atomic_cache(path: Path, on_write_error) -> bool:
    """Make JAX build its file cache as an `_AtomicCache` (and swap one it has built already);
    partial entries of dead processes are removed.  False, leaving JAX's own cache, on a JAX
    whose cache module is laid out otherwise (the hook is into its private modules)."""
    atomic = atomic_cache_class()
    if atomic is None:
        return False
    from jax._src import compilation_cache as jcc
    from jax._src.lru_cache import LRUCache

    _remove_stale_partials(path)

    def get_file_cache(cache_path: str) -> tuple[Any, str]:
        cache = atomic(cache_path, max_size=jcc.config.compilation_cache_max_size.value, on_write_error=on_write_error)
        if jcc.config.compilation_cache_check_contents.value:
            return jcc.VerificationCache(cache), cache_path
        return cache, cache_path

    jcc.get_file_cache = get_file_cache  # type: ignore[assignment]  # JAX's own factory, replaced
    if type(jcc._cache) is LRUCache:  # built already (a compilation before `enable`)
        jcc._cache = get_file_cache(str(jcc._cache.path))[0]
    return True


@functools.cache
def atomic_cache_class():
    """`_AtomicCache`, JAX's `LRUCache` whose entries are written whole or not at all (see
    the module docstring), or None on a JAX without that class."""
    try:  # deliberately lazy, as `import jax` in `enable`
        from jax._src import compilation_cache as jcc
        from jax._src.lru_cache import LRUCache
    except ImportError:
        return None
    if not all(hasattr(jcc, n) for n in ("get_file_cache", "_cache", "decompress_executable", "config")):
        return None

    class _AtomicCache(LRUCache):
        """JAX's `LRUCache`, whose entries are written whole or not at all.

        Args:
            path: the cache folder.
            max_size: bytes, -1 for no bound (JAX's `jax_compilation_cache_max_size`).
            on_write_error: called with the first OSError of a write (None: nothing).
        """

        def __init__(self, path: str, *, max_size: int, on_write_error=None, **kwargs) -> None:
            super().__init__(path, max_size=max_size, **kwargs)
            self._on_write_error = on_write_error
            self.write_errors = 0

        def _file(self, key: str, suffix: str) -> Path:
            return Path(str(self.path)) / f"{key}{suffix}"

        def get(self, key: str) -> bytes | None:
            value = super().get(key)
            if value is None:
                return None
            try:
                jcc.decompress_executable(value)
            except Exception:  # cut short by an older writer: a miss, and written again
                for suffix in ("-cache", "-atime"):
                    with contextlib.suppress(OSError):
                        self._file(key, suffix).unlink()
                return None
            return value

        def put(self, key: str, value: bytes) -> None:
            if not key:
                raise ValueError("key cannot be empty")
            if self.eviction_enabled and len(value) > self.max_size:
                return
            if self.eviction_enabled:
                self.lock.acquire(timeout=self.lock_timeout_secs)
            try:
                final = self._file(key, "-cache")
                if final.exists():
                    return
                self._evict_if_needed(additional_size=len(value))
                tmp = _partial_path(final)
                try:
                    with open(tmp, "wb") as fh:
                        fh.write(value)
                    os.replace(tmp, final)
                    if self.eviction_enabled:
                        self._file(key, "-atime").write_bytes(time.time_ns().to_bytes(8, "little"))
                except OSError as err:  # a full disk or `ulimit -f`: no entry, and the run goes on
                    with contextlib.suppress(OSError):
                        tmp.unlink()
                    if not self.write_errors and self._on_write_error is not None:
                        self._on_write_error(err)
                    self.write_errors += 1
            finally:
                if self.eviction_enabled:
                    self.lock.release()

    return _AtomicCache
