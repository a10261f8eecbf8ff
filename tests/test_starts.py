"""`[start] file`: a study runs exactly the user's starts, in order; bad files are one line."""

import os
import textwrap

import h5py
import numpy as np
import pytest

from dubins_jax.cli import main
from dubins_jax.config import ConfigError, load_toml
from dubins_jax.starts import read_starts

STARTS = np.array([[10.0, 1.0, np.pi - 0.2], [-6.0, 3.0, 0.5], [0.0, -8.0, 1.0], [4.0, 4.0, -2.0], [1e-3, 2.0, 0.0]])


def write_config(folder, start_line, extra=""):
    cfg = folder / "study.toml"
    cfg.write_text(
        textwrap.dedent(f"""
        horizon = 5.0
        controllers = ["clf"]
        {extra}
        [planner]
        method = "exact"
        [start]
        {start_line}
        [disturbance]
        start_sigma = [0.0, 0.0, 0.0]
    """)
    )
    return cfg


@pytest.mark.parametrize("fmt", ["npy", "csv"])
def test_the_study_flies_exactly_the_files_starts_in_order(tmp_path, fmt):
    sub = tmp_path / "data"
    sub.mkdir()
    if fmt == "npy":
        np.save(sub / "starts.npy", STARTS)
    else:  # columns in another order, an extra column, and full precision
        lines = ["theta,id,x,y"] + [f"{float(t)!r},{n},{float(x)!r},{float(y)!r}" for n, (x, y, t) in enumerate(STARTS)]
        (sub / "starts.csv").write_text("\n".join(lines) + "\n")
    cfg = write_config(tmp_path, f'file = "data/starts.{fmt}"')  # relative to the config's folder
    c = load_toml(cfg)
    assert c.samples == len(STARTS)  # samples defaults to the file's rows
    out = tmp_path / "o.h5"
    assert main(["study", str(cfg), "--out", str(out), "--no-progress"]) == 0
    with h5py.File(out, "r") as fh:
        np.testing.assert_allclose(fh["clf"]["x0"][()], STARTS, rtol=0, atol=1e-6)
        # the start on C (x0 row 4 is 2 from the centre, heading along the tangent) is in the band at t = 0
        assert fh["clf"]["t_reach"][()][4] == 0.0


def test_start_sigma_offsets_go_on_top_of_each_row(tmp_path):
    np.save(tmp_path / "starts.npy", STARTS)
    cfg = write_config(tmp_path, 'file = "starts.npy"')
    cfg.write_text(cfg.read_text().replace("start_sigma = [0.0, 0.0, 0.0]", "start_sigma = [0.1, 0.1, 0.0]"))
    out = tmp_path / "o.h5"
    assert main(["study", str(cfg), "--out", str(out), "--no-progress"]) == 0
    with h5py.File(out, "r") as fh:
        d = fh["clf"]["x0"][()] - STARTS
    assert np.all(np.abs(d[:, :2]) > 0) and np.all(np.abs(d[:, :2]) < 0.6) and np.all(np.abs(d[:, 2]) < 1e-6)


def test_more_samples_than_rows_is_refused(tmp_path, capsys):
    np.save(tmp_path / "starts.npy", STARTS)
    cfg = write_config(tmp_path, 'file = "starts.npy"', extra="samples = 6")
    assert main(["study", str(cfg), "--out", str(tmp_path / "o.h5"), "--no-progress"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "samples = 6" in err[0] and "5 rows" in err[0]
    assert not (tmp_path / "o.h5").exists()
    assert load_toml(cfg, overrides=["samples=3"]).samples == 3  # fewer: the first rows


@pytest.mark.parametrize(
    "name, content, expected",
    [
        ("missing.npy", None, "no such file"),
        ("s.txt", "1,2,3", "must be a .npy file"),
        ("s.npy", np.zeros((4, 2)), "shape (4, 2)"),
        ("s.npy", np.array([[1.0, np.nan, 0.0]]), "not finite"),
        ("s.npy", "", "is empty or cut short"),  # 0 bytes: NumPy raises EOFError
        ("s.csv", "x,y\n1,2\n", "missing theta"),
        ("s.csv", "x,y,theta\n1,2,abc\n", "line 2"),
        ("s.csv", "x,y,theta\n", "no starts"),
        ("folder.npy", "folder", "is a folder, not a regular file; expected a .npy or .csv file"),
        ("pipe.csv", "fifo", "is a FIFO (named pipe), not a regular file; expected a .npy or .csv file"),
    ],
)
def test_a_bad_starts_file_is_one_line_naming_it(tmp_path, capsys, name, content, expected):
    if isinstance(content, str) and content == "folder":
        (tmp_path / name).mkdir()
    elif isinstance(content, str) and content == "fifo":
        os.mkfifo(tmp_path / name)  # never opened: that would wait for a writer
    elif isinstance(content, np.ndarray):
        np.save(tmp_path / name, content)
    elif content is not None:
        (tmp_path / name).write_text(content)
    cfg = write_config(tmp_path, f'file = "{name}"')
    with pytest.raises(ConfigError, match="start.file"):
        load_toml(cfg)
    assert main(["study", str(cfg), "--out", str(tmp_path / "o.h5"), "--no-progress"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "start.file" in err[0] and expected in err[0], err
    assert not (tmp_path / "o.h5").exists()


def test_read_starts_refuses_pickles(tmp_path):
    np.save(tmp_path / "p.npy", np.array([{"a": 1}], dtype=object), allow_pickle=True)
    with pytest.raises(ConfigError, match="start.file"):
        read_starts(str(tmp_path / "p.npy"))
