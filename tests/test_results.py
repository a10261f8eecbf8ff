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
