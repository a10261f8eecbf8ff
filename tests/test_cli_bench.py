"""`dubins-jax bench` and `bench planner`: every measurement runs and is reported (no timing
assertions), and a bad starts list is refused."""

import json

import pytest

from dubins_jax.cli import main


def test_bench_planner_smoke(capsys):
    # Small sizes, no timing assertions: the benchmark runs and reports every method.
    assert main(["bench", "planner", "--starts", "8", "--nlp-starts", "2", "--command-starts", "none", "--json"]) == 0
    report = json.loads(capsys.readouterr().out)
    res = report["results"]
    assert res["exact"]["gap_max"] == 0.0
    assert res["shooting"]["failed"] == 0 and res["shooting"]["plans_per_s"] > 0
    assert "nlp_ipopt" in res  # measured when casadi is installed, else marked skipped
    batch = report["exact_batch"]  # 10 x --starts in one batch (10⁵ from 1000); the block solver vs the reference
    assert batch["starts"] == 80 and batch["reference_starts"] == 8 and batch["bitwise_equal"]
    # the targets: the ratio to the NLP where it ran; no cold start measured without --command-starts 1
    t = report["targets"]
    assert t["shooting_over_nlp"]["target"] == 20.0
    assert t["cold_plan_s"] == {"value": None, "target": 10.0, "met": False}
    if "plans_per_s" in res["nlp_ipopt"]:
        ratio = res["shooting"]["plans_per_s"] / res["nlp_ipopt"]["plans_per_s"]
        assert t["shooting_over_nlp"]["value"] == pytest.approx(ratio)
    from dubins_jax.bench import format_planner

    out = format_planner(report)
    assert "target: shooting plans/s over the NLP's" in out
    assert ("(target >= 20x" in out) != ("no NLP" in out)
    assert "target: one plan from a cold start" in out and "not measured" in out


# The default run benchmarks these four of the controllers (the CLF, the CLF through the public
# contract, whose pair of alternating runs it needs, a tracker, and the plan's open loop): each of
# the others is the same loop (`bench_jax`) around a rollout program of its own, two compilations
# (float32 and float64) that test nothing new here, while every built-in's rollouts are tested in
# tests/test_controllers*.py.  The slow test runs them all, as `dubins-jax bench` does.
FEW = ("clf", "user_clf", "mclf", "open_loop")


def _bench_rollouts(capsys):
    """`bench` at small sizes, no timing assertions: every measurement runs and is reported, and
    the NumPy (and Numba, where installed) versions compute the same closed loop as the JAX CLF.
    Returns the report and its text form."""
    from dubins_jax.bench import format_rollouts
    from dubins_jax.bench.rollouts import CONTROLLERS

    assert main(["bench", "--samples", "64", "--steps", "40", "--repeats", "1", "--json"]) == 0
    report = json.loads(capsys.readouterr().out)
    r = report["results"]
    for name in (*CONTROLLERS, "numpy_clf", "numba_clf", "xla_fused_clf"):
        for suffix in ("", ":float64"):
            entry = r[name + suffix]
            assert entry["dtype"] == ("float32" if not suffix else "float64")
            assert "skipped" in entry or (entry["steps_per_s"] > 0 and entry["compile_s"] >= 0), name
    for suffix in ("", ":float64"):  # the alternating runs of clf and user_clf
        assert r["user_clf_pair" + suffix]["runs"] >= 1 and r["user_clf_pair" + suffix]["ratio"] > 0
    for name in ("numpy_clf", "numba_clf"):
        if "skipped" not in r[name]:
            for stat in ("captured", "reached", "final_error_median", "control_cost_mean"):
                assert r[name]["summary"][stat] == pytest.approx(r["clf"]["summary"][stat], rel=1e-4, abs=1e-5)
    assert report["ratios"]["summary_rel_diff_max"] <= 1e-3
    assert set(report["machine"]) >= {"cpu", "cores", "jax", "devices"}
    # the text form (what `bench` prints without --json) of the same report
    out = format_rollouts(report)
    assert "clf_over_numpy" in out and "mclf_time_per_step_over_clf" in out and "user_clf_over_clf" in out
    assert all(f"{c} " in out.split("temporary memory (float32): ")[1] for c in CONTROLLERS)
    # which window search the trackers ran, per dtype (the compiled kernel, or why not)
    assert set(report["search"]) == {"float32", "float64"}
    assert all(v.startswith(("compiled kernel", "pure JAX (")) for v in report["search"].values())
    assert "trackers' window search: float32 " in out
    return report, out


def test_bench_rollouts_smoke(capsys, monkeypatch):
    import dubins_jax.bench.rollouts as rollouts

    monkeypatch.setattr(rollouts, "CONTROLLERS", FEW)
    report, out = _bench_rollouts(capsys)
    r, q = report["results"], report["ratios"]
    assert r["mclf"]["steps_per_s"] > 0 and q["mclf_time_per_step_over_clf"] > 0
    # a built-in not measured has no ratio, and the text says so rather than failing
    for name in set(rollouts.BUILTIN_NAMES) - set(FEW):
        assert name not in r and q[f"{name}_time_per_step_over_clf"] is None
        assert f"{name}_time_per_step_over_clf: n/a" in out


@pytest.mark.slow
def test_bench_rollouts_smoke_every_controller(capsys):
    from dubins_jax.bench.rollouts import BUILTIN_NAMES

    report, out = _bench_rollouts(capsys)
    for name in BUILTIN_NAMES:
        for suffix in ("", ":float64"):
            assert report["ratios"][f"{name}_time_per_step_over_clf" + suffix] > 0, name
        assert f"{name}_time_per_step_over_clf: n/a" not in out


def test_bench_planner_refuses_a_bad_command_starts_list(capsys):
    assert main(["bench", "planner", "--command-starts", "1,x"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "--command-starts" in err[0]
