"""The persistent compilation cache never changes a result."""

import h5py
import numpy as np


def test_persistent_cache_never_changes_a_result(tmp_path):
    # Two fresh processes, the second loading what the first compiled: bitwise equal files.
    import os
    import subprocess
    import sys

    starts = tmp_path / "s.npy"
    np.save(starts, np.array([[10.0, 1.0, np.pi - 0.2], [6.0, -7.0, 0.5]]))
    env = {**os.environ, "DUBINS_JAX_CACHE_DIR": str(tmp_path / "cache")}
    env.pop("DUBINS_JAX_CACHE", None)
    outs = []
    for i in range(2):
        out = tmp_path / f"p{i}.h5"
        subprocess.run(
            [
                sys.executable,
                "-m",
                "dubins_jax",
                "plan",
                "--starts",
                str(starts),
                "--method",
                "exact",
                "--out",
                str(out),
            ],
            env=env,
            check=True,
            capture_output=True,
        )
        outs.append(out)
        if i == 0:
            assert any((tmp_path / "cache").iterdir())  # the first run filled the cache
    with h5py.File(outs[0]) as a, h5py.File(outs[1]) as b:
        for k in a["plan"]:
            np.testing.assert_array_equal(a["plan"][k][()], b["plan"][k][()], err_msg=k)


def _file_size_limit(limit):
    import contextlib
    import resource

    @contextlib.contextmanager
    def limited():
        old = resource.getrlimit(resource.RLIMIT_FSIZE)
        resource.setrlimit(resource.RLIMIT_FSIZE, (limit, old[1]))
        try:
            yield
        finally:
            resource.setrlimit(resource.RLIMIT_FSIZE, old)

    return limited()


def test_a_cache_entry_is_written_whole_or_not_at_all(tmp_path):
    """Under `ulimit -f` JAX's own cache leaves an entry cut short, which every later run
    warns about and cannot replace; the command line's cache writes nothing, says so once,
    and the run goes on."""
    import os
    import zlib

    from jax._src.lru_cache import LRUCache

    from dubins_jax.compile_cache import atomic_cache_class

    entry = zlib.compress(os.urandom(100_000))  # incompressible: about 100 kB
    errors = []
    cache = atomic_cache_class()(str(tmp_path / "ours"), max_size=-1, on_write_error=errors.append)
    theirs = LRUCache(str(tmp_path / "jax"), max_size=-1)
    with _file_size_limit(20 * 1024):
        cache.put("a", entry)
        cache.put("b", entry)
        try:
            theirs.put("a", entry)
        except OSError:
            pass
    assert sorted(p.name for p in (tmp_path / "jax").iterdir()) == ["a-cache"]  # cut short
    assert (tmp_path / "jax" / "a-cache").stat().st_size == 20 * 1024
    assert list((tmp_path / "ours").iterdir()) == []  # neither entry, nor a partial file
    assert len(errors) == 1 and "File too large" in str(errors[0]) and cache.write_errors == 2
    cache.put("a", entry)  # without the limit
    assert cache.get("a") == entry


def test_an_entry_cut_short_is_a_miss_and_is_written_again(tmp_path):
    import os
    import zlib

    from dubins_jax.compile_cache import atomic_cache_class

    entry = zlib.compress(os.urandom(10_000))
    (tmp_path / "a-cache").write_bytes(entry[:5000])  # what a kill mid-write leaves
    cache = atomic_cache_class()(str(tmp_path), max_size=-1)
    assert cache.get("a") is None and not (tmp_path / "a-cache").exists()
    cache.put("a", entry)
    assert cache.get("a") == entry


def test_enable_gives_jax_the_atomic_cache(tmp_path):
    """`enable` makes JAX build (and use) the atomic cache, and removes the partial entries of
    dead processes; JAX's settings are put back afterwards."""
    import subprocess
    import sys

    from jax._src import compilation_cache as jcc

    from dubins_jax.compile_cache import _CHOSEN, atomic_cache_class, enable
    from dubins_jax.results import partial_path  # the same names

    dead = subprocess.Popen([sys.executable, "-c", "pass"])
    dead.wait()
    ours = partial_path(tmp_path / "k-cache").name  # .k-cache.partial-HOST-PID, of this process
    stale = tmp_path / f"{ours.rsplit('-', 1)[0]}-{dead.pid}"
    stale.write_bytes(b"half")
    import jax

    saved = {
        name: getattr(jax.config, name)
        for name in (
            "jax_compilation_cache_dir",
            "jax_persistent_cache_min_compile_time_secs",
            "jax_persistent_cache_min_entry_size_bytes",
        )
    }
    factory, cache = jcc.get_file_cache, jcc._cache
    try:
        assert enable(tmp_path) == tmp_path
        built, _ = jcc.get_file_cache(str(tmp_path))
        assert isinstance(getattr(built, "_base_cache", built), atomic_cache_class())
        assert cache is None or jcc._cache is None or isinstance(jcc._cache, atomic_cache_class())
    finally:
        jcc.get_file_cache, jcc._cache = factory, cache
        for name, value in saved.items():
            jax.config.update(name, value)
        _CHOSEN.clear()
    assert not stale.exists()


def test_the_built_kernels_follow_the_command_lines_cache_folder(tmp_path, monkeypatch):
    """`--cache-dir DIR` puts the built kernels in DIR/kernels and `--no-cache` in a
    temporary folder, as the environment variables do."""
    from dubins_jax import compile_cache, window_search

    monkeypatch.setenv(compile_cache.ENV_DIR, str(tmp_path / "env"))
    monkeypatch.setattr(compile_cache, "_CHOSEN", [])
    assert window_search._kernel_dir() == tmp_path / "env" / "kernels"
    compile_cache._CHOSEN.append(tmp_path / "flag")  # what `enable` records, here without JAX's settings
    assert window_search._kernel_dir() == tmp_path / "flag" / "kernels"
    compile_cache._CHOSEN.append(None)
    assert window_search._kernel_dir() is None
