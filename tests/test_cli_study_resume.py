"""A stopped `dubins-jax study` resumes: its finished chunks are kept beside the output,
verified (checksum and identity) and reused by the same command, so that the file equals an
uninterrupted run's; a different study's chunks are refused (or discarded with --force).

"Equal" is `helpers.assert_equal_files`: every dataset bit for bit, every attribute but those
that describe the run (its command line, time).  The planner and the exact solver are replaced
by stand-ins, here and in the subprocesses (`STAND_IN`): what is under test is where the
chunks go, not the plan.
"""

import errno
import json
import os
import shutil
import signal
import subprocess
import sys
import time

import h5py
import numpy as np
import pytest
from helpers import STAND_IN, TINY, assert_equal_files, flip_a_data_byte, listing, planned_by_stand_ins, run

import dubins_jax.cli.chunks
import dubins_jax.planning
import dubins_jax.study
from dubins_jax import study_keys
from dubins_jax.cli import main
from dubins_jax.cli.chunks import ChunkStore
from dubins_jax.config import from_dict
from dubins_jax.sweep import CHECKSUM_ATTR, cell_digest

# 16 samples in 4 chunks of 4; the first 6 samples keep their trajectories (chunks 1 and 2)
ARGS = ["--chunk", "4", "--keep-trajectories", "6", "--no-progress"]


@pytest.fixture(scope="module", autouse=True)
def stand_in_planner():
    with planned_by_stand_ins():
        yield


@pytest.fixture(scope="module")
def clean(tmp_path_factory):
    """(config, the file of one uninterrupted study, its stdout)."""
    folder = tmp_path_factory.mktemp("clean")
    cfg = folder / "tiny.toml"
    cfg.write_text(TINY)
    out = folder / "clean.h5"
    code = main(["study", str(cfg), "--out", str(out), *ARGS])
    assert code == 0
    return cfg, out


@pytest.fixture
def cfg(tmp_path, clean):
    p = tmp_path / "tiny.toml"
    shutil.copy(clean[0], p)
    return p


def chunk_dir(out):
    return out.with_name(f".{out.name}.chunks")


def stop_after(monkeypatch, k):
    """The next study stops (KeyboardInterrupt, as from Ctrl-C) once k chunks are computed."""
    real = dubins_jax.study.iter_chunks

    def iter_chunks(*args, **kwargs):
        for i, ch in enumerate(real(*args, **kwargs)):
            if i == k:
                raise KeyboardInterrupt
            yield ch

    monkeypatch.setattr(dubins_jax.study, "iter_chunks", iter_chunks)


def interrupted(tmp_path, cfg, capsys, monkeypatch, k, out=None, extra=()):
    """Run the study into `out` (default o.h5), stopped after k chunks; returns the output path."""
    out = out or tmp_path / "o.h5"
    with monkeypatch.context() as mp:
        stop_after(mp, k)
        code, err, _ = run(["study", cfg, "--out", out, *ARGS, *extra], capsys)
    assert code == 130, err
    return out


def test_an_uninterrupted_study_leaves_no_chunks_and_prints_only_the_table(tmp_path, cfg, clean, capsys):
    out = tmp_path / "o.h5"
    code, err, stdout = run(["study", cfg, "--out", out, *ARGS], capsys)
    assert code == 0 and err == [], err
    assert "resuming" not in stdout and stdout.splitlines()[-1].startswith(f"wrote {out} (16 samples")
    assert listing(tmp_path) == ["o.h5", "tiny.toml"]  # no chunk folder, no lock, no partial
    assert_equal_files(clean[1], out)


def test_skipped_chunks_leave_the_others_unchanged():
    cfg = from_dict({"samples": 10, "horizon": 5.0, "controllers": ["mclf"]})
    assert dubins_jax.study.chunk_ranges(cfg, chunk=4) == [(0, 4), (4, 4), (8, 2)]
    ref = dubins_jax.study.nominal_plan(cfg).reference()
    every = list(dubins_jax.study.iter_chunks(cfg, ref, study_keys(0), chunk=4, keep_trajectories=5))
    some = list(dubins_jax.study.iter_chunks(cfg, ref, study_keys(0), chunk=4, keep_trajectories=5, skip={0}))
    assert [c.start for c in some] == [4, 8] and [c.n for c in some] == [4, 2]
    for a, b in zip(every[1:], some):
        assert a.x0.tobytes() == b.x0.tobytes()
        for name, value in a.metrics["mclf"].items():
            assert value.tobytes() == b.metrics["mclf"][name].tobytes(), name
    assert some[0].states["mclf"].tobytes() == every[1].states["mclf"].tobytes()  # sample 4's trajectory


def test_an_interrupt_keeps_the_finished_chunks_and_the_rerun_resumes_from_them(
    tmp_path, cfg, clean, capsys, monkeypatch
):
    out = tmp_path / "o.h5"
    with monkeypatch.context() as mp:
        stop_after(mp, 3)
        code, err, _ = run(["study", cfg, "--out", out, *ARGS], capsys)
    assert code == 130
    assert err[-1] == (
        f"dubins-jax: interrupted; {str(out)!r} was not created; 3 of 4 chunks are finished and kept "
        f"in {str(chunk_dir(out))!r}; run the same command again to resume"
    ), err
    assert listing(chunk_dir(out)) == ["chunk-00000.h5", "chunk-00001.h5", "chunk-00002.h5", "study.json"]
    assert listing(tmp_path) == [".o.h5.chunks", "tiny.toml"]
    code, err, stdout = run(["study", cfg, "--out", out, *ARGS], capsys)
    assert code == 0 and err == [], err
    assert f"resuming from {str(chunk_dir(out))!r}: 3 of 4 chunks (12 of 16 samples) verified and reused" in stdout
    assert listing(tmp_path) == ["o.h5", "tiny.toml"]
    assert_equal_files(clean[1], out)


def test_an_interrupt_before_the_first_chunk_leaves_nothing(tmp_path, cfg, capsys, monkeypatch):
    out = tmp_path / "o.h5"
    with monkeypatch.context() as mp:
        stop_after(mp, 0)
        code, err, _ = run(["study", cfg, "--out", out, *ARGS], capsys)
    assert code == 130 and err[-1] == f"dubins-jax: interrupted; nothing was written ({str(out)!r} was not created)"
    assert listing(tmp_path) == ["tiny.toml"]


def full_disk_from_chunk(monkeypatch, k):
    """Writing chunk file k (from 0) and every one after fails as on a full disk."""
    real, calls = dubins_jax.cli.chunks.cell_digest, []

    def digest(fh):
        calls.append(fh)
        if len(calls) > k:
            raise OSError(errno.ENOSPC, "No space left on device")
        return real(fh)

    monkeypatch.setattr(dubins_jax.cli.chunks, "cell_digest", digest)


def test_a_write_error_keeps_the_finished_chunks_and_says_so(tmp_path, cfg, clean, capsys, monkeypatch):
    out = tmp_path / "o.h5"
    with monkeypatch.context() as mp:
        full_disk_from_chunk(mp, 0)  # the first chunk: nothing is kept, the folder goes
        code, err, _ = run(["study", cfg, "--out", out, *ARGS], capsys)
        assert code == 1 and len(err) == 1 and err[0].endswith("No space left on device; the partial file was removed")
        assert listing(tmp_path) == ["tiny.toml"]
    with monkeypatch.context() as mp:
        full_disk_from_chunk(mp, 2)
        code, err, _ = run(["study", cfg, "--out", out, *ARGS], capsys)
    assert code == 1 and len(err) == 1 and "cannot write" in err[0] and "chunk-00002.h5" in err[0], err
    assert err[0].endswith(
        f"2 of 4 chunks are finished and kept in {str(chunk_dir(out))!r}; run the same command again to resume"
    )
    assert listing(tmp_path) == [".o.h5.chunks", "tiny.toml"]
    code, err, stdout = run(["study", cfg, "--out", out, *ARGS], capsys)
    assert code == 0 and err == [] and "2 of 4 chunks (8 of 16 samples) verified and reused" in stdout, err
    assert_equal_files(clean[1], out)


def test_damaged_chunks_are_recomputed_with_one_line_each(tmp_path, cfg, clean, capsys, monkeypatch):
    out = interrupted(tmp_path, cfg, capsys, monkeypatch, 3)
    store = chunk_dir(out)
    os.truncate(store / "chunk-00000.h5", (store / "chunk-00000.h5").stat().st_size // 2)
    flip_a_data_byte(store / "chunk-00001.h5", "metrics/mclf/final_error")
    code, err, stdout = run(["study", cfg, "--out", out, *ARGS], capsys)
    assert code == 0 and len(err) == 2, err
    assert err[0].startswith("dubins-jax: chunk 1/4 (chunk-00000.h5) cannot be read (") and "truncated" in err[0], err
    assert "chunk 2/4 (chunk-00001.h5) does not match its checksum" in err[1], err
    assert all(line.endswith("; recomputing it") for line in err)
    assert "1 of 4 chunks (4 of 16 samples) verified and reused" in stdout
    assert not store.exists()
    assert_equal_files(clean[1], out)


def test_a_chunk_of_other_samples_or_of_another_study_is_not_reused(tmp_path, cfg, clean, capsys, monkeypatch):
    other = interrupted(tmp_path, cfg, capsys, monkeypatch, 1, out=tmp_path / "other.h5", extra=["--set", "seed=5"])
    out = interrupted(tmp_path, cfg, capsys, monkeypatch, 3)
    store = chunk_dir(out)
    # each file is whole and matches its checksum, but it is not the chunk of its place
    shutil.copy(store / "chunk-00000.h5", store / "chunk-00001.h5")
    shutil.copy(chunk_dir(other) / "chunk-00000.h5", store / "chunk-00002.h5")
    for name in ("chunk-00001.h5", "chunk-00002.h5"):
        with h5py.File(store / name) as fh:
            assert fh.attrs[CHECKSUM_ATTR] == cell_digest(fh)
    code, err, stdout = run(["study", cfg, "--out", out, *ARGS], capsys)
    assert code == 0 and len(err) == 2, err
    assert err[0] == (
        "dubins-jax: chunk 2/4 (chunk-00001.h5) holds chunk 1, samples [0, 4), not samples [4, 8); recomputing it"
    )
    assert err[1] == (
        "dubins-jax: chunk 3/4 (chunk-00002.h5) belongs to a different study (made with a different config); "
        "recomputing it"
    )
    assert "1 of 4 chunks (4 of 16 samples) verified and reused" in stdout
    assert_equal_files(clean[1], out)


def test_chunks_computed_against_another_plan_are_recomputed(tmp_path, cfg, clean, capsys, monkeypatch):
    out = interrupted(tmp_path, cfg, capsys, monkeypatch, 2)
    real = dubins_jax.study.nominal_plan

    def another_plan(*args, **kwargs):  # a bit different from the one the chunks were made with
        plan = real(*args, **kwargs)
        return plan._replace(controls=plan.controls + 1e-3)

    with monkeypatch.context() as mp:
        mp.setattr(dubins_jax.study, "nominal_plan", another_plan)
        code, err, _ = run(["study", cfg, "--out", out, *ARGS], capsys)
    assert code == 0 and len(err) == 2 and all("was computed against a different nominal plan" in e for e in err), err
    assert not chunk_dir(out).exists()


def test_chunks_of_a_different_study_are_refused_and_force_discards_them(tmp_path, cfg, clean, capsys, monkeypatch):
    out = interrupted(tmp_path, cfg, capsys, monkeypatch, 2, extra=["--set", "seed=5"])
    store = chunk_dir(out)
    before = {p.name: p.read_bytes() for p in store.iterdir()}
    for extra, what in (
        ((), "made with a different config"),
        (["--set", "seed=5", "--chunk", "8"], "made with a different chunk size"),
        (["--set", "seed=5", "--keep-trajectories", "2"], "made with a different --keep-trajectories"),
    ):
        code, err, _ = run(["study", cfg, "--out", out, *ARGS, *extra], capsys)
        assert code == 2 and len(err) == 1, err
        assert f"{str(store)!r} holds unfinished chunks of a different study ({what}" in err[0], err
        assert "pass --force to discard them" in err[0]
        assert not out.exists() and {p.name: p.read_bytes() for p in store.iterdir()} == before
    code, err, stdout = run(["study", cfg, "--out", out, *ARGS, "--force"], capsys)
    assert code == 0 and len(err) == 1 and err[0].startswith("dubins-jax: discarded the unfinished chunks"), err
    assert "resuming" not in stdout and not store.exists()
    assert_equal_files(clean[1], out)


def test_force_still_guards_the_output_and_a_forced_rerun_resumes(tmp_path, cfg, clean, capsys, monkeypatch):
    out = tmp_path / "o.h5"
    out.write_text("someone's file")
    code, err, _ = run(["study", cfg, "--out", out, *ARGS], capsys)
    assert code == 2 and len(err) == 1 and "pass --force to replace it" in err[0], err
    interrupted(tmp_path, cfg, capsys, monkeypatch, 2, extra=["--force"])
    assert out.read_text() == "someone's file"  # an interrupted run replaces nothing
    code, err, _ = run(["study", cfg, "--out", out, *ARGS], capsys)  # the chunks do not lift the guard
    assert code == 2 and "pass --force to replace it" in err[0], err
    assert len(ChunkStore(out, "", 4).files()) == 2
    code, err, stdout = run(["study", cfg, "--out", out, *ARGS, "--force"], capsys)
    assert code == 0 and err == [], err
    assert "2 of 4 chunks (8 of 16 samples) verified and reused" in stdout
    assert_equal_files(clean[1], out)


# ---------------------------------------------------------------- real signals, in a subprocess

# The study stops (sleeps) when it asks for its third chunk: the first two are then kept.
_STOP_AT_THE_THIRD_CHUNK = """
import time

import dubins_jax.study

_real_iter_chunks = dubins_jax.study.iter_chunks


def _iter_chunks(*args, **kwargs):
    for i, ch in enumerate(_real_iter_chunks(*args, **kwargs)):
        if i == 2:
            time.sleep(600)  # until the test's signal
        yield ch


dubins_jax.study.iter_chunks = _iter_chunks
"""

# A shell's background job ignores SIGINT, and a child inherits that; Ctrl-C at a terminal reaches
# a process whose SIGINT is the default, so the script is exec'd with the default restored.
_EXEC_WITH_DEFAULT_SIGINT = (
    "import os, signal, sys; signal.signal(signal.SIGINT, signal.SIG_DFL); os.execv(sys.argv[1], sys.argv[1:])"
)


def _stopped(tmp_path, cfg, sig):
    """Run the study in a subprocess, send `sig` once two chunks are kept; (code, stderr)."""
    script = tmp_path / "stopping_study.py"
    script.write_text(_STOP_AT_THE_THIRD_CHUNK + STAND_IN)
    out = tmp_path / "o.h5"
    p = subprocess.Popen(
        [sys.executable, "-c", _EXEC_WITH_DEFAULT_SIGINT, sys.executable, str(script), "study", str(cfg)]
        + ["--out", str(out), *ARGS],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    try:
        second = chunk_dir(out) / "chunk-00001.h5"  # appears by rename: complete once it exists
        t0 = time.monotonic()
        while not second.exists() and p.poll() is None and time.monotonic() - t0 < 300:
            time.sleep(0.02)
        assert second.exists(), p.communicate()
        p.send_signal(sig)
        _, err = p.communicate(timeout=120)
    finally:
        if p.poll() is None:
            p.kill()
            p.communicate()
    return p.returncode, err


def test_kill_9_mid_run_then_the_same_command_gives_the_uninterrupted_file(tmp_path, cfg, clean, capsys):
    code, _ = _stopped(tmp_path, cfg, signal.SIGKILL)
    assert code == -signal.SIGKILL
    out = tmp_path / "o.h5"
    assert not out.exists()
    assert listing(chunk_dir(out)) == ["chunk-00000.h5", "chunk-00001.h5", "study.json"]
    code, err, stdout = run(["study", cfg, "--out", out, *ARGS], capsys)
    assert code == 0 and err == [], err
    assert "2 of 4 chunks (8 of 16 samples) verified and reused" in stdout
    # the dead run's partial file and lock are gone, and so are the chunks
    assert listing(tmp_path) == ["o.h5", "stopping_study.py", "tiny.toml"]
    assert_equal_files(clean[1], out)


# slow: a real SIGINT to a subprocess; the in-process interrupt test checks the same chunks and message
@pytest.mark.slow
def test_ctrl_c_mid_run_keeps_the_finished_chunks_and_says_the_rerun_resumes(tmp_path, cfg, clean, capsys):
    code, err = _stopped(tmp_path, cfg, signal.SIGINT)
    out = tmp_path / "o.h5"
    assert code == 130, err
    assert err.strip().splitlines()[-1] == (
        f"dubins-jax: interrupted; {str(out)!r} was not created; 2 of 4 chunks are finished and kept "
        f"in {str(chunk_dir(out))!r}; run the same command again to resume"
    ), err
    assert listing(tmp_path) == [".o.h5.chunks", "stopping_study.py", "tiny.toml"]  # no partial, no lock
    assert listing(chunk_dir(out)) == ["chunk-00000.h5", "chunk-00001.h5", "study.json"]
    code, err, _ = run(["study", cfg, "--out", out, *ARGS], capsys)
    assert code == 0 and err == [], err
    assert_equal_files(clean[1], out)
    with h5py.File(out) as fh:  # the kept trajectories came back from the chunks too
        assert fh["mclf/trajectories/states"].shape[0] == 6 and np.isfinite(fh["mclf/trajectories/states"][()]).all()


def test_chunks_of_another_software_version_are_refused(tmp_path, cfg, capsys, monkeypatch):
    out = interrupted(tmp_path, cfg, capsys, monkeypatch, 1)
    record = chunk_dir(out) / "study.json"
    identity = json.loads(record.read_text())
    identity["software"]["version"] = "0.0.1"  # as if an older dubins-jax had made them
    record.write_text(json.dumps(identity, sort_keys=True))
    code, err, _ = run(["study", cfg, "--out", out, *ARGS], capsys)
    assert code == 2 and len(err) == 1 and "(made with another dubins-jax, JAX or backend)" in err[0], err
    assert listing(chunk_dir(out)) == ["chunk-00000.h5", "study.json"]
