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
