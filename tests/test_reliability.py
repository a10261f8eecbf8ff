"""Reliability: bad input, misuse and faults get one line and a non-zero exit,
and no command loses, overwrites or silently corrupts a result.

Most cases call `main` in-process and are refused before any computation; where a run
has to reach the plan or the writer, the plan and the exact solver are replaced by
stand-ins (monkeypatch), so the file stays fast. Subprocesses only where the process
itself is under test (a file-size limit).
"""
import errno
import json
import os
import pathlib
import subprocess
import sys
import warnings

import h5py
import jax
import jax.numpy as jnp
import numpy as np
import pytest

import dubins_jax.planning
import dubins_jax.results
import dubins_jax.study
from dubins_jax.cli import main
from dubins_jax.config import Config, ConfigError, from_dict, load_toml, with_overrides
from dubins_jax.disturbances import sample_keys
from dubins_jax.paper import format_table
from dubins_jax.planning import Plan
from dubins_jax.results import lock_path, output_lock, partial_path, remove_stale_partials
from dubins_jax.rollout import SimParams, as_params, dummy_reference, rollout_batch
from dubins_jax.statistics import summarize
from dubins_jax.study import check_plan, reference_steps, relative_gap

SMALL = """
samples = 64
horizon = 15.0
controllers = ["clf", "open_loop", "mclf"]
"""


@pytest.fixture
def cfg_file(tmp_path):
    p = tmp_path / "small.toml"
    p.write_text(SMALL)
    return p


def run(argv, capsys):
    """main(argv) → (exit code, stderr lines, stdout)."""
    try:
        code = main([str(a) for a in argv])
    except SystemExit as exc:  # argparse
        code = exc.code
    out, err = capsys.readouterr()
    return code, err.strip().splitlines(), out


def refused(argv, capsys, field, code=2):
    c, err, _ = run(argv, capsys)
    assert c == code, (c, err)
    assert len(err) == 1 and field in err[0], err
    return err[0]


def listing(folder):
    return sorted(p.name for p in folder.iterdir())


# ---------------------------------------------------------------- stand-in plans

def fake_plan(cfg, time=8.6895, converged=True):
    n = reference_steps(cfg)
    f = np.float32
    return Plan(x0=np.asarray(cfg.start.nominal, f), controls=np.zeros(n, f), states=np.zeros((n + 1, 3), f),
                time_to_orbit=f(time), join_index=np.int32(0), converged=np.bool_(converged),
                final_loss=f(time), direction=np.zeros(3, f), loss_history=np.zeros(2, f),
                grad_norm_history=np.zeros(2, f), knots_controls=np.zeros(3, f),
                knots_durations=np.zeros(3, f), word=np.int32(2))


class _Exact:
    def __init__(self, time):
        self.time = time


@pytest.fixture
def stand_in(monkeypatch):
    """Replace the planner and the exact solver: returns a setter for the plan's outcome."""
    state = {"time": 8.6895, "converged": True, "exact": 8.6895}

    def nominal_plan(cfg, dtype=None, n_steps=None):
        return fake_plan(cfg, state["time"], state["converged"])
    monkeypatch.setattr(dubins_jax.study, "nominal_plan", nominal_plan)
    monkeypatch.setattr(dubins_jax.planning, "exact_join", lambda x0, v, o: _Exact(state["exact"]))
    return state


# ---------------------------------------------------------------- 1. never overwrite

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


def test_study_and_sweep_refuse_an_existing_file_and_their_config(tmp_path, cfg_file, capsys):
    other = tmp_path / "notes.h5"
    other.write_text("precious")
    for cmd in (["study", cfg_file], ["sweep", cfg_file, "--grid", "seed=0,1"]):
        refused([*cmd, "--out", other, "--no-progress"], capsys, "--force")
        refused([*cmd, "--out", cfg_file, "--force", "--no-progress"], capsys, "input CONFIG")
    assert other.read_text() == "precious" and cfg_file.read_text() == SMALL
    assert listing(tmp_path) == ["notes.h5", "small.toml"]


def test_reproduce_refuses_a_folder_that_holds_files_unless_forced(tmp_path, capsys):
    out = tmp_path / "paper"
    out.mkdir()
    (out / "paper.h5").write_text("from another config")
    refused(["reproduce", "--out", out, "--samples", "4"], capsys, "--force")
    assert (out / "paper.h5").read_text() == "from another config"


def study_file(path, controllers=("clf",), n=8):
    """A minimal study results file (what plot needs), written without computing."""
    with h5py.File(path, "w") as fh:
        fh.attrs["config"] = json.dumps({**Config().to_dict(), "controllers": list(controllers)})
        for c in controllers:
            fh.create_dataset(f"{c}/final_error", data=np.ones(n, np.float32))
    return path


def test_plot_refuses_a_folder_that_holds_files_unless_forced(tmp_path, capsys):
    src = study_file(tmp_path / "s.h5")
    out = tmp_path / "figs"
    out.mkdir()
    (out / "success_rates.png").write_text("a figure I edited")
    refused(["plot", src, "--out", out], capsys, "--force")
    assert listing(out) == ["success_rates.png"]


# ---------------------------------------------------------------- 3. failed plans

@pytest.mark.parametrize("key", ["learning_rate", "penalty_start", "penalty_end", "effort_weight",
                                 "gap_tolerance"])
def test_non_finite_planner_settings_are_refused(tmp_path, cfg_file, capsys, key):
    out = tmp_path / "o.h5"
    refused(["study", cfg_file, "--out", out, "--set", f"planner.{key}=inf"], capsys, f"planner.{key}")
    assert not out.exists()


@pytest.mark.parametrize("outcome", [{"converged": False}, {"time": float("nan"), "converged": False},
                                     {"time": 9.5}, {"time": 7.0}],
                         ids=["unconverged", "nan", "gap_above", "faster_than_exact"])
def test_a_failed_plan_stops_the_study_with_one_line(tmp_path, cfg_file, capsys, stand_in, outcome):
    stand_in.update(outcome)
    out = tmp_path / "o.h5"
    line = refused(["study", cfg_file, "--out", out, "--no-progress"], capsys, "planner.allow_unconverged")
    assert "gap" in line and "converged" in line
    refused(["sweep", cfg_file, "--out", out, "--grid", "seed=0,1", "--no-progress"], capsys,
            "planner.allow_unconverged")
    assert listing(tmp_path) == ["small.toml"]  # no work folder either


def test_an_allowed_failed_plan_runs_and_every_study_stores_time_convergence_and_gap(
        tmp_path, cfg_file, capsys, stand_in):
    stand_in.update(time=9.0, converged=False)
    out = tmp_path / "o.h5"
    code, err, stdout = run(["study", cfg_file, "--out", out, "--no-progress", "--set", 'controllers=["clf"]',
                             "--set", "planner.allow_unconverged=true"], capsys)
    assert code == 0, err
    assert any("warning" in e and "allow_unconverged" in e for e in err), err
    assert "plan: time to orbit 9.0000 s, exact minimum 8.6895 s, gap 3.573%" in stdout
    with h5py.File(out) as fh:
        a = fh["plan"].attrs
        assert a["time_to_orbit"] == pytest.approx(9.0) and not a["converged"]
        assert a["exact_time"] == pytest.approx(8.6895) and a["gap"] == pytest.approx(0.03573, abs=1e-5)
        assert a["gap_tolerance"] == 0.02 and a["allow_unconverged"]


# ---------------------------------------------------------------- 4. seeds

def test_seeds_beyond_32_bits_are_refused_not_aliased(tmp_path, cfg_file, capsys):
    out = tmp_path / "o.h5"
    refused(["study", cfg_file, "--out", out, "--set", "seed=4294967296"], capsys, "seed = 4294967296")
    refused(["sweep", cfg_file, "--out", out, "--grid", "seed=0,4294967296"], capsys, "seed = 4294967296")
    refused(["reproduce", "--out", tmp_path / "p", "--seed", "4294967296"], capsys, "--seed")
    assert from_dict({"seed": 2**32 - 1}).seed == 2**32 - 1
    assert listing(tmp_path) == ["small.toml"]


# ---------------------------------------------------------------- 5. statistics

def test_finite_rate_counts_non_finite_final_errors_and_no_medians_are_printed():
    params = as_params(SimParams())
    x0s = jnp.asarray([[1e30, 1e30, 0.0], [10.0, 1.0, 2.9]], jnp.float32)
    out = rollout_batch("clf", params, x0s, sample_keys(jax.random.PRNGKey(0), np.arange(2)),
                        dummy_reference(), 20)
    assert not bool(out.metrics.finite[0]) and bool(out.metrics.finite[1])
    n = 5
    metrics = {"reached": np.zeros(n, bool), "captured": np.zeros(n, bool), "finite": np.ones(n, bool),
               "final_error": np.full(n, np.inf, np.float32), "control_cost": np.ones(n, np.float32),
               "t_reach": np.full(n, np.nan), "t_capture": np.full(n, np.nan), "lag": np.full(n, np.nan)}
    s = summarize(metrics)
    assert s["finite_rate"] == 0.0 and np.isnan(s["control_cost_median"]) and np.isnan(s["final_error_p95"])
    row = format_table({"clf": s}).splitlines()[-1]
    assert "1.000" not in row and "—" in row


def test_a_plan_start_already_on_c_has_gap_0(monkeypatch):
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        assert relative_gap(0.0, 0.0) == 0.0
        np.testing.assert_array_equal(relative_gap([0.0, 2.0], [0.0, 1.0]), [0.0, 1.0])
    monkeypatch.setattr(dubins_jax.planning, "exact_join", lambda x0, v, o: _Exact(0.0))
    cfg = from_dict({"start": {"nominal": [0.0, -2.0, 0.0]}})
    check = check_plan(cfg, fake_plan(cfg, time=0.0))
    assert check.gap == 0.0 and check.ok


# ---------------------------------------------------------------- 6. integers, space, write errors

@pytest.mark.parametrize("setting,field", [("samples=64.5", "samples"), ("tracker.window=2.5", "tracker.window"),
                                           ("samples=1e12", "samples"), ("seed=1.5", "seed"),
                                           ("tracker.lookahead=inf", "tracker.lookahead")])
def test_integer_fields_refuse_non_integral_and_huge_floats(tmp_path, cfg_file, capsys, setting, field):
    refused(["study", cfg_file, "--out", tmp_path / "o.h5", "--set", setting], capsys, field)
    assert listing(tmp_path) == ["small.toml"]


@pytest.mark.parametrize("limits,words", [((10_000, None), "is free"), ((10**15, 10_000), "ulimit -f"),
                                          (None, "of memory")], ids=["disk", "ulimit", "memory"])
def test_results_that_would_not_fit_are_refused_up_front(tmp_path, cfg_file, capsys, monkeypatch, limits, words):
    if limits is None:
        monkeypatch.setattr(dubins_jax.results, "available_memory", lambda: 1000)
    else:
        monkeypatch.setattr(dubins_jax.results, "free_space", lambda folder: limits)
    for argv in (["study", cfg_file, "--out", tmp_path / "o.h5"],
                 ["sweep", cfg_file, "--out", tmp_path / "o.h5", "--grid", "seed=0,1"],
                 ["reproduce", "--out", tmp_path / "p", "--samples", "64"]):
        line = refused([*argv, "--no-progress"], capsys, words)
        assert "need" in line
    assert listing(tmp_path) == ["small.toml"]


def test_a_write_error_is_one_line_and_the_partial_file_is_removed(tmp_path, cfg_file, capsys, monkeypatch,
                                                                    stand_in):
    def full_disk(fh, *args, **kwargs):
        fh.create_dataset("x", data=np.zeros(1000))
        raise OSError(errno.ENOSPC, "No space left on device")
    monkeypatch.setattr(dubins_jax.results, "write_study", full_disk)
    out = tmp_path / "o.h5"
    refused(["study", cfg_file, "--out", out, "--no-progress"], capsys, "No space left on device", code=1)
    assert listing(tmp_path) == ["small.toml"]


@pytest.fixture
def file_size_limit():
    """`ulimit -f` of 100 KiB for this process, for the length of one test."""
    import resource
    old = resource.getrlimit(resource.RLIMIT_FSIZE)
    resource.setrlimit(resource.RLIMIT_FSIZE, (100 * 1024, old[1]))
    try:
        yield
    finally:
        resource.setrlimit(resource.RLIMIT_FSIZE, old)


def test_a_file_size_limit_gets_one_line_not_a_crash(tmp_path, cfg_file, capsys, file_size_limit):
    # Up front: the study's estimate exceeds the limit.
    refused(["study", cfg_file, "--out", tmp_path / "o.h5", "--set", "samples=100000", "--no-progress"],
            capsys, "ulimit -f")
    # While writing: HDF5 fails on the write and again on close; one WriteFailed, no partial.
    with pytest.raises(dubins_jax.results.WriteFailed, match="File too large; the partial file was removed"):
        with dubins_jax.results.atomic_h5(tmp_path / "big.h5") as fh:
            fh.create_dataset("x", data=np.zeros(10**6))
    assert listing(tmp_path) == ["small.toml"]


# ---------------------------------------------------------------- 7. tracebacks → one line

def test_a_config_that_is_not_utf8_is_one_line(tmp_path, capsys):
    cfg = tmp_path / "latin1.toml"
    cfg.write_bytes(SMALL.encode() + "# température\n".encode("latin-1"))
    refused(["study", cfg, "--out", tmp_path / "o.h5"], capsys, "UTF-8")
    refused(["sweep", cfg, "--out", tmp_path / "o.h5", "--grid", "seed=0,1"], capsys, "UTF-8")


def test_a_duplicate_controller_is_refused_before_any_work(tmp_path, cfg_file, capsys):
    dup = ["--set", 'controllers=["clf", "mclf", "clf"]']
    refused(["study", cfg_file, "--out", tmp_path / "o.h5", *dup], capsys, "clf repeated")
    refused(["sweep", cfg_file, "--out", tmp_path / "o.h5", "--grid", "seed=0,1", *dup], capsys, "clf repeated")
    refused(["reproduce", "--out", tmp_path / "p", *dup], capsys, "clf repeated")
    assert listing(tmp_path) == ["small.toml"]


@pytest.mark.parametrize("where", ["file_as_folder", "proc"])
def test_an_unwritable_out_is_one_line_for_every_command(tmp_path, cfg_file, capsys, where):
    blocker = tmp_path / "blocker"
    blocker.write_text("a file, not a folder")
    base = blocker if where == "file_as_folder" else pathlib.Path("/proc")
    src = study_file(tmp_path / "s.h5")
    for argv in (["study", cfg_file, "--out", base / "o.h5"],
                 ["sweep", cfg_file, "--out", base / "o.h5", "--grid", "seed=0,1"],
                 ["reproduce", "--out", base / "paper"],
                 ["plot", src, "--out", base / "figs"]):
        refused([*argv, "--no-progress"] if argv[0] != "plot" else argv, capsys, "--out")
    assert listing(tmp_path) == ["blocker", "s.h5", "small.toml"]


@pytest.mark.parametrize("setting,field", [("tracker.window=1e9", "tracker.window"), ("horizon=1e9", "horizon"),
                                           ("horizon=1e308", "horizon"), ("dt=1e-300", "horizon")])
def test_huge_sizes_are_refused_not_an_overflow_error(tmp_path, cfg_file, capsys, setting, field):
    refused(["study", cfg_file, "--out", tmp_path / "o.h5", "--set", setting], capsys, field)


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


def test_ctrl_c_is_one_line_saying_what_was_kept(tmp_path, cfg_file, capsys, monkeypatch, stand_in):
    def interrupted(*args, **kwargs):
        raise KeyboardInterrupt
        yield  # a generator, like iter_chunks
    monkeypatch.setattr(dubins_jax.study, "iter_chunks", interrupted)
    out = tmp_path / "o.h5"
    code, err, _ = run(["study", cfg_file, "--out", out, "--no-progress", "--set", 'controllers=["clf"]'], capsys)
    assert code == 130
    assert err[-1].startswith("dubins-jax: interrupted;") and "nothing was written" in err[-1], err
    assert listing(tmp_path) == ["small.toml"]


def test_a_second_run_on_the_same_output_refuses_at_once_naming_the_lock(tmp_path, cfg_file, capsys):
    out = tmp_path / "o.h5"
    with output_lock(out):
        line = refused(["study", cfg_file, "--out", out, "--no-progress"], capsys, str(lock_path(out)))
        assert "in use by another dubins-jax run" in line and str(os.getpid()) in line
        refused(["sweep", cfg_file, "--out", out, "--grid", "seed=0,1", "--no-progress"], capsys, "lock")
    assert listing(tmp_path) == ["small.toml"]


# ---------------------------------------------------------------- 9. stale partials, bounds

def test_stale_partial_files_of_dead_processes_are_removed(tmp_path, cfg_file, capsys):
    out = tmp_path / "o.h5"
    out.write_text("someone's file")
    dead = subprocess.Popen([sys.executable, "-c", "pass"])
    dead.wait()
    stale = partial_path(out).with_name(partial_path(out).name.rsplit("-", 1)[0] + f"-{dead.pid}")
    live = stale.with_name(stale.name.rsplit("-", 1)[0] + f"-{os.getppid()}")
    stale.write_text("half a file")
    live.write_text("being written")
    refused(["study", cfg_file, "--out", out, "--no-progress"], capsys, "--force")
    assert not stale.exists() and live.exists() and out.read_text() == "someone's file"
    assert remove_stale_partials(out) == []


@pytest.mark.parametrize("setting", ["tracker.lookahead=1e9", "planner.iterations=1e9", "planner.n_intervals=1e9",
                                     "samples=3e9"])
def test_fields_have_documented_upper_bounds(tmp_path, cfg_file, capsys, setting):
    line = refused(["study", cfg_file, "--out", tmp_path / "o.h5", "--set", setting], capsys, setting.split("=")[0])
    assert "must be an integer in [" in line


# ---------------------------------------------------------------- 10. validation once, where it applies

def test_overrides_are_applied_first_and_validated_once_where_rules_apply(tmp_path):
    assert from_dict({"dt": 0.01}).dt == 0.01  # pure pursuit does not run
    with pytest.raises(ConfigError, match="pure_pursuit.distance"):
        from_dict({"dt": 0.01, "controllers": ["pure_pursuit"]})
    assert from_dict({"vehicle": {"speed": 0.4}}).vehicle.speed == 0.4  # no speed authority
    with pytest.raises(ConfigError, match="vehicle.v_min"):
        from_dict({"vehicle": {"speed": 0.4, "speed_authority": True}})
    sets = ["vehicle.speed_authority=true", "vehicle.speed=3.0", "vehicle.v_max=4.0"]
    a, b = with_overrides(Config(), sets), with_overrides(Config(), sets[::-1])
    assert a == b and a.vehicle.v_max == 4.0
    cfg = tmp_path / "pp.toml"
    cfg.write_text('dt = 0.01\ncontrollers = ["pure_pursuit"]\n')
    assert load_toml(cfg, overrides=["pure_pursuit.distance=0.5"]).pure_pursuit.distance == 0.5


# ---------------------------------------------------------------- 11. the library boundary

def _batch(s=4, width=3, dtype=jnp.float32):
    x0s = jnp.tile(jnp.asarray([10.0, 1.0, 2.9], dtype)[:width], (s, 1))
    return x0s, sample_keys(jax.random.PRNGKey(0), np.arange(s))


@pytest.mark.parametrize("case", ["no_samples", "starts_S_by_2", "short_reference", "negative_steps",
                                  "float_steps", "keys_mismatch", "unknown_controller"])
def test_rollout_batch_checks_its_arguments(case):
    params = as_params(SimParams())
    x0s, keys = _batch()
    args = dict(controller="mclf", x0s=x0s, keys=keys, ref=dummy_reference(200), n_steps=100)
    match = {"no_samples": "0 samples", "starts_S_by_2": r"\(S, 3\)", "short_reference": "n_steps \\+ 2",
             "negative_steps": "n_steps = -1", "float_steps": "n_steps", "keys_mismatch": "keys",
             "unknown_controller": "controller"}[case]
    if case == "no_samples":
        args.update(x0s=x0s[:0], keys=keys[:0])
    elif case == "starts_S_by_2":
        args.update(x0s=x0s[:, :2])
    elif case == "short_reference":
        args.update(ref=dummy_reference(50))
    elif case == "negative_steps":
        args.update(n_steps=-1)
    elif case == "float_steps":
        args.update(n_steps=10.0)
    elif case == "keys_mismatch":
        args.update(keys=keys[:2])
    else:
        args.update(controller="magic")
    err = TypeError if case == "float_steps" else ValueError
    with pytest.raises(err, match=match):
        rollout_batch(args["controller"], params, args["x0s"], args["keys"], args["ref"], args["n_steps"])


def test_rollout_batch_names_a_dtype_mismatch(x64):
    x0s, keys = _batch(dtype=jnp.float64)
    with pytest.raises(TypeError, match="float32 but x0s has dtype float64"):
        rollout_batch("clf", as_params(SimParams(), jnp.float32), x0s, keys, dummy_reference(), 10)


# ---------------------------------------------------------------- the hostile sweep (slow)

def hostile_cases(w):
    """170 bad inputs and misuses, relative to the current folder `w` (the files they need are
    made here): a list of argv."""
    pathlib.Path("c.toml").write_text('samples = 64\nhorizon = 15.0\ncontrollers = ["clf", "open_loop", "mclf"]\n')
    pathlib.Path("latin.toml").write_bytes(b'samples = 64\n# caf\xe9\n')
    pathlib.Path("bom.toml").write_bytes(b'\xef\xbb\xbfsamples = 64\n')
    pathlib.Path("dir.toml").mkdir()
    pathlib.Path("empty.h5").write_bytes(b"")
    pathlib.Path("blk").write_text("file")
    np.save("str.npy", np.array([["a", "b", "c"]])); np.save("one.npy", np.zeros(3)); np.save("zero.npy", np.zeros((0, 3)))
    np.save("inf.npy", np.array([[np.inf, 0, 0]])); np.save("obj.npy", np.array([[1, None, 2]], dtype=object), allow_pickle=True)
    np.save("c64.npy", np.ones((2, 3), np.complex64)); np.save("good.npy", np.array([[10.0, 1.0, 2.9]]))
    pathlib.Path("miss.csv").write_text("x,y,theta\n1,2,3\n4,5\n"); pathlib.Path("extra.csv").write_text("x,y,theta\n1,2,3,4\n")
    pathlib.Path("hdr.csv").write_text("a,b,c\n1,2,3\n"); pathlib.Path("emp.csv").write_text(""); pathlib.Path("nan.csv").write_text("x,y,theta\n1,nan,3\n")
    pathlib.Path("l1.csv").write_bytes(b"x,y,theta\n1,2,3\xe9\n")
    with h5py.File("plan.h5", "w") as fh:
        fh.attrs["config"] = json.dumps({"method": "shooting"}); fh.create_dataset("plan/x0", data=np.zeros((1, 3)))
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
    pathlib.Path("figs").mkdir(); pathlib.Path("figs/x.png").write_text("mine")
    pathlib.Path("pfold").mkdir(); pathlib.Path("pfold/paper.h5").write_text("other")

    S = ["study", "c.toml", "--out", "o.h5", "--no-progress"]
    W_ = ["sweep", "c.toml", "--out", "o.h5", "--no-progress", "--grid", "seed=0,1"]
    R = ["reproduce", "--out", "rp", "--no-progress"]
    P = ["plan", "--starts", "good.npy", "--out", "pl.h5"]
    sets = ["samples=0", "samples=-1", "samples=64.5", "samples=1e12", "samples=3e9", "samples=true", "samples=\"64\"",
            "seed=-1", "seed=4294967296", "seed=1.5", "seed=1e30", "horizon=0", "horizon=-1", "horizon=inf", "horizon=nan",
            "horizon=1e9", "horizon=1e308", "dt=0", "dt=1e-300", "dt=inf", "delta=0", "delta=inf",
            "controllers=[]", "controllers=\"clf\"", 'controllers=["clf","clf"]', 'controllers=["magic"]', "controllers=[1]",
            "vehicle.speed=0", "vehicle.speed=nan", "vehicle.speed=inf", "vehicle.turn_radius=-1", "vehicle.turn_radius=1e400",
            "vehicle.v_min=0", "vehicle.v_max=inf", "vehicle.speed_authority=1", "orbit.radius=0", "orbit.center=[1e400,0]",
            "orbit.center=[0]", "orbit.center=\"x\"", "start.nominal=[nan,0,0]", "start.nominal=[0,0]", "start.nominal=[inf,0,0]",
            "disturbance.kind=cauchy", "disturbance.scale=-1", "disturbance.scale=inf", "disturbance.start_sigma=[-1,0,0]",
            "disturbance.control_sigma=inf", "disturbance.process_sigma=[0,0,nan]", "disturbance.drift=[inf,0]",
            "clf.a=0.5", "clf.a=inf", "clf.eps=0", "clf.eps=inf", "tracker.lookahead=-1", "tracker.lookahead=1e9",
            "tracker.lookahead=2.5", "tracker.window=0", "tracker.window=1e9", "tracker.closeness=inf", "tracker.k_y=0",
            "tracker.k_theta=inf", "tracker.heading_sign=up", "tvlqr.r=0", "tvlqr.q=[1,1]", "vector_field.k_orbit=inf",
            "pure_pursuit.distance=0", "kanayama.k_x=nan", "planner.method=magic", "planner.n_intervals=0",
            "planner.n_intervals=1e9", "planner.iterations=-1", "planner.iterations=1e9", "planner.learning_rate=inf",
            "planner.learning_rate=-1", "planner.penalty_start=inf", "planner.penalty_end=inf", "planner.effort_weight=inf",
            "planner.effort_weight=nan", "planner.gap_tolerance=0", "planner.gap_tolerance=inf", "planner.allow_unconverged=1",
            "vehicle.wingspan=1", "wingspan=1", "a.b.c=1", "=1", "noequals", "vehicle=3", "grid.seed=1"]
    cases = [S + ["--set", x] for x in sets]
    cases += [R + ["--set", x] for x in ("samples=0", 'controllers=["clf","clf"]', "seed=4294967296", "horizon=1e9")]
    cases += [W_ + ["--set", x] for x in ('controllers=["clf","clf"]', "planner.learning_rate=inf", "tracker.window=1e9")]
    cases += [
        ["study", "latin.toml", "--out", "o.h5"], ["study", "dir.toml", "--out", "o.h5"], ["study", "nope.toml", "--out", "o.h5"],
        ["sweep", "latin.toml", "--out", "o.h5", "--grid", "seed=0,1"],
        S + ["--out", "blk/o.h5"], S + ["--out", "/proc/o.h5"], S + ["--out", "c.toml/o.h5"], S + ["--out", "."],
        S + ["--out", "c.toml", "--force"], S + ["--out", "s.h5"], S + ["--chunk", "0"], S + ["--chunk", "1e3"],
        S + ["--keep-trajectories", "65"], S + ["--keep-trajectories", "-1"],
        W_ + ["--out", "blk/o.h5"], W_ + ["--out", "/proc/o.h5"], W_ + ["--out", "c.toml", "--force"], W_ + ["--out", "s.h5"],
        ["sweep", "c.toml", "--out", "o.h5", "--grid", "seed=0,4294967296"], ["sweep", "c.toml", "--out", "o.h5", "--grid", "seed="],
        ["sweep", "c.toml", "--out", "o.h5", "--grid", "wing=1,2"], ["sweep", "c.toml", "--out", "o.h5", "--grid", "vehicle.turn_radius=1,-2"],
        ["sweep", "c.toml", "--out", "o.h5"], ["sweep", "c.toml", "--out", "o.h5", "--grid", "samples=64,1e12"],
        R + ["--out", "blk"], R + ["--out", "blk/sub"], R + ["--out", "/proc/paper"], R + ["--out", "pfold"],
        R + ["--samples", "0"], R + ["--seed", "-1"], R + ["--seed", "4294967296"],
        ["plot", "nope.h5"], ["plot", "empty.h5"], ["plot", "plan.h5", "--out", "f1"], ["plot", "noconf.h5", "--out", "f1"],
        ["plot", "badjson.h5", "--out", "f1"], ["plot", "trunc.h5", "--out", "f1"], ["plot", "nogrp.h5", "--out", "f1"],
        ["plot", "c.toml", "--out", "f1"], ["plot", "dir.toml", "--out", "f1"], ["plot", "s.h5", "--out", "figs"],
        ["plot", "s.h5", "--out", "blk"], ["plot", "s.h5", "--out", "blk/f"], ["plot", "s.h5", "--out", "/proc/f"],
        P[:2] + ["str.npy"] + P[3:], P[:2] + ["one.npy"] + P[3:], P[:2] + ["zero.npy"] + P[3:], P[:2] + ["inf.npy"] + P[3:],
        P[:2] + ["obj.npy"] + P[3:], P[:2] + ["c64.npy"] + P[3:], P[:2] + ["miss.csv"] + P[3:], P[:2] + ["extra.csv"] + P[3:],
        P[:2] + ["hdr.csv"] + P[3:], P[:2] + ["emp.csv"] + P[3:], P[:2] + ["nan.csv"] + P[3:], P[:2] + ["l1.csv"] + P[3:],
        P[:2] + ["dir.toml"] + P[3:], P[:2] + ["nope.npy"] + P[3:], P[:2] + ["c.toml"] + P[3:],
        ["plan", "--starts", "good.npy", "--out", "good.npy"], ["plan", "--starts", "good.npy", "--out", "good.npy", "--force"],
        ["plan", "--starts", "good.npy", "--out", "s.h5"], ["plan", "--starts", "good.npy", "--out", "blk/p.h5"],
        ["plan", "--starts", "good.npy", "--out", "/proc/p.h5"], ["plan", "--starts", "good.npy", "--out", "figs"],
        P + ["--dt", "0"], P + ["--dt", "nan"], P + ["--speed", "inf"], P + ["--turn-radius", "-1"], P + ["--center", "1"],
        P + ["--center", "inf,0"], P + ["--method", "magic"],
        ["bench", "planner", "--turn-radius", "0"], ["bench", "--samples", "0"], ["bench", "planner", "--seed", "4294967296"],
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
