"""`dubins-jax basin`: the file (xarray opens each group with named coordinates), its figures,
the refusals (one line, exit 2, nothing written), --out's never-overwrite rule, and a stopped
run that leaves no complete-looking file and resumes to the same file."""

import os
import signal
import subprocess
import sys
import time

import h5py
import numpy as np
import pytest
from helpers import MODULE, assert_equal_files, listing, refused, run

import dubins_jax.basins

BASIN = """
horizon = 4.0
controllers = ["clf", "vector_field"]
[disturbance]
control_sigma = 0.05
[basin]
x = [-4.0, 4.0, 4]
y = [-3.0, 3.0, 3]
theta = [-1.0, 1.0, 2]
repeats = 2
"""


@pytest.fixture
def basin_cfg(tmp_path):
    p = tmp_path / "b.toml"
    p.write_text(BASIN)
    return p


@pytest.fixture(scope="module")
def basin_file(tmp_path_factory):
    """The basin of `BASIN` with a user's controller (`helpers.MODULE`'s heading_p) as well."""
    folder = tmp_path_factory.mktemp("basin")
    (folder / "basin_uc_module.py").write_text(MODULE)
    text = BASIN.replace(
        'controllers = ["clf", "vector_field"]', 'controllers = ["clf", "vector_field", "basin_uc_module:heading_p"]'
    )
    (folder / "b.toml").write_text(text)
    out = folder / "b.h5"
    code = _main(["basin", folder / "b.toml", "--out", out, "--no-progress"])
    assert code == 0
    return out


def _main(argv):
    from dubins_jax.cli import main

    try:
        return main([str(a) for a in argv])
    except SystemExit as exc:
        return exc.code


def test_the_file_opens_in_xarray_with_named_coordinates(basin_file):
    xr = pytest.importorskip("xarray")
    pytest.importorskip("h5netcdf")
    for group in ("clf", "vector_field", "heading_p"):
        ds = xr.open_dataset(basin_file, group=group, engine="h5netcdf")
        assert set(ds.coords) == {"theta", "y", "x"}
        np.testing.assert_allclose(ds["x"].values, np.linspace(-4, 4, 4))
        assert ds["x"].attrs["units"] == "m" and ds["theta"].attrs["units"] == "rad"
        for name in ("captured", "t_reach", "t_capture", "control_cost", "time_ratio"):
            assert ds[name].dims == ("theta", "y", "x")
            assert ds[name].attrs["units"] and ds[name].attrs["long_name"]
        assert 0 <= float(ds.captured.mean()) <= 1
        ds.close()
    root = xr.open_dataset(basin_file, engine="h5netcdf")
    assert root["t_star"].dims == ("theta", "y", "x") and root["t_star"].attrs["units"] == "s"
    assert root.attrs["kind"] == "basin" and "jax_version" in root.attrs
    root.close()
    with h5py.File(basin_file) as fh:
        for key in ("captured", "reached", "within_10pct", "median_time_ratio"):
            assert key in fh["clf"].attrs


def test_plot_draws_every_figure_and_the_difference(basin_file, tmp_path, capsys):
    out = tmp_path / "figs"
    code, err, _ = run(["plot", basin_file, "--out", out, "--diff", "clf,vector_field", "--dpi", "20"], capsys)
    assert code == 0, err
    assert listing(out) == [
        "basin_boundary.png",
        "basin_capture.png",
        "basin_diff_clf_vector_field.png",
        "basin_t_star.png",
        "basin_time_ratio.png",
    ]
    refused(["plot", basin_file, "--out", tmp_path / "f2", "--diff", "clf,mclf"], capsys, "--diff")


@pytest.mark.parametrize(
    "key, value, field",
    [
        ("x", "[-4.0, 4.0, 0]", "basin.x"),
        ("y", "[3.0, -3.0, 3]", "basin.y"),
        ("theta", "[nan, 1.0, 2]", "basin.theta"),
        ("x", "[-4.0, inf, 3]", "basin.x"),
        ("repeats", "0", "basin.repeats"),
        ("x", "[-1.0, 1.0, 10000]", "basin"),  # 10⁴ × 3 × 2 × 2000 repeats > 10⁸
    ],
)
def test_bad_grids_are_one_line_and_write_nothing(tmp_path, capsys, key, value, field):
    text = BASIN.replace("repeats = 2", "repeats = 2000") if field == "basin" else BASIN
    lines = [ln for ln in text.splitlines() if not ln.startswith(f"{key} =")]
    (tmp_path / "b.toml").write_text("\n".join(lines) + f"\n{key} = {value}\n")
    before = listing(tmp_path)
    line = refused(["basin", tmp_path / "b.toml", "--out", tmp_path / "o.h5"], capsys, field)
    assert listing(tmp_path) == before
    if field == "basin":
        assert "--force-size" in line


def test_out_is_never_overwritten_without_force(basin_cfg, tmp_path, capsys):
    out = tmp_path / "o.h5"
    out.write_bytes(b"mine")
    refused(["basin", basin_cfg, "--out", out], capsys, "--out")
    assert out.read_bytes() == b"mine"
    refused(["basin", basin_cfg, "--out", basin_cfg], capsys, "--out")  # its own input, even with --force


def test_a_stopped_run_keeps_its_chunks_and_resumes_to_the_same_file(basin_cfg, basin_file, tmp_path, monkeypatch):
    """Stopped at its third chunk, the run leaves no file and two chunks; run again, it reuses
    them and its maps are those of the uninterrupted run (whose extra user controller changes
    no other controller's numbers: every controller sees the same draws)."""
    out = tmp_path / "b.h5"
    real = dubins_jax.basins._evaluate
    calls = {"n": 0}

    def interrupted(*a, **kw):
        calls["n"] += 1
        if calls["n"] == 3:
            raise KeyboardInterrupt
        return real(*a, **kw)

    monkeypatch.setattr(dubins_jax.basins, "_evaluate", interrupted)
    assert _main(["basin", basin_cfg, "--out", out, "--chunk", "5", "--no-progress"]) != 0
    assert not out.exists()
    kept = tmp_path / ".b.h5.chunks"
    assert sorted(p.name for p in kept.glob("chunk-*.h5")) == ["chunk-00000.h5", "chunk-00001.h5"]
    monkeypatch.setattr(dubins_jax.basins, "_evaluate", real)
    assert _main(["basin", basin_cfg, "--out", out, "--chunk", "5", "--no-progress"]) == 0
    assert not kept.exists()
    with h5py.File(out) as a, h5py.File(basin_file) as b:
        for name in ("t_star", "clf/captured", "clf/t_reach", "vector_field/control_cost"):
            np.testing.assert_array_equal(a[name][()], b[name][()])


@pytest.mark.slow
def test_kill_9_leaves_no_file_and_the_rerun_resumes(basin_cfg, tmp_path):
    """A real kill -9 of a real process between chunks (the default run covers it in-process)."""
    out = tmp_path / "b.h5"
    text = BASIN.replace("[-4.0, 4.0, 4]", "[-4.0, 4.0, 40]")
    basin_cfg.write_text(text)
    argv = [sys.executable, "-m", "dubins_jax", "basin", str(basin_cfg), "--out", str(out), "--chunk", "8"]
    proc = subprocess.Popen([*argv, "--no-progress"], stdout=subprocess.PIPE, stderr=subprocess.PIPE)
    kept = tmp_path / ".b.h5.chunks"
    deadline = time.time() + 300
    while time.time() < deadline and len(list(kept.glob("chunk-*.h5"))) < 2:
        time.sleep(0.05)
    os.kill(proc.pid, signal.SIGKILL)
    proc.wait()
    assert not out.exists()
    assert len(list(kept.glob("chunk-*.h5"))) >= 2
    done = subprocess.run([*argv, "--no-progress"], capture_output=True, text=True, timeout=600)
    assert done.returncode == 0, done.stderr
    assert "resuming" in done.stdout
    clean = tmp_path / "clean.h5"
    subprocess.run([*argv[:4], str(basin_cfg), "--out", str(clean), "--chunk", "8", "--no-progress"], check=True)
    assert_equal_files(out, clean)
