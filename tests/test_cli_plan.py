"""`dubins-jax plan`: the results layout, CSV starts, and bad starts files and arguments refused
in one line, never writing over its input or an existing file."""

import os

import h5py
import numpy as np
import pytest
from conftest import EXACT_TIME
from helpers import refused

from dubins_jax.cli import main
from dubins_jax.cli.plan import plan_file_bytes


@pytest.fixture
def starts(tmp_path):
    p = tmp_path / "starts.npy"
    np.save(p, np.array([[10.0, 1.0, np.pi - 0.2], [6.0, -7.0, 0.5], [-9.0, 4.0, 2.0]]))
    return p


@pytest.mark.parametrize("method", ["shooting", "exact"])
def test_plan_writes_the_layout(tmp_path, starts, method, capsys):
    out = tmp_path / f"{method}.h5"
    assert main(["plan", "--starts", str(starts), "--method", method, "--out", str(out)]) == 0
    with h5py.File(out) as fh:
        g = fh["plan"]
        b, n = g["controls"].shape
        assert b == 3 and g["states"].shape == (3, n + 1, 3) and g["x0"].shape == (3, 3)
        assert g.attrs["dt"] == 0.05
        for name in ("time_to_orbit", "final_loss", "iterations", "converged", "exact_time", "gap"):
            assert g[name].shape == (3,)
        assert g["time_to_orbit"][0] == pytest.approx(EXACT_TIME, abs=2e-3)
        assert np.all(g["converged"][()])
        for attr in ("config", "version", "jax_version", "git_commit", "prng_impl", "device_count"):
            assert attr in fh.attrs
    # the up-front size check's estimate is close to the file (a study that fits is not refused)
    assert out.stat().st_size <= plan_file_bytes(b, n) <= 1.5 * out.stat().st_size


def test_plan_reads_csv(tmp_path):
    csv = tmp_path / "s.csv"
    csv.write_text("x,y,theta\n10,1,2.9415926535897931\n")
    out = tmp_path / "c.h5"
    assert main(["plan", "--starts", str(csv), "--out", str(out)]) == 0
    with h5py.File(out) as fh:
        assert fh["plan/x0"].shape == (1, 3)


BAD = {
    "shape": (np.zeros((4, 2)), "shape"),
    "nonfinite": (np.array([[1.0, np.nan, 0.0]]), "non-finite"),
    "empty": (np.zeros((0, 3)), "shape"),
}


@pytest.mark.parametrize("name", sorted(BAD))
def test_bad_starts_files(tmp_path, capsys, name):
    arr, words = BAD[name]
    p = tmp_path / "bad.npy"
    np.save(p, arr)
    out = tmp_path / "o.h5"
    assert main(["plan", "--starts", str(p), "--out", str(out)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and words in err[0]
    assert not out.exists()


@pytest.mark.parametrize(
    "args,field",
    [
        (["--starts", "{tmp}/garbage.npy"], "--starts"),
        (["--starts", "{tmp}/s.txt"], "--starts"),
        (["--starts", "{tmp}/nocols.csv"], "--starts"),
        (["--starts", "{starts}", "--turn-radius", "0"], "--turn-radius"),
        (["--starts", "{starts}", "--orbit-radius", "-1"], "--orbit-radius"),
        (["--starts", "{starts}", "--center", "1"], "--center"),
        (["--starts", "{starts}", "--dt", "nan"], "--dt"),
    ],
)
def test_bad_plan_arguments(tmp_path, starts, capsys, args, field):
    (tmp_path / "garbage.npy").write_text("not numpy")
    (tmp_path / "s.txt").write_text("1 2 3")
    (tmp_path / "nocols.csv").write_text("a,b\n1,2\n")
    out = tmp_path / "o.h5"
    argv = ["plan", *[a.format(tmp=tmp_path, starts=starts) for a in args], "--out", str(out)]
    assert main(argv) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and field in err[0], err
    assert not out.exists()


def test_starts_that_are_a_folder_or_a_fifo_say_what_they_are(tmp_path, capsys):
    (tmp_path / "folder.npy").mkdir()
    os.mkfifo(tmp_path / "pipe.csv")  # never opened: that would wait for a writer
    for name, what in (("folder.npy", "is a folder"), ("pipe.csv", "is a FIFO (named pipe)")):
        line = refused(["plan", "--starts", tmp_path / name, "--out", tmp_path / "o.h5"], capsys, what)
        assert "--starts" in line and "expected a .npy or .csv file" in line, line
    assert sorted(p.name for p in tmp_path.iterdir()) == ["folder.npy", "pipe.csv"]


def test_plan_never_writes_over_its_starts_input(tmp_path, capsys):
    starts = tmp_path / "good.npy"
    np.save(starts, np.array([[10.0, 1.0, 2.9]]))
    before = starts.read_bytes()
    refused(["plan", "--starts", starts, "--out", starts], capsys, "input --starts")
    refused(["plan", "--starts", starts, "--out", starts, "--force"], capsys, "input --starts")
    assert starts.read_bytes() == before


def test_plan_refuses_an_existing_out_unless_forced(tmp_path, capsys):
    starts = tmp_path / "s.npy"
    np.save(starts, np.array([[10.0, 1.0, 2.9]]))
    out = tmp_path / "study.h5"
    with h5py.File(out, "w") as fh:
        fh.attrs["config"] = "{}"
    before = out.read_bytes()
    refused(["plan", "--starts", starts, "--out", out], capsys, "--force")
    assert out.read_bytes() == before


def test_bad_starts_files_are_one_line(tmp_path, capsys):
    strings = tmp_path / "s.npy"
    np.save(strings, np.array([["a", "b", "c"]]))
    csv = tmp_path / "s.csv"
    csv.write_text("x,y,theta\n1,2,3\n4,5\n")
    bad_csv = tmp_path / "t.csv"
    bad_csv.write_text("x,y,theta\n1,2,three\n")
    junk = tmp_path / "j.npy"
    junk.write_bytes(b"\x93NUMPY garbage")
    for f, words in ((strings, "expected numbers"), (csv, "line 3"), (bad_csv, "line 2"), (junk, "cannot be read")):
        refused(["plan", "--starts", f, "--out", tmp_path / "o.h5"], capsys, words)
    assert not (tmp_path / "o.h5").exists()
