"""What every command shares: bad input, misuse and faults get one line and a non-zero exit,
and no command loses, overwrites or silently corrupts a result (refusals before any work,
output folders and files, locks, stale partial files, Ctrl-C, multi-process settings).

Most cases call `main` in-process and are refused before any computation; where a run has
to reach the plan or the writer, the plan and the exact solver are replaced by stand-ins
(the `stand_in` fixture).  Subprocesses only where the process itself is under test (Ctrl-C
while importing, two processes)."""

import json
import os
import pathlib
import signal
import socket
import subprocess
import sys
import time

import h5py
import numpy as np
import pytest
from helpers import MODULE, QUICK, SMALL, STAND_IN, TINY, _run, assert_equal_files, listing, refused, run, study_file

import dubins_jax.planning
import dubins_jax.results
import dubins_jax.study
from dubins_jax.cli import main
from dubins_jax.config import Config, from_dict
from dubins_jax.results import lock_path, output_lock, partial_path, remove_stale_partials


def test_study_and_sweep_refuse_an_existing_file_and_their_config(tmp_path, quick_cfg, capsys):
    other = tmp_path / "notes.h5"
    other.write_text("precious")
    for cmd in (["study", quick_cfg], ["sweep", quick_cfg, "--grid", "seed=0,1"]):
        refused([*cmd, "--out", other, "--no-progress"], capsys, "--force")
        refused([*cmd, "--out", quick_cfg, "--force", "--no-progress"], capsys, "input CONFIG")
    assert other.read_text() == "precious" and quick_cfg.read_text() == QUICK
    assert listing(tmp_path) == ["notes.h5", "small.toml"]


@pytest.mark.parametrize(
    "outcome",
    [{"converged": False}, {"time": float("nan"), "converged": False}, {"time": 9.5}, {"time": 7.0}],
    ids=["unconverged", "nan", "gap_above", "faster_than_exact"],
)
def test_a_failed_plan_stops_the_study_with_one_line(tmp_path, quick_cfg, capsys, stand_in, outcome):
    stand_in.update(outcome)
    out = tmp_path / "o.h5"
    line = refused(["study", quick_cfg, "--out", out, "--no-progress"], capsys, "planner.allow_unconverged")
    assert "gap" in line and "converged" in line
    refused(
        ["sweep", quick_cfg, "--out", out, "--grid", "seed=0,1", "--no-progress"], capsys, "planner.allow_unconverged"
    )
    assert listing(tmp_path) == ["small.toml"]  # no work folder either


def test_seeds_beyond_32_bits_are_refused_not_aliased(tmp_path, quick_cfg, capsys):
    out = tmp_path / "o.h5"
    refused(["study", quick_cfg, "--out", out, "--set", "seed=4294967296"], capsys, "seed = 4294967296")
    refused(["sweep", quick_cfg, "--out", out, "--grid", "seed=0,4294967296"], capsys, "seed = 4294967296")
    refused(["reproduce", "--out", tmp_path / "p", "--seed", "4294967296"], capsys, "--seed")
    assert from_dict({"seed": 2**32 - 1}).seed == 2**32 - 1
    assert listing(tmp_path) == ["small.toml"]


@pytest.mark.parametrize(
    "limits,words",
    [((10_000, None), "is free"), ((10**15, 10_000), "ulimit -f"), (None, "of memory")],
    ids=["disk", "ulimit", "memory"],
)
def test_results_that_would_not_fit_are_refused_up_front(tmp_path, quick_cfg, capsys, monkeypatch, limits, words):
    if limits is None:
        monkeypatch.setattr(dubins_jax.results, "available_memory", lambda: 1000)
    else:
        monkeypatch.setattr(dubins_jax.results, "free_space", lambda folder: limits)
    for argv in (
        ["study", quick_cfg, "--out", tmp_path / "o.h5"],
        ["sweep", quick_cfg, "--out", tmp_path / "o.h5", "--grid", "seed=0,1"],
        ["reproduce", "--out", tmp_path / "p", "--samples", "64"],
    ):
        line = refused([*argv, "--no-progress"], capsys, words)
        assert "need" in line
    assert listing(tmp_path) == ["small.toml"]


def test_a_config_that_is_not_utf8_is_one_line(tmp_path, capsys):
    cfg = tmp_path / "latin1.toml"
    cfg.write_bytes(QUICK.encode() + "# température\n".encode("latin-1"))
    refused(["study", cfg, "--out", tmp_path / "o.h5"], capsys, "UTF-8")
    refused(["sweep", cfg, "--out", tmp_path / "o.h5", "--grid", "seed=0,1"], capsys, "UTF-8")


def test_a_duplicate_controller_is_refused_before_any_work(tmp_path, quick_cfg, capsys):
    dup = ["--set", 'controllers=["clf", "mclf", "clf"]']
    refused(["study", quick_cfg, "--out", tmp_path / "o.h5", *dup], capsys, "clf repeated")
    refused(["sweep", quick_cfg, "--out", tmp_path / "o.h5", "--grid", "seed=0,1", *dup], capsys, "clf repeated")
    refused(["reproduce", "--out", tmp_path / "p", *dup], capsys, "clf repeated")
    assert listing(tmp_path) == ["small.toml"]


@pytest.mark.parametrize("where", ["file_as_folder", "proc"])
def test_an_unwritable_out_is_one_line_for_every_command(tmp_path, quick_cfg, capsys, where):
    blocker = tmp_path / "blocker"
    blocker.write_text("a file, not a folder")
    base = blocker if where == "file_as_folder" else pathlib.Path("/proc")
    src = study_file(tmp_path / "s.h5")
    for argv in (
        ["study", quick_cfg, "--out", base / "o.h5"],
        ["sweep", quick_cfg, "--out", base / "o.h5", "--grid", "seed=0,1"],
        ["reproduce", "--out", base / "paper"],
        ["plot", src, "--out", base / "figs"],
    ):
        refused([*argv, "--no-progress"] if argv[0] != "plot" else argv, capsys, "--out")
    assert listing(tmp_path) == ["blocker", "s.h5", "small.toml"]


BAD_ARGS = [
    (["study", "{cfg}", "--out", "{cfg}/missing/out.h5"], "is a file, not a folder"),  # a missing folder is created
    (["study", "{tmp}/nope.toml", "--out", "{tmp}/o.h5"], "cannot be read"),
    (["study", "{cfg}", "--out", "{tmp}/o.h5", "--chunk", "0"], "--chunk"),
    (["study", "{cfg}", "--out", "{tmp}/o.h5", "--keep-trajectories", "301"], "--keep-trajectories"),
    (["study", "{cfg}", "--out", "{tmp}/o.h5", "--set", "clf.eps=-1"], "clf.eps"),
    (["sweep", "{cfg}", "--out", "{tmp}/o.h5", "--grid", "vehicle.wingspan=1,2"], "vehicle.wingspan"),
    (["sweep", "{cfg}", "--out", "{tmp}/o.h5", "--grid", "vehicle.turn_radius=1,-2"], "vehicle.turn_radius"),
    (["sweep", "{cfg}", "--out", "{tmp}/o.h5", "--grid", "tracker.lookahead="], "tracker.lookahead"),
    (["sweep", "{cfg}", "--out", "{tmp}/o.h5"], "--grid"),
    (["plot", "{tmp}/nope.h5"], "FILE"),
]


@pytest.mark.parametrize("args,field", BAD_ARGS, ids=[" ".join(a[:1] + a[3:]) for a, _ in BAD_ARGS])
def test_bad_arguments(tmp_path, cfg_file, capsys, args, field):
    argv = [a.format(cfg=cfg_file, tmp=tmp_path) for a in args]
    try:
        code = main(argv)
    except SystemExit as exc:
        code = exc.code
    assert code == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and field in err[0], err
    assert not (tmp_path / "o.h5").exists()


@pytest.mark.parametrize(
    "flags, needle",
    [
        (["falsify", "--spec", "t_reach<3"], "--spec = 't_reach<3'"),
        (["failure", "--spec", "not_reached", "--method", "bogus"], "--method"),
        (["failure", "--spec", "not_reached", "--budget", "5"], "--budget = 5"),
        (["falsify", "--spec", "not_reached", "--restarts", "0"], "--restarts = 0"),
        (["falsify", "--spec", "not_reached", "--refine", "-1"], "--refine = -1"),
        (["falsify", "--spec", "not_reached", "--controller", "nope"], "--controller = 'nope'"),
        (["falsify", "--spec", "t_reach>3.5"], "below the horizon"),
        (["failure", "--spec", "not_reached", "--method", "is", "--budget", "1000"], "--budget = 1000"),
    ],
)
def test_bad_flags_are_one_line_and_exit_2(tiny_config, tmp_path, capsys, flags, needle):
    out = tmp_path / "r.h5"
    code = _run([flags[0], str(tiny_config), *flags[1:], "--out", str(out)])
    err = capsys.readouterr().err.strip()
    assert code == 2
    assert len(err.splitlines()) == 1 and needle in err, err
    assert not out.exists()


@pytest.mark.parametrize("command", ["falsify", "failure"])
def test_a_starts_file_is_refused_not_ignored(tmp_path, capsys, command):
    # the start is part of z (Gaussian around start.nominal): a file's rows cannot be searched
    np.save(tmp_path / "s.npy", np.array([[10.0, 1.0, 3.0], [9.0, 2.0, 3.0]]))
    cfg = tmp_path / "c.toml"
    cfg.write_text('horizon = 3.0\ncontrollers = ["vector_field"]\n[start]\nfile = "s.npy"\n')
    out = tmp_path / "r.h5"
    assert _run([command, str(cfg), "--spec", "not_reached", "--out", str(out)]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "start.file = 's.npy'" in err, err
    assert not out.exists()


def test_no_command_writes_over_an_input_of_its_run_even_with_force(tmp_path, capsys, monkeypatch):
    # the start file and the user controller's module are inputs as the config is, reached by
    # their own names, a symlink, `./x` and a hard link; the refusal is the same with --force
    (tmp_path / "guarded_uc.py").write_text(MODULE)
    np.save(tmp_path / "starts.npy", np.tile([[10.0, 1.0, 2.9]], (4, 1)))
    body = 'horizon = 3.0\ncontrollers = ["clf", "guarded_uc:heading_p"]\n'
    study = tmp_path / "study.toml"
    study.write_text(body + '[start]\nfile = "starts.npy"\n')
    (tmp_path / "tune.toml").write_text(body)
    (tmp_path / "link.npy").symlink_to(tmp_path / "starts.npy")
    os.link(tmp_path / "guarded_uc.py", tmp_path / "hard.py")
    before = {p.name: p.read_bytes() for p in tmp_path.iterdir()}
    monkeypatch.chdir(tmp_path)
    for out, what in [
        ("starts.npy", "input start.file"),
        ("./link.npy", "input start.file"),
        (tmp_path / "guarded_uc.py", "'guarded_uc', the module of"),
        ("hard.py", "'guarded_uc', the module of"),
    ]:
        for cmd in (["study", study], ["sweep", study, "--grid", "seed=0,1"]):
            for force in ([], ["--force"]):
                refused([*cmd, "--out", out, *force, "--no-progress"], capsys, what)
    for out in ("guarded_uc.py", "hard.py"):
        tune = ["tune", "tune.toml", "--controller", "guarded_uc:heading_p", "--params", "gains.heading_p.k"]
        refused([*tune, "--out", out, "--force"], capsys, "'guarded_uc', the module of")
    (tmp_path / "t_objective.png").write_text(body)  # a config where tune would draw its figure
    tune = ["tune", "t_objective.png", "--controller", "clf", "--params", "clf.a", "--out", "t.h5", "--force"]
    refused(tune, capsys, "--out's figure = 't_objective.png': is this run's input CONFIG")
    before["t_objective.png"] = body.encode()
    assert {p.name: p.read_bytes() for p in tmp_path.iterdir()} == before


def test_an_empty_out_is_refused_not_taken_for_the_default(tmp_path, quick_cfg, capsys, monkeypatch):
    monkeypatch.chdir(tmp_path)
    study_file(tmp_path / "s.h5")
    np.save(tmp_path / "starts.npy", np.array([[10.0, 1.0, 2.9]]))
    for cmd in (
        ["study", quick_cfg],
        ["sweep", quick_cfg, "--grid", "seed=0,1"],
        ["tune", quick_cfg, "--controller", "clf", "--params", "clf.a"],
        ["falsify", quick_cfg, "--spec", "not_captured"],
        ["failure", quick_cfg, "--spec", "not_captured"],
        ["plot", "s.h5"],
        ["reproduce", "--force"],
        ["plan", "--starts", "starts.npy"],
    ):
        refused(
            [*cmd, "--out", "", "--no-progress"][: None if cmd[0] not in ("plot", "plan") else -1], capsys, "--out = ''"
        )
    assert listing(tmp_path) == ["s.h5", "small.toml", "starts.npy"]


def test_study_and_sweep_create_a_missing_output_folder(tmp_path, capsys):
    cfg = tmp_path / "small.toml"
    # SMALL as it is, and the sweep of test_device_invariance's SWEEP in the nested form: the programs
    # the other studies compiled, from the cache
    cfg.write_text(SMALL)
    out = tmp_path / "new" / "deeper" / "s.h5"
    assert main(["study", str(cfg), "--out", str(out), "--no-progress"]) == 0, capsys.readouterr().err
    assert out.is_file()
    sweep = tmp_path / "sweep.toml"
    sweep.write_text(SMALL + "\n[grid.vehicle]\nturn_radius = [1.0, 2.0]\n")
    out = tmp_path / "other" / "sw.h5"
    assert main(["sweep", str(sweep), "--out", str(out)]) == 0, capsys.readouterr().err
    with h5py.File(out) as fh:
        assert list(fh["summary"]["vehicle.turn_radius"][::3]) == [1.0, 2.0]
    err = capsys.readouterr().err
    # off a terminal the progress is a line per cell, counting sample-steps: 300 samples × 400 steps
    assert err.count("120,000 sample-steps") == 2 and "\r" not in err, err[-500:]


def test_a_failed_run_removes_the_folders_it_created(tmp_path, capsys, monkeypatch):
    import dubins_jax.cli.study as study_command

    cfg = tmp_path / "small.toml"
    cfg.write_text(SMALL)

    def interrupted(*a, **k):
        raise KeyboardInterrupt

    monkeypatch.setattr(study_command, "run_study_into", interrupted)
    (tmp_path / "kept").mkdir()
    out = tmp_path / "kept" / "new" / "deeper" / "s.h5"
    assert main(["study", str(cfg), "--out", str(out), "--no-progress"]) != 0
    assert not (tmp_path / "kept" / "new").exists() and (tmp_path / "kept").is_dir()


def test_an_output_under_a_file_is_refused_and_the_file_left_alone(tmp_path, capsys):
    cfg = tmp_path / "small.toml"
    cfg.write_text(SMALL)
    blocker = tmp_path / "notes.txt"
    blocker.write_text("mine")
    for command in ("study", "sweep"):
        argv = [command, str(cfg), "--out", str(blocker / "sub" / "o.h5"), "--no-progress"]
        assert main(argv + (["--grid", "seed=0,1"] if command == "sweep" else [])) == 2
        err = capsys.readouterr().err.strip().splitlines()
        assert len(err) == 1 and "is a file, not a folder" in err[0], err
        assert blocker.read_text() == "mine"


def test_a_second_run_on_the_same_output_refuses_at_once_naming_the_lock(tmp_path, quick_cfg, capsys):
    out = tmp_path / "o.h5"
    with output_lock(out):
        line = refused(["study", quick_cfg, "--out", out, "--no-progress"], capsys, str(lock_path(out)))
        assert "in use by another dubins-jax run" in line and str(os.getpid()) in line
        refused(["sweep", quick_cfg, "--out", out, "--grid", "seed=0,1", "--no-progress"], capsys, "lock")
    assert listing(tmp_path) == ["small.toml"]


def test_stale_partial_files_of_dead_processes_are_removed(tmp_path, quick_cfg, capsys):
    out = tmp_path / "o.h5"
    out.write_text("someone's file")
    dead = subprocess.Popen([sys.executable, "-c", "pass"])
    dead.wait()
    stale = partial_path(out).with_name(partial_path(out).name.rsplit("-", 1)[0] + f"-{dead.pid}")
    live = stale.with_name(stale.name.rsplit("-", 1)[0] + f"-{os.getppid()}")
    stale.write_text("half a file")
    live.write_text("being written")
    refused(["study", quick_cfg, "--out", out, "--no-progress"], capsys, "--force")
    assert not stale.exists() and live.exists() and out.read_text() == "someone's file"
    assert remove_stale_partials(out) == []


def test_ctrl_c_is_one_line_saying_what_was_kept(tmp_path, quick_cfg, capsys, monkeypatch, stand_in):
    def interrupted(*args, **kwargs):
        raise KeyboardInterrupt
        yield  # a generator, like iter_chunks

    monkeypatch.setattr(dubins_jax.study, "iter_chunks", interrupted)
    out = tmp_path / "o.h5"
    code, err, _ = run(["study", quick_cfg, "--out", out, "--no-progress", "--set", 'controllers=["clf"]'], capsys)
    assert code == 130
    assert err[-1].startswith("dubins-jax: interrupted;") and "nothing was written" in err[-1], err
    assert listing(tmp_path) == ["small.toml"]


def test_sigterm_inside_a_garbage_collector_callback_is_143_and_one_line(
    tmp_path, quick_cfg, capsys, monkeypatch, stand_in
):
    """A SIGTERM whose handler runs inside a gc callback (JAX's `_xla_gc_callback` runs at every
    collection): the exception raised there would be swallowed, with a traceback, and the run
    would go on to exit 130 as if it were Ctrl-C.  It is delivered again once the callback has
    returned, so the exit is 143 with one line."""
    import gc

    def callback(phase, info):
        if phase == "start" and not fired:
            fired.append(True)
            os.kill(os.getpid(), signal.SIGTERM)  # its handler runs here, inside the callback
            sum(range(1000))

    fired = []

    def chunks(*args, **kwargs):
        gc.callbacks.append(callback)
        try:
            gc.collect()
        finally:
            gc.callbacks.remove(callback)
        assert fired
        time.sleep(2)  # the signal, delivered again, interrupts this
        return
        yield  # a generator, like iter_chunks

    monkeypatch.setattr(dubins_jax.study, "iter_chunks", chunks)
    out = tmp_path / "o.h5"
    code, err, _ = run(["study", quick_cfg, "--out", out, "--no-progress", "--set", 'controllers=["clf"]'], capsys)
    assert code == 143, err
    assert len(err) == 1 and err[0].startswith("dubins-jax: terminated (SIGTERM);"), err
    assert listing(tmp_path) == ["small.toml"]


def test_a_signal_met_in_a_weak_reference_callback_is_delivered_again():
    """A collection also runs weak-reference callbacks (a `WeakValueDictionary` dropping a key,
    a `weakref.finalize`), which ignore exceptions as gc callbacks do: a handler that meets a
    signal below the standard library's weakref code delivers it again instead of raising it
    there. A plain frame raises."""
    import weakref

    from dubins_jax.cli.signals import _swallowed_in

    class Thing:
        pass

    seen = []
    thing = Thing()
    weakref.finalize(thing, lambda: seen.append(_swallowed_in(sys._getframe())))
    del thing  # the finaliser runs now, called from weakref.py
    assert seen == [True]
    assert not _swallowed_in(sys._getframe())


DUBINS_JAX = os.path.join(os.path.dirname(sys.executable), "dubins-jax")


# A shell's background job (and so a test run started with `&`) ignores SIGINT, and a child
# inherits that: the command would rightly go on ignoring it.  Ctrl-C at a terminal reaches a
# process whose SIGINT is the default, which is what these tests are about, so the command is
# exec'd from a tiny Python that first sets it to the default (kept across exec; a preexec_fn
# would make subprocess fork this multithreaded, JAX-importing process).
_EXEC_WITH_DEFAULT_SIGINT = (
    "import os, signal, sys; signal.signal(signal.SIGINT, signal.SIG_DFL); os.execv(sys.argv[1], sys.argv[1:])"
)


def _interrupt(cmd, when, cwd):
    p = subprocess.Popen(
        [sys.executable, "-c", _EXEC_WITH_DEFAULT_SIGINT, *cmd],
        cwd=cwd,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    when(p)
    p.send_signal(signal.SIGINT)
    _, err = p.communicate(timeout=120)
    return p.returncode, err


@pytest.mark.parametrize("delay", [0.2, 0.6, 1.2])
@pytest.mark.parametrize("prog", ["module", "script"])
def test_ctrl_c_while_importing_is_one_line_and_exit_130(tmp_path, prog, delay):
    """One line and exit 130, not a traceback: neither a KeyboardInterrupt turned into jaxlib's
    ImportError, nor one swallowed by a garbage-collector callback with the command running on,
    nor a SIGSEGV."""
    cmd = [sys.executable, "-m", "dubins_jax"] if prog == "module" else [DUBINS_JAX]
    code, err = _interrupt(
        cmd + ["plan", "--starts", "missing.npy", "--out", "p.h5"], lambda p: time.sleep(delay), tmp_path
    )
    if code == 2 and "missing.npy" in err:
        pytest.skip(f"the command finished its imports within {delay} s")
    if code != 130 and not any(m in err for m in ("/dubins_jax/", "/jax/", "jaxlib")):
        # Python's own start-up (the site module, runpy locating the module), before the
        # package's first line: no code of ours can run there
        pytest.skip(f"interrupted at {delay} s, before dubins_jax began importing")
    assert code == 130 and err.strip() == "dubins-jax: interrupted; nothing was written", (code, err)
    assert sorted(os.listdir(tmp_path)) == []


def test_ctrl_c_once_main_runs_cleans_up(tmp_path):
    """Once `main` runs, Ctrl-C raises again, so the lock and the partial file are removed."""
    # 32 starts, and the signal 50 ms after the lock appears: with the plan's programs already in
    # the compilation cache (from another test), 2 starts and 0.3 s let the plan finish first
    starts = np.array([[10.0, 1.0, 2.9], [-6.0, 4.0, 0.3]])
    np.save(tmp_path / "s.npy", np.tile(starts, (16, 1)) + np.arange(32)[:, None] * [0.1, 0.0, 0.0])
    lock = tmp_path / ".p.h5.lock"

    def when_locked(p):
        t0 = time.time()
        while not lock.exists() and p.poll() is None and time.time() - t0 < 100:
            time.sleep(0.01)
        time.sleep(0.05)

    code, err = _interrupt(
        [sys.executable, "-m", "dubins_jax", "plan", "--starts", "s.npy", "--out", "p.h5"], when_locked, tmp_path
    )
    assert code == 130, (code, err)
    assert err.strip().startswith("dubins-jax: interrupted;") and len(err.strip().splitlines()) == 1, err
    assert sorted(os.listdir(tmp_path)) == ["s.npy"]


def test_importing_the_package_installs_no_signal_handler():
    """Only the command line handles Ctrl-C its own way: a program that imports dubins_jax
    (its names, the cli package included) keeps Python's default SIGINT handler."""
    script = (
        "import signal, sys\n"
        "import dubins_jax\n"
        "assert 'jax' not in sys.modules, 'import dubins_jax imported jax'\n"
        "import dubins_jax.cli\n"
        "dubins_jax.Vehicle, dubins_jax.__version__\n"
        "handler = signal.getsignal(signal.SIGINT)\n"
        "assert handler is signal.default_int_handler, handler\n"
        "print('default')\n"
    )
    r = subprocess.run(
        [sys.executable, "-c", _EXEC_WITH_DEFAULT_SIGINT, sys.executable, "-c", script],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert r.returncode == 0 and r.stdout.strip() == "default", r.stdout + r.stderr


@pytest.mark.parametrize(
    "flags, env, words",
    [
        (["--coordinator", "localhost:1234"], {}, "--num-processes, --process-id: missing"),
        (["--coordinator", "localhost", "--num-processes", "2", "--process-id", "0"], {}, "expected HOST:PORT"),
        (["--coordinator", "h:99999", "--num-processes", "2", "--process-id", "0"], {}, "port in [1, 65535]"),
        (["--coordinator", "h:1234", "--num-processes", "2", "--process-id", "2"], {}, "--process-id = '2'"),
        (
            ["--coordinator", "h:1234", "--process-id", "0"],
            {"DUBINS_JAX_NUM_PROCESSES": "0"},
            "$DUBINS_JAX_NUM_PROCESSES = '0'",
        ),
        ([], {"DUBINS_JAX_PROCESS_ID": "1"}, "--coordinator, --num-processes: missing"),
    ],
)
@pytest.mark.parametrize("command", [["study"], ["sweep", "--grid", "seed=0,1"]])
def test_bad_process_settings_get_one_line_and_exit_2(tmp_path, capsys, monkeypatch, command, flags, env, words):
    for var, value in env.items():
        monkeypatch.setenv(var, value)
    cfg = tmp_path / "c.toml"
    cfg.write_text(TINY)
    code, err, _ = run([command[0], cfg, *command[1:], "--out", tmp_path / "o.h5", *flags], capsys)
    assert code == 2 and len(err) == 1 and words in err[0], err
    assert sorted(p.name for p in tmp_path.iterdir()) == ["c.toml"]


@pytest.mark.parametrize("value", ["0", "-1", "nan", "inf", "soon"])
def test_a_bad_coordinator_timeout_is_one_line_and_exit_2(tmp_path, capsys, value):
    cfg = tmp_path / "c.toml"
    cfg.write_text(TINY)
    code, err, _ = run(["study", cfg, "--out", tmp_path / "o.h5", "--coordinator-timeout", value], capsys)
    assert code == 2 and len(err) == 1 and f"--coordinator-timeout = {value!r}" in err[0], err
    assert sorted(p.name for p in tmp_path.iterdir()) == ["c.toml"]


def _waiting_process(tmp_path, port, process_id, *flags):
    """`study` as process `process_id` of 2 on localhost:`port`, its stderr piped."""
    cfg = tmp_path / "c.toml"
    cfg.write_text(TINY)
    return subprocess.Popen(
        [sys.executable, "-m", "dubins_jax", "study", str(cfg), "--out", str(tmp_path / "o.h5"), "--no-progress"]
        + ["--coordinator", f"localhost:{port}", "--num-processes", "2", "--process-id", str(process_id), *flags],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )


@pytest.mark.slow
def test_a_process_whose_coordinator_never_comes_says_so_and_gives_up(tmp_path):
    p = _waiting_process(tmp_path, _free_port(), 1, "--coordinator-timeout", "3")
    _, err = p.communicate(timeout=300)
    lines = err.strip().splitlines()
    assert p.returncode == 1, err
    assert len(lines) == 2, err
    assert lines[0].startswith("dubins-jax: process 1 of 2: waiting at localhost:") and "(process 0)" in lines[0]
    assert "giving up after 3 s" in lines[0]
    assert lines[1].startswith("dubins-jax: error: --coordinator = 'localhost:") and "gave up after 3 s" in lines[1]
    assert sorted(q.name for q in tmp_path.iterdir()) == ["c.toml"]


@pytest.mark.slow
def test_sigterm_while_waiting_for_the_coordinator_is_143_and_one_line(tmp_path):
    import threading

    p = _waiting_process(tmp_path, _free_port(), 1)
    watchdog = threading.Timer(240, p.kill)  # a process that never says it waits fails, not hangs
    watchdog.start()
    try:
        first = p.stderr.readline()  # the waiting line: the process now waits in jax.distributed
    finally:
        watchdog.cancel()
    assert first.startswith("dubins-jax: process 1 of 2: waiting at localhost:"), first
    p.send_signal(signal.SIGTERM)
    _, rest = p.communicate(timeout=120)
    assert p.returncode == 143, first + rest
    assert rest.strip() == "dubins-jax: terminated (SIGTERM); nothing was written", rest
    assert sorted(q.name for q in tmp_path.iterdir()) == ["c.toml"]


@pytest.mark.slow
def test_a_coordinator_port_in_use_is_one_line_naming_the_flag(tmp_path):
    with socket.socket(socket.AF_INET6) as holder:
        holder.setsockopt(socket.IPPROTO_IPV6, socket.IPV6_V6ONLY, 0)
        holder.bind(("::", 0))
        holder.listen()
        port = holder.getsockname()[1]
        p = _waiting_process(tmp_path, port, 0)
        _, err = p.communicate(timeout=300)
    assert p.returncode == 2, err
    assert err.strip() == (
        f"dubins-jax: error: --coordinator = 'localhost:{port}': process 0 cannot listen on localhost:{port} "
        "(Address already in use); choose a free port"
    ), err
    assert sorted(q.name for q in tmp_path.iterdir()) == ["c.toml"]


def _free_port():
    with socket.socket() as s:
        s.bind(("localhost", 0))
        return s.getsockname()[1]


@pytest.mark.slow
@pytest.mark.parametrize("command", [["study"], ["sweep", "--grid", "seed=0,1"]])
def test_two_processes_write_the_file_of_one(tmp_path, command):
    cfg = tmp_path / "c.toml"
    cfg.write_text(TINY)
    script = tmp_path / "stand_in.py"
    script.write_text(STAND_IN)
    argv = [sys.executable, str(script), command[0], str(cfg), *command[1:], "--no-progress"]
    one = subprocess.run([*argv, "--out", str(tmp_path / "one.h5")], capture_output=True, text=True, timeout=600)
    assert one.returncode == 0, one.stderr
    port = _free_port()
    # process 0 from the flags, process 1 from the environment
    procs = [
        subprocess.Popen(
            [
                *argv,
                "--out",
                str(tmp_path / "two.h5"),
                "--coordinator",
                f"localhost:{port}",
                "--num-processes",
                "2",
                "--process-id",
                "0",
            ],
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
            text=True,
        ),
        subprocess.Popen(
            [*argv, "--out", str(tmp_path / "two.h5")],
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
            text=True,
            env={
                **os.environ,
                "DUBINS_JAX_COORDINATOR": f"localhost:{port}",
                "DUBINS_JAX_NUM_PROCESSES": "2",
                "DUBINS_JAX_PROCESS_ID": "1",
            },
        ),
    ]
    outs = [p.communicate(timeout=600) for p in procs]
    for p, (_, stderr) in zip(procs, outs):
        assert p.returncode == 0, stderr
    assert "wrote" in outs[0][0] and "wrote" not in outs[1][0]  # process 0 alone writes
    assert_equal_files(tmp_path / "one.h5", tmp_path / "two.h5")
    with h5py.File(tmp_path / "two.h5") as fh:
        assert fh.attrs["process_count"] == 2 and fh.attrs["device_count"] == 2
    # process 1 wrote nothing: no partial, lock or work folder of its own is left
    assert sorted(p.name for p in tmp_path.iterdir()) == ["c.toml", "one.h5", "stand_in.py", "two.h5"]


def hostile_cases(w):
    """170 bad inputs and misuses, relative to the current folder `w` (the files they need are
    made here): a list of argv."""
    pathlib.Path("c.toml").write_text('samples = 64\nhorizon = 15.0\ncontrollers = ["clf", "open_loop", "mclf"]\n')
    pathlib.Path("latin.toml").write_bytes(b"samples = 64\n# caf\xe9\n")
    pathlib.Path("bom.toml").write_bytes(b"\xef\xbb\xbfsamples = 64\n")
    pathlib.Path("dir.toml").mkdir()
    pathlib.Path("empty.h5").write_bytes(b"")
    pathlib.Path("blk").write_text("file")
    np.save("str.npy", np.array([["a", "b", "c"]]))
    np.save("one.npy", np.zeros(3))
    np.save("zero.npy", np.zeros((0, 3)))
    np.save("inf.npy", np.array([[np.inf, 0, 0]]))
    np.save("obj.npy", np.array([[1, None, 2]], dtype=object), allow_pickle=True)
    np.save("c64.npy", np.ones((2, 3), np.complex64))
    np.save("good.npy", np.array([[10.0, 1.0, 2.9]]))
    pathlib.Path("miss.csv").write_text("x,y,theta\n1,2,3\n4,5\n")
    pathlib.Path("extra.csv").write_text("x,y,theta\n1,2,3,4\n")
    pathlib.Path("hdr.csv").write_text("a,b,c\n1,2,3\n")
    pathlib.Path("emp.csv").write_text("")
    pathlib.Path("nan.csv").write_text("x,y,theta\n1,nan,3\n")
    pathlib.Path("l1.csv").write_bytes(b"x,y,theta\n1,2,3\xe9\n")
    with h5py.File("plan.h5", "w") as fh:
        fh.attrs["config"] = json.dumps({"method": "shooting"})
        fh.create_dataset("plan/x0", data=np.zeros((1, 3)))
    with h5py.File("noconf.h5", "w") as fh:
        fh.create_dataset("x", data=[1])
    with h5py.File("badjson.h5", "w") as fh:
        fh.attrs["config"] = "{not json"
    with h5py.File("s.h5", "w") as fh:
        fh.attrs["config"] = json.dumps({**Config().to_dict(), "controllers": ["clf"]})
        fh.create_dataset("clf/final_error", data=np.ones(100000, np.float32))
    pathlib.Path("trunc.h5").write_bytes(pathlib.Path("s.h5").read_bytes()[:-300000])
    with h5py.File("nogrp.h5", "w") as fh:
        fh.attrs["config"] = json.dumps({**Config().to_dict(), "controllers": ["clf", "mclf"]})
        fh.create_dataset("clf/final_error", data=np.ones(3))
    pathlib.Path("figs").mkdir()
    pathlib.Path("figs/x.png").write_text("mine")
    pathlib.Path("pfold").mkdir()
    pathlib.Path("pfold/paper.h5").write_text("other")

    S = ["study", "c.toml", "--out", "o.h5", "--no-progress"]
    W_ = ["sweep", "c.toml", "--out", "o.h5", "--no-progress", "--grid", "seed=0,1"]
    R = ["reproduce", "--out", "rp", "--no-progress"]
    P = ["plan", "--starts", "good.npy", "--out", "pl.h5"]
    sets = [
        "samples=0",
        "samples=-1",
        "samples=64.5",
        "samples=1e12",
        "samples=3e9",
        "samples=true",
        'samples="64"',
        "seed=-1",
        "seed=4294967296",
        "seed=1.5",
        "seed=1e30",
        "horizon=0",
        "horizon=-1",
        "horizon=inf",
        "horizon=nan",
        "horizon=1e9",
        "horizon=1e308",
        "dt=0",
        "dt=1e-300",
        "dt=inf",
        "delta=0",
        "delta=inf",
        "controllers=[]",
        'controllers="clf"',
        'controllers=["clf","clf"]',
        'controllers=["magic"]',
        "controllers=[1]",
        "vehicle.speed=0",
        "vehicle.speed=nan",
        "vehicle.speed=inf",
        "vehicle.turn_radius=-1",
        "vehicle.turn_radius=1e400",
        "vehicle.v_min=0",
        "vehicle.v_max=inf",
        "vehicle.speed_authority=1",
        "orbit.radius=0",
        "orbit.center=[1e400,0]",
        "orbit.center=[0]",
        'orbit.center="x"',
        "start.nominal=[nan,0,0]",
        "start.nominal=[0,0]",
        "start.nominal=[inf,0,0]",
        "disturbance.kind=cauchy",
        "disturbance.scale=-1",
        "disturbance.scale=inf",
        "disturbance.start_sigma=[-1,0,0]",
        "disturbance.control_sigma=inf",
        "disturbance.process_sigma=[0,0,nan]",
        "disturbance.drift=[inf,0]",
        "clf.a=0.5",
        "clf.a=inf",
        "clf.eps=0",
        "clf.eps=inf",
        "tracker.lookahead=-1",
        "tracker.lookahead=1e9",
        "tracker.lookahead=2.5",
        "tracker.window=0",
        "tracker.window=1e9",
        "tracker.closeness=inf",
        "tracker.k_y=0",
        "tracker.k_theta=inf",
        "tracker.heading_sign=up",
        "tvlqr.r=0",
        "tvlqr.q=[1,1]",
        "vector_field.k_orbit=inf",
        "pure_pursuit.distance=0",
        "kanayama.k_x=nan",
        "planner.method=magic",
        "planner.n_intervals=0",
        "planner.n_intervals=1e9",
        "planner.iterations=-1",
        "planner.iterations=1e9",
        "planner.learning_rate=inf",
        "planner.learning_rate=-1",
        "planner.penalty_start=inf",
        "planner.penalty_end=inf",
        "planner.effort_weight=inf",
        "planner.effort_weight=nan",
        "planner.gap_tolerance=0",
        "planner.gap_tolerance=inf",
        "planner.allow_unconverged=1",
        "vehicle.wingspan=1",
        "wingspan=1",
        "a.b.c=1",
        "=1",
        "noequals",
        "vehicle=3",
        "grid.seed=1",
    ]
    cases = [S + ["--set", x] for x in sets]
    cases += [R + ["--set", x] for x in ("samples=0", 'controllers=["clf","clf"]', "seed=4294967296", "horizon=1e9")]
    cases += [
        W_ + ["--set", x] for x in ('controllers=["clf","clf"]', "planner.learning_rate=inf", "tracker.window=1e9")
    ]
    cases += [
        ["study", "latin.toml", "--out", "o.h5"],
        ["study", "dir.toml", "--out", "o.h5"],
        ["study", "nope.toml", "--out", "o.h5"],
        ["sweep", "latin.toml", "--out", "o.h5", "--grid", "seed=0,1"],
        S + ["--out", "blk/o.h5"],
        S + ["--out", "/proc/o.h5"],
        S + ["--out", "c.toml/o.h5"],
        S + ["--out", "."],
        S + ["--out", "c.toml", "--force"],
        S + ["--out", "s.h5"],
        S + ["--chunk", "0"],
        S + ["--chunk", "1e3"],
        S + ["--keep-trajectories", "65"],
        S + ["--keep-trajectories", "-1"],
        W_ + ["--out", "blk/o.h5"],
        W_ + ["--out", "/proc/o.h5"],
        W_ + ["--out", "c.toml", "--force"],
        W_ + ["--out", "s.h5"],
        ["sweep", "c.toml", "--out", "o.h5", "--grid", "seed=0,4294967296"],
        ["sweep", "c.toml", "--out", "o.h5", "--grid", "seed="],
        ["sweep", "c.toml", "--out", "o.h5", "--grid", "wing=1,2"],
        ["sweep", "c.toml", "--out", "o.h5", "--grid", "vehicle.turn_radius=1,-2"],
        ["sweep", "c.toml", "--out", "o.h5"],
        ["sweep", "c.toml", "--out", "o.h5", "--grid", "samples=64,1e12"],
        R + ["--out", "blk"],
        R + ["--out", "blk/sub"],
        R + ["--out", "/proc/paper"],
        R + ["--out", "pfold"],
        R + ["--samples", "0"],
        R + ["--seed", "-1"],
        R + ["--seed", "4294967296"],
        ["plot", "nope.h5"],
        ["plot", "empty.h5"],
        ["plot", "plan.h5", "--out", "f1"],
        ["plot", "noconf.h5", "--out", "f1"],
        ["plot", "badjson.h5", "--out", "f1"],
        ["plot", "trunc.h5", "--out", "f1"],
        ["plot", "nogrp.h5", "--out", "f1"],
        ["plot", "c.toml", "--out", "f1"],
        ["plot", "dir.toml", "--out", "f1"],
        ["plot", "s.h5", "--out", "figs"],
        ["plot", "s.h5", "--out", "blk"],
        ["plot", "s.h5", "--out", "blk/f"],
        ["plot", "s.h5", "--out", "/proc/f"],
        P[:2] + ["str.npy"] + P[3:],
        P[:2] + ["one.npy"] + P[3:],
        P[:2] + ["zero.npy"] + P[3:],
        P[:2] + ["inf.npy"] + P[3:],
        P[:2] + ["obj.npy"] + P[3:],
        P[:2] + ["c64.npy"] + P[3:],
        P[:2] + ["miss.csv"] + P[3:],
        P[:2] + ["extra.csv"] + P[3:],
        P[:2] + ["hdr.csv"] + P[3:],
        P[:2] + ["emp.csv"] + P[3:],
        P[:2] + ["nan.csv"] + P[3:],
        P[:2] + ["l1.csv"] + P[3:],
        P[:2] + ["dir.toml"] + P[3:],
        P[:2] + ["nope.npy"] + P[3:],
        P[:2] + ["c.toml"] + P[3:],
        ["plan", "--starts", "good.npy", "--out", "good.npy"],
        ["plan", "--starts", "good.npy", "--out", "good.npy", "--force"],
        ["plan", "--starts", "good.npy", "--out", "s.h5"],
        ["plan", "--starts", "good.npy", "--out", "blk/p.h5"],
        ["plan", "--starts", "good.npy", "--out", "/proc/p.h5"],
        ["plan", "--starts", "good.npy", "--out", "figs"],
        P + ["--dt", "0"],
        P + ["--dt", "nan"],
        P + ["--speed", "inf"],
        P + ["--turn-radius", "-1"],
        P + ["--center", "1"],
        P + ["--center", "inf,0"],
        P + ["--method", "magic"],
        ["bench", "planner", "--turn-radius", "0"],
        ["bench", "--samples", "0"],
        ["bench", "planner", "--seed", "4294967296"],
    ]
    return cases


@pytest.mark.slow
def test_hostile_cases_all_get_one_line_and_leave_the_folder_as_it_was(tmp_path, monkeypatch, capsys):
    """The README's count: every case exits non-zero with one line and writes nothing."""
    monkeypatch.chdir(tmp_path)
    cases = hostile_cases(tmp_path)

    def snapshot():
        return sorted((str(p), p.stat().st_size if p.is_file() else -1) for p in tmp_path.rglob("*"))

    failed = []
    for argv in cases:
        before = snapshot()
        code, err, _ = run(argv, capsys)
        if code in (0, None) or len(err) != 1 or snapshot() != before:
            failed.append((argv, code, err[-3:]))
    assert not failed, f"{len(failed)} of {len(cases)} failed: {failed}"
    assert len(cases) == 170
