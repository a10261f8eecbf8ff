"""Sweep cells: checksummed cell files, recomputed when damaged and never
assembled unverified; a sweep spread over independent `--cells I/N` jobs.

"Equal" below is dataset-for-dataset and attribute-for-attribute (values, dtypes, shapes,
dimension labels), but for the root attributes that describe the run (`RUN_ATTRS`: its
command line, time, devices), which differ between any two runs; the files are not
byte-for-byte equal for that reason alone.

The planner and the exact solver are replaced by stand-ins (the same in this process and
in the jobs' subprocesses, `STAND_IN`): what is under test is where the cells go, not the
plan, and compiling the planner in every process would take most of the file's time.
"""

import contextlib
import os
import shutil
import subprocess
import sys

import h5py
import pytest
from helpers import STAND_IN, TINY, assert_equal_files, flip_a_data_byte, planned_by_stand_ins, run

from dubins_jax.cli import main
from dubins_jax.results import OutputBusy, output_lock
from dubins_jax.sweep import CHECKSUM_ATTR, WorkDir, cell_digest

GRID = ["--grid", "seed=0,1,2", "--no-progress"]


@pytest.fixture(scope="module")
def cfg(tmp_path_factory):
    p = tmp_path_factory.mktemp("cells") / "tiny.toml"
    p.write_text(TINY)
    return p


@pytest.fixture(scope="module", autouse=True)
def stand_in_planner():
    with planned_by_stand_ins():
        yield


@pytest.fixture(scope="module")
def clean(cfg):
    """The file of one plain, uninterrupted sweep."""
    out = cfg.with_name("clean.h5")
    assert main(["sweep", str(cfg), "--out", str(out), *GRID]) == 0
    return out


def test_damaged_cells_are_recomputed_with_one_line_each_and_the_file_equals_a_clean_run(tmp_path, cfg, clean, capsys):
    out = tmp_path / "resumed.h5"
    # every cell into the work folder, not assembled: a sweep killed just before assembly
    code, err, _ = run(["sweep", cfg, "--out", out, "--cells", "0/1", *GRID], capsys)
    assert code == 0 and not out.exists(), err
    work = WorkDir.for_output(out)
    cell = [work.cell_path(i) for i in range(3)]
    with h5py.File(cell[2]) as fh:
        assert fh.attrs[CHECKSUM_ATTR] == cell_digest(fh)
    os.truncate(cell[0], cell[0].stat().st_size // 2)  # a truncated file: once blocked every resume
    flip_a_data_byte(cell[1], "mclf/final_error")  # readable, but not what was written
    with h5py.File(cell[1]) as fh:  # the damage is in the data: the stored summary no longer matches it
        assert fh.attrs[CHECKSUM_ATTR] != cell_digest(fh)

    code, err, _ = run(["sweep", cfg, "--out", out, *GRID], capsys)
    assert code == 0, err
    assert len(err) == 2, err  # one line per damaged cell, saying which and why (cell 3 was kept)
    assert "cell 1/3 (cell-00000.h5) cannot be read (" in err[0] and "truncated" in err[0], err
    assert "cell 2/3 (cell-00001.h5) does not match its checksum" in err[1], err
    assert all(line.endswith("recomputing it") for line in err)
    assert not work.path.exists()
    assert_equal_files(clean, out)


@pytest.mark.parametrize("path", ["plain", "job"])
def test_an_intact_cell_of_another_grid_point_is_recomputed_not_assembled(tmp_path, cfg, clean, capsys, path):
    # a whole, unchanged cell file copied over another's: its checksum holds, its config does not
    out = tmp_path / "copied.h5"
    code, err, _ = run(["sweep", cfg, "--out", out, "--cells", "0/1", *GRID], capsys)
    assert code == 0, err
    work = WorkDir.for_output(out)
    shutil.copyfile(work.cell_path(0), work.cell_path(1))
    assert work.check(1) is None  # the checksum alone cannot tell
    if path == "job":  # the job whose share it is finds it first
        code, err, _ = run(["sweep", cfg, "--out", out, "--cells", "1/3", *GRID], capsys)
        assert code == 0 and not out.exists(), err
        assert len(err) == 1 and "cell 2/3 (cell-00001.h5) holds the results of another grid point" in err[0], err
        assert err[0].endswith("recomputing it"), err
    code, err, _ = run(["sweep", cfg, "--out", out, *GRID], capsys)
    assert code == 0, err
    if path == "plain":
        assert len(err) == 1 and "cell 2/3 (cell-00001.h5) holds the results of another grid point" in err[0], err
    else:
        assert err == [], err
    assert_equal_files(clean, out)


def test_a_cell_damaged_after_it_was_checked_is_never_assembled(tmp_path, cfg, clean, capsys, monkeypatch):
    out = tmp_path / "o.h5"
    write_cell = WorkDir.write_cell

    def write_then_damage(self, i):  # the disk corrupts cell 2 right after it was written
        with write_cell(self, i) as fh:
            yield fh
        if i == 1:
            flip_a_data_byte(self.cell_path(i), "mclf/x0")

    monkeypatch.setattr(WorkDir, "write_cell", contextlib.contextmanager(write_then_damage))
    code, err, _ = run(["sweep", cfg, "--out", out, *GRID], capsys)
    assert code == 1 and len(err) == 1, err
    assert "cell 2/3 (cell-00001.h5) does not match its checksum" in err[0] and "not written" in err[0], err
    assert not out.exists()
    assert not WorkDir.for_output(out).cell_path(1).exists()  # removed; the others kept
    monkeypatch.undo()
    code, err, _ = run(["sweep", cfg, "--out", out, *GRID], capsys)  # recomputes cell 2 only
    assert code == 0 and err == [], err
    assert_equal_files(clean, out)


def test_two_cells_jobs_at_once_then_a_plain_sweep_equal_one_plain_run(tmp_path, cfg, clean, capsys):
    # two processes at once (the locks are the same for any number), the first with two cells
    out = tmp_path / "jobs.h5"
    script = tmp_path / "stand_in_planner.py"
    script.write_text(STAND_IN)
    jobs = [
        subprocess.Popen(
            [sys.executable, str(script), "sweep", str(cfg), "--out", str(out), "--cells", f"{i}/2", *GRID],
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
            text=True,
        )
        for i in range(2)
    ]
    results = [(p.wait(timeout=600), *p.communicate()) for p in jobs]
    for i, (code, stdout, stderr), cells in zip(range(2), results, ("1, 3", "2")):
        assert code == 0, stderr
        assert f"job {i}/2: its share is cells {cells} of 3" in stdout, stdout
    assert not out.exists()  # jobs never assemble
    assert len(list(WorkDir.for_output(out).path.glob("cell-*.h5"))) == 3
    code, err, stdout = run(["sweep", cfg, "--out", out, *GRID], capsys)
    assert code == 0 and err == [], err
    assert "plan" not in stdout  # every cell was there and verified: nothing planned or computed
    assert_equal_files(clean, out)


def test_cells_jobs_share_the_output_lock_and_a_plain_sweep_refuses_while_they_run(tmp_path, cfg, capsys):
    out = tmp_path / "o.h5"
    with output_lock(out, shared=True), output_lock(out, shared=True):  # two jobs at once
        code, err, _ = run(["sweep", cfg, "--out", out, *GRID], capsys)
        assert code == 2 and len(err) == 1 and "`sweep --cells` jobs" in err[0] and "lock" in err[0], err
    with output_lock(out):  # a plain sweep running: a job refuses at once
        code, err, _ = run(["sweep", cfg, "--out", out, "--cells", "0/2", *GRID], capsys)
        assert code == 2 and len(err) == 1 and f"process {os.getpid()}" in err[0], err
        with pytest.raises(OutputBusy):
            with output_lock(out, shared=True):
                pass
    assert sorted(p.name for p in tmp_path.iterdir()) == []  # the last holder removed the lock file


@pytest.mark.parametrize(
    "value, words",
    [
        ("3/3", "[0, N - 1] = [0, 2]"),
        ("1", "expected I/N"),
        ("a/3", "expected I/N"),
        ("0/0", "job count N"),
        ("1/2/3", "expected I/N"),
        ("0/1000001", "job count N"),
        ("", "expected I/N"),
        ("-1/2", "the job number I must be in [0, N - 1] = [0, 1]"),  # a value, not a flag
        ("0/-2", "job count N"),
    ],
)
def test_bad_cells_values_get_one_line_and_exit_2(tmp_path, cfg, capsys, value, words):
    code, err, _ = run(["sweep", cfg, "--out", tmp_path / "o.h5", "--cells", value, *GRID], capsys)
    assert code == 2 and len(err) == 1 and "--cells" in err[0] and words in err[0], err
    assert list(tmp_path.iterdir()) == []


def test_cells_with_force_is_refused(tmp_path, cfg, capsys):
    code, err, _ = run(["sweep", cfg, "--out", tmp_path / "o.h5", "--cells", "0/2", "--force", *GRID], capsys)
    assert code == 2 and len(err) == 1 and "--force: not with --cells" in err[0], err
    assert list(tmp_path.iterdir()) == []


def test_a_job_of_another_sweep_is_refused_and_the_record_is_made_once(tmp_path, cfg, capsys):
    work = WorkDir.for_output(tmp_path / "o.h5")
    assert work.start("sweep A") == "sweep A"
    assert work.start("sweep B") == "sweep A"  # a second start never replaces the record
    code, err, _ = run(["sweep", cfg, "--out", tmp_path / "o.h5", "--cells", "1/2", *GRID], capsys)
    assert code == 2 and len(err) == 1 and "unfinished work of a different sweep" in err[0], err
    assert "run a plain sweep with --force" in err[0]
    assert sorted(p.name for p in work.path.iterdir()) == ["sweep.json"]
