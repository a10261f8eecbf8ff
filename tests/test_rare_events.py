"""Rare failures: margins whose sign is the metric's, each estimator against a
known answer (a limit state linear in z, p = Φ(−β) exactly) and against plain Monte Carlo on
a rollout, falsify's design point, and the two commands' errors and JSON."""
import json
import math

import h5py
import jax
import numpy as np
import pytest

from dubins_jax.config import from_dict
from dubins_jax.rare_events import (batch_margin, linear_limit_state, parse_spec, problem_from_config,
                                    rollout_limit_state, spec_failed)
from dubins_jax.rare_events.estimators import (cross_entropy, estimate, importance_sampling, monte_carlo,
                                               subset_simulation)
from dubins_jax.rare_events.falsify import FalsifyOptions, falsify, normal_sf


def test_parse_spec():
    assert parse_spec("not_captured").kind == "not_captured"
    assert parse_spec("t_reach>12.5") == ("t_reach", 12.5, "t_reach>12.5")
    assert parse_spec("final_error > 0.3").threshold == 0.3
    for bad in ("captured", "t_reach>", "t_reach>-1", "final_error>nan", "t_reach<3"):
        with pytest.raises(ValueError, match="--spec"):
            parse_spec(bad)


# ---------------------------------------------------------------- known answers

BETA = 4.75  # p = Φ(−4.75) = 1.017e-6


@pytest.mark.parametrize("dim", [3, 100])
def test_falsify_finds_the_design_point_of_a_linear_limit_state(dim):
    a = np.ones(dim) / math.sqrt(dim)
    res = falsify(linear_limit_state(BETA, dim, a), jax.random.PRNGKey(0))
    assert res.found and res.g <= 0
    assert res.beta == pytest.approx(BETA, rel=5e-3)
    assert res.z @ a / np.linalg.norm(res.z) > 0.99  # along the normal: the design point
    assert res.form_p == pytest.approx(normal_sf(BETA), rel=0.05)


@pytest.mark.parametrize("method", ["is", "ce", "subset"])
@pytest.mark.parametrize("dim", [3, 100])
def test_each_method_on_a_linear_limit_state(method, dim):
    """p = Φ(−β) exactly: the estimate is within 4 reported CoVs, its interval holds p, and the
    CoV is at most 0.3 within 30,000 evaluations."""
    p = normal_sf(BETA)
    ls = linear_limit_state(BETA, dim, np.arange(1, dim + 1))
    est = estimate(method, ls, jax.random.PRNGKey(7), 30_000)
    assert est.rollouts <= 30_000
    assert abs(est.p - p) <= 4 * est.cov * p, est.line()
    assert est.ci[0] <= p <= est.ci[1], est.line()
    assert est.cov <= 0.3


def test_monte_carlo_on_a_linear_limit_state():
    p = normal_sf(2.5)
    est = monte_carlo(linear_limit_state(2.5, 4), jax.random.PRNGKey(1), 50_000)
    assert est.ci[0] <= p <= est.ci[1]
    assert est.cov == pytest.approx(math.sqrt((1 - est.p) / (50_000 * est.p)))
    assert est.info["min_failure_norm"] >= 2.5  # no failure lies closer than the design point


def test_subset_simulation_cov_counts_chain_correlation():
    """Au & Beck's γ_j > 0 along correlated chains: the reported CoV is above the
    independent-sample value √(Σ (1 − p0)/(N p0))."""
    est = subset_simulation(linear_limit_state(BETA, 3), jax.random.PRNGKey(3), n_per_level=2000)
    levels = len(est.info["p_levels"])
    independent = math.sqrt(levels * 0.9 / (2000 * 0.1))
    assert np.all(est.info["gammas"][1:] > 0)
    assert est.cov > independent
    assert est.info["cov_upper"] >= est.cov
    assert est.rollouts == 2000 + (levels - 1) * 1800


def test_importance_sampling_counts_falsify_rollouts():
    ls = linear_limit_state(BETA, 3)
    fal = falsify(ls, jax.random.PRNGKey(0), FalsifyOptions(restarts=4, steps=120))
    est = importance_sampling(ls, jax.random.PRNGKey(1), 5000, falsification=fal)
    assert est.rollouts == 5000 and est.info["falsify_rollouts"] == fal.rollouts
    with pytest.raises(RuntimeError, match="budget"):
        importance_sampling(ls, jax.random.PRNGKey(1), int(fal.rollouts), falsification=fal)


def test_cross_entropy_mean_moves_to_the_failure_region():
    est = cross_entropy(linear_limit_state(BETA, 3), jax.random.PRNGKey(2), 10_000, n_per_level=2000)
    assert est.info["adapted"]
    assert est.info["means"][-1][0] > BETA - 0.5


# ---------------------------------------------------------------- rollouts

def test_margin_signs_agree_with_the_metrics():
    """g ≤ 0 exactly when the boolean metric computed inside the scan says failed, for every
    spec, on 2,048 samples with both outcomes common (inflated offsets, per-step noise)."""
    from dubins_jax.latent import rollout_z
    cfg = from_dict({"horizon": 10.0, "controllers": ["vector_field"], "disturbance": {"control_sigma": 0.1}})
    prob = problem_from_config(cfg, "vector_field", parse_spec("not_reached"))
    z = 2.0 * jax.random.normal(jax.random.PRNGKey(0), (2048, prob.dim))
    out = rollout_z("vector_field", prob.params, prob.x0, z, prob.ref, prob.n_steps, noisy=prob.noisy,
                    keep_trajectory=True)
    p = prob.params
    texts = ("not_reached", "not_captured", "t_reach>8.0", "t_reach>8.525", "final_error>0.2")
    specs = [parse_spec(t) for t in texts]
    # every spec in one compiled program (and one for the gradients)
    margins = jax.jit(lambda s: [batch_margin(sp, s, p.orbit, p.delta, p.dt, prob.n_steps) for sp in specs])
    grads = jax.jit(lambda s: [jax.grad(lambda x, i=i: margins(x)[i].value.sum())(s) for i in range(len(specs))])
    all_m, all_g = margins(out.states), grads(out.states[:64])
    for text, spec, m, g in zip(texts, specs, all_m, all_g):
        failed = np.asarray(spec_failed(spec, out.metrics, prob.n_steps, p.dt))
        assert 0.02 < failed.mean() < 0.98, (text, failed.mean())
        assert np.array_equal(np.asarray(m.value) <= 0, failed), text
        assert np.array_equal(np.asarray(m.failed), failed), text
        # the value's gradient is the soft margin's: finite and not all zero
        assert np.all(np.isfinite(g)) and np.any(g != 0), text


@pytest.mark.slow
@pytest.mark.parametrize("method", ["is", "ce", "subset"])
def test_each_method_against_plain_monte_carlo_on_a_rollout(method):
    """vector_field, t_reach > 11.5 s (p ≈ 1e-3): each method agrees with 2^18 plain Monte-Carlo
    samples within 4 combined standard deviations."""
    cfg = from_dict({"horizon": 13.0, "controllers": ["vector_field"]})
    ls = rollout_limit_state(problem_from_config(cfg, "vector_field", parse_spec("t_reach>11.5")))
    mc = monte_carlo(ls, jax.random.PRNGKey(11), 2**18)
    assert 5e-4 < mc.p < 2e-3
    est = estimate(method, ls, jax.random.PRNGKey(5), 20_000)
    sd = math.hypot(mc.cov * mc.p, est.cov * est.p)
    assert abs(est.p - mc.p) <= 4 * sd, (est.line(), mc.line())


# ---------------------------------------------------------------- command line

@pytest.fixture
def tiny_config(tmp_path):
    path = tmp_path / "tiny.toml"
    path.write_text('horizon = 3.0\ncontrollers = ["vector_field"]\n')
    return path


def _run(argv):
    """main(argv)'s exit status, whether argparse exits or main returns."""
    from dubins_jax.cli import main
    try:
        return main(argv)
    except SystemExit as exc:
        return exc.code


@pytest.mark.parametrize("flags, needle", [
    (["falsify", "--spec", "t_reach<3"], "--spec = 't_reach<3'"),
    (["failure", "--spec", "not_reached", "--method", "bogus"], "--method"),
    (["failure", "--spec", "not_reached", "--budget", "5"], "--budget = 5"),
    (["falsify", "--spec", "not_reached", "--restarts", "0"], "--restarts = 0"),
    (["falsify", "--spec", "not_reached", "--controller", "nope"], "--controller = 'nope'"),
    (["falsify", "--spec", "t_reach>3.5"], "below the horizon"),
    (["failure", "--spec", "not_reached", "--method", "is", "--budget", "1000"], "--budget = 1000"),
])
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


def test_failure_json_and_file(tiny_config, tmp_path, capsys):
    out = tmp_path / "f.h5"
    assert _run(["failure", str(tiny_config), "--spec", "t_reach>2.0", "--method", "mc", "--budget", "256",
                 "--json", "--out", str(out)]) == 0
    res = json.loads(capsys.readouterr().out)
    assert set(res) >= {"p", "ci", "cov", "rollouts", "method"}
    assert res["method"] == "mc" and res["rollouts"] == 256
    with h5py.File(out, "r") as fh:
        assert fh.attrs["kind"] == "failure"
        assert fh["failure"].attrs["p"] == pytest.approx(res["p"])
        assert fh["failure"].attrs["rollouts"] == 256
    # no overwriting without --force
    assert _run(["failure", str(tiny_config), "--spec", "t_reach>2.0", "--method", "mc", "--budget", "256",
                 "--out", str(out)]) == 2
    assert "--force" in capsys.readouterr().err


@pytest.mark.slow
def test_falsify_json_and_file(tiny_config, tmp_path, capsys):
    fout = tmp_path / "z.h5"
    assert _run(["falsify", str(tiny_config), "--spec", "t_reach>2.0", "--restarts", "2", "--steps", "30",
                 "--json", "--out", str(fout)]) == 0
    res = json.loads(capsys.readouterr().out)
    assert set(res) >= {"beta", "form_p", "verified", "x0", "rollouts"}
    assert res["verified"] is True and res["beta"] > 0 and len(res["x0"]) == 3
    assert res["form_p"] == pytest.approx(normal_sf(res["beta"]))
    with h5py.File(fout, "r") as fh:
        g = fh["falsify"]
        assert g.attrs["verified"] and g["states"].shape == (61, 3)
        assert np.linalg.norm(g["z"][()]) == pytest.approx(res["beta"], rel=1e-5)
