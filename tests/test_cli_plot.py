"""`dubins-jax plot`: formats and raster size, bad options, and refusals that leave the output
folder as it was."""

import json
import os

import h5py
import matplotlib
import numpy as np
import pytest
from helpers import listing, refused, study_file

from dubins_jax.cli import main


def test_plot_refuses_a_folder_that_holds_files_unless_forced(tmp_path, capsys):
    src = study_file(tmp_path / "s.h5")
    out = tmp_path / "figs"
    out.mkdir()
    (out / "success_rates.png").write_text("a figure I edited")
    refused(["plot", src, "--out", out], capsys, "--force")
    assert listing(out) == ["success_rates.png"]


def test_plot_on_a_plan_file_or_a_damaged_file_is_one_line_and_leaves_no_folder(tmp_path, capsys):
    plan = tmp_path / "plan.h5"
    with h5py.File(plan, "w") as fh:
        fh.attrs["config"] = json.dumps({"method": "shooting"})
        fh.create_dataset("plan/x0", data=np.zeros((2, 3)))
    refused(["plot", plan, "--out", tmp_path / "f1"], capsys, "plan")
    good = study_file(tmp_path / "s.h5", n=100_000)
    damaged = tmp_path / "damaged.h5"
    damaged.write_bytes(good.read_bytes()[:-200_000])
    refused(["plot", damaged, "--out", tmp_path / "f2"], capsys, "FILE")
    noise = tmp_path / "noise.h5"
    noise.write_bytes(os.urandom(4096))
    refused(["plot", noise, "--out", tmp_path / "f3"], capsys, "FILE")
    assert listing(tmp_path) == ["damaged.h5", "noise.h5", "plan.h5", "s.h5"]


def test_a_figure_that_cannot_be_written_names_the_output_not_the_input(synthetic_sweep_file, tmp_path, capsys):
    import resource

    src = synthetic_sweep_file[0]
    old = resource.getrlimit(resource.RLIMIT_FSIZE)
    resource.setrlimit(resource.RLIMIT_FSIZE, (4096, old[1]))  # a figure is larger: EFBIG, no file name
    try:
        line = refused(["plot", src, "--out", tmp_path / "figs"], capsys, "cannot write the figures into", code=1)
    finally:
        resource.setrlimit(resource.RLIMIT_FSIZE, old)
    assert "figs" in line and "File too large" in line and "damaged" not in line, line
    assert listing(tmp_path) == []


def test_plot_of_a_file_with_bytes_flipped_is_one_line(tmp_path, capsys):
    """64 bytes inverted at 60 places across a real file: wherever they land (HDF5's B-trees and
    heaps raise RuntimeError, not OSError), plot draws or refuses in one line, exit 2."""
    good = study_file(tmp_path / "s.h5").read_bytes()
    damaged, codes = tmp_path / "flipped.h5", set()
    for offset in range(0, len(good) - 64, len(good) // 60):
        data = bytearray(good)
        data[offset : offset + 64] = bytes(b ^ 0xFF for b in data[offset : offset + 64])
        damaged.write_bytes(data)
        out = tmp_path / f"f{offset}"
        code = main(["plot", str(damaged), "--out", str(out)])
        err = capsys.readouterr().err.strip().splitlines()
        assert code in (0, 2), (offset, code, err)
        if code == 2:
            assert len(err) == 1 and err[0].startswith("dubins-jax: error: FILE = "), (offset, err)
            assert not out.exists()
        codes.add(code)
    assert 2 in codes


@pytest.mark.parametrize("fmt,magic", [("png", b"\x89PNG"), ("pdf", b"%PDF"), ("svg", b"<?xml")])
def test_plot_writes_the_asked_format(synthetic_sweep_file, tmp_path, fmt, magic):
    out = tmp_path / "figs"
    assert main(["plot", str(synthetic_sweep_file[0]), "--out", str(out), "--format", fmt, "--dpi", "40"]) == 0
    files = sorted(out.iterdir())
    assert [p.name for p in files] == [f"sweep_captured_rate.{fmt}", f"sweep_control_cost_median.{fmt}"]
    assert files[0].read_bytes()[: len(magic)] == magic


def test_dpi_sets_the_raster_size(synthetic_sweep_file, tmp_path):
    path, _ = synthetic_sweep_file
    sizes = {}
    for dpi in (40, 80):
        out = tmp_path / str(dpi)
        assert main(["plot", str(path), "--out", str(out), "--dpi", str(dpi)]) == 0
        sizes[dpi] = matplotlib.image.imread(out / "sweep_captured_rate.png").shape[:2]
    ratio = np.array(sizes[80]) / np.array(sizes[40])
    np.testing.assert_allclose(ratio, 2.0, rtol=0.05)


@pytest.mark.parametrize("args,field", [(["--format", "jpg"], "--format"), (["--dpi", "0"], "--dpi")])
def test_bad_figure_options_are_one_line_exit_2(synthetic_sweep_file, tmp_path, capsys, args, field):
    with pytest.raises(SystemExit) as exc:
        main(["plot", str(synthetic_sweep_file[0]), "--out", str(tmp_path / "f"), *args])
    assert exc.value.code == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and field in err[0]
    assert not (tmp_path / "f").exists()
