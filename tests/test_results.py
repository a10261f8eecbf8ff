"""Results files are never left looking complete after a crash."""

import h5py
import numpy as np
import pytest

from dubins_jax.results import atomic_h5, read_results, write_arrays, write_provenance


def test_crash_while_writing_keeps_the_existing_file_and_leaves_no_partial(tmp_path):
    path = tmp_path / "r.h5"
    with atomic_h5(path) as fh:
        write_arrays(fh.create_group("a"), {"x": np.arange(3)}, {"n": 3})
    with pytest.raises(RuntimeError):
        with atomic_h5(path) as fh:
            write_arrays(fh.create_group("a"), {"x": np.arange(5)})
            raise RuntimeError("killed half way")
    assert [p.name for p in tmp_path.iterdir()] == ["r.h5"]
    res = read_results(path)
    np.testing.assert_array_equal(res["a"]["x"], np.arange(3))
    assert res["a"]["attrs"]["n"] == 3


def test_provenance_attributes(tmp_path):
    path = tmp_path / "p.h5"
    with atomic_h5(path) as fh:
        write_provenance(fh, '{"seed": 4}', 4)
    with h5py.File(path) as fh:
        assert fh.attrs["seed"] == 4 and fh.attrs["config"] == '{"seed": 4}'
        assert fh.attrs["device_count"] >= 1 and fh.attrs["prng_impl"]


# Run in a process of its own under a file-size limit of 20 KiB (`ulimit -f 20`): HDF5 met the
# write errors itself, printed a traceback from h5py's finaliser for every object it evicted,
# and crashed (SIGSEGV) closing the file, so the partial file was never removed.
_FULL_DISK_WRITER = """
import resource, sys
import numpy as np
from dubins_jax.results import WriteFailed, atomic_h5, write_arrays
resource.setrlimit(resource.RLIMIT_FSIZE, (20 * 1024, resource.getrlimit(resource.RLIMIT_FSIZE)[1]))
try:
    with atomic_h5(sys.argv[1]) as fh:
        groups = [fh.create_group(f"g{i}") for i in range(20)]
        for g in groups:
            write_arrays(g, {"a": np.zeros(300), "b": np.ones(200)}, {"n": 3})
except WriteFailed as err:
    print(err)
    sys.exit(1)
"""


def test_a_file_size_limit_while_hdf5_writes_is_one_line_not_a_crash(tmp_path):
    import subprocess
    import sys

    r = subprocess.run(
        [sys.executable, "-c", _FULL_DISK_WRITER, str(tmp_path / "o.h5")], capture_output=True, text=True, timeout=300
    )
    assert r.returncode == 1, (r.returncode, r.stderr[-2000:])
    assert (
        r.stdout.strip()
        == "cannot write " + repr(str(tmp_path / "o.h5")) + ": File too large; the partial file was removed"
    )
    assert "Traceback" not in r.stderr, r.stderr[-2000:]
    assert list(tmp_path.iterdir()) == []


def test_write_error_is_seen_between_writes(tmp_path, monkeypatch):
    """A long writer can stop at the first write error (`write_error`), rather than compute on
    for a file that cannot be written."""
    import errno

    from dubins_jax import results

    with pytest.raises(results.WriteFailed, match="No space left on device"):
        with atomic_h5(tmp_path / "o.h5") as fh:
            assert results.write_error(fh) is None
            guard = results._GUARDS[id(fh)]

            def full(data):
                raise OSError(errno.ENOSPC, "No space left on device")

            monkeypatch.setattr(guard._raw, "write", full, raising=False)
            fh.create_dataset("x", data=np.zeros(10**5))
            fh.flush()
            assert isinstance(results.write_error(fh), OSError)
            raise results.write_error(fh)
    assert list(tmp_path.iterdir()) == []
