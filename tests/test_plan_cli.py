"""`dubins-jax plan` and `dubins-jax bench planner`."""
import json

import h5py
import numpy as np
import pytest

from dubins_jax.cli import main

from conftest import EXACT_TIME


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


@pytest.mark.parametrize("args,field", [
    (["--starts", "{tmp}/garbage.npy"], "--starts"),
    (["--starts", "{tmp}/s.txt"], "--starts"),
    (["--starts", "{tmp}/nocols.csv"], "--starts"),
    (["--starts", "{starts}", "--turn-radius", "0"], "--turn-radius"),
    (["--starts", "{starts}", "--orbit-radius", "-1"], "--orbit-radius"),
    (["--starts", "{starts}", "--center", "1"], "--center"),
    (["--starts", "{starts}", "--dt", "nan"], "--dt"),
])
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


def test_bench_planner_smoke(capsys):
    # Small sizes, no timing assertions: the benchmark runs and reports every method.
    assert main(["bench", "planner", "--starts", "8", "--nlp-starts", "2", "--command-starts", "none",
                 "--json"]) == 0
    report = json.loads(capsys.readouterr().out)
    res = report["results"]
    assert res["exact"]["gap_max"] == 0.0
    assert res["shooting"]["failed"] == 0 and res["shooting"]["plans_per_s"] > 0
    assert "nlp_ipopt" in res  # measured when casadi is installed, else marked skipped


def test_bench_rollouts_smoke(capsys):
    # Small sizes, no timing assertions: every measurement runs and is reported, and the NumPy
    # (and Numba, where installed) versions compute the same closed loop as the JAX CLF.
    assert main(["bench", "--samples", "64", "--steps", "40", "--repeats", "1", "--json"]) == 0
    report = json.loads(capsys.readouterr().out)
    r = report["results"]
    for name in ("clf", "mclf", "open_loop", "numpy_clf", "numba_clf", "xla_fused_clf"):
        for suffix in ("", ":float64"):
            entry = r[name + suffix]
            assert entry["dtype"] == ("float32" if not suffix else "float64")
            assert "skipped" in entry or (entry["steps_per_s"] > 0 and entry["compile_s"] >= 0), name
    for name in ("numpy_clf", "numba_clf"):
        if "skipped" not in r[name]:
            for stat in ("captured", "reached", "final_error_median", "control_cost_mean"):
                assert r[name]["summary"][stat] == pytest.approx(r["clf"]["summary"][stat], rel=1e-4, abs=1e-5)
    assert report["ratios"]["summary_rel_diff_max"] <= 1e-3
    assert set(report["machine"]) >= {"cpu", "cores", "jax", "devices"}
    # the text form (what `bench` prints without --json) of the same report
    from dubins_jax.bench import format_rollouts
    out = format_rollouts(report)
    assert "clf_over_numpy" in out and "mclf_time_per_step_over_clf" in out and "user_clf_over_clf" in out


def test_bench_planner_refuses_a_bad_command_starts_list(capsys):
    assert main(["bench", "planner", "--command-starts", "1,x"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "--command-starts" in err[0]


def test_batch_sizes_share_one_compilation():
    # 20 and 200 starts pad to one bucket, and their grids round to one power of two.
    from dubins_jax import Orbit, PlannerOptions, Vehicle
    from dubins_jax.planning import batch, plan_grid_steps, plan_starts
    rng = np.random.default_rng(0)
    opts = PlannerOptions(method="exact")
    sizes = []
    for b in (20, 200):
        x = np.c_[rng.uniform(-9, 9, (b, 2)), rng.uniform(-3, 3, b)]
        x = x[np.hypot(x[:, 0], x[:, 1]) > 3]
        before = batch._exact_plans._cache_size()
        p = plan_starts(x, Vehicle(), Orbit(), 0.05, plan_grid_steps(20.0 + b / 100, 0.05), options=opts)
        sizes.append(batch._exact_plans._cache_size() - before)
        assert p.controls.shape[0] == x.shape[0]
    assert sizes[1] == 0  # the second size compiled nothing new
    assert plan_grid_steps(20.0, 0.05) == plan_grid_steps(22.0, 0.05) == 1024


def test_persistent_cache_never_changes_a_result(tmp_path):
    # Two fresh processes, the second loading what the first compiled: bitwise equal files.
    import os
    import subprocess
    import sys
    import h5py
    starts = tmp_path / "s.npy"
    np.save(starts, np.array([[10.0, 1.0, np.pi - 0.2], [6.0, -7.0, 0.5]]))
    env = {**os.environ, "DUBINS_JAX_CACHE_DIR": str(tmp_path / "cache")}
    env.pop("DUBINS_JAX_CACHE", None)
    outs = []
    for i in range(2):
        out = tmp_path / f"p{i}.h5"
        subprocess.run([sys.executable, "-m", "dubins_jax", "plan", "--starts", str(starts), "--method", "exact",
                        "--out", str(out)], env=env, check=True, capture_output=True)
        outs.append(out)
        if i == 0:
            assert any((tmp_path / "cache").iterdir())  # the first run filled the cache
    with h5py.File(outs[0]) as a, h5py.File(outs[1]) as b:
        for k in a["plan"]:
            np.testing.assert_array_equal(a["plan"][k][()], b["plan"][k][()], err_msg=k)
