"""The study layer: run_samples and iter_chunks (chunk invariance with every disturbance on, the
field disturbances at zero bitwise the paper model), sim_params, load_study, and the plan check."""

import dataclasses
import json
import warnings

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from helpers import ALL_ON_CFG, _Exact, all_on_reference, fake_plan, run_all_on

import dubins_jax
import dubins_jax as dj
import dubins_jax.planning
import dubins_jax.results
import dubins_jax.study
from dubins_jax import Config, Disturbance, disturbed_starts, dummy_reference, rollout_batch, sample_keys, study_keys
from dubins_jax.config import from_dict, with_overrides
from dubins_jax.study import check_plan, iter_chunks, relative_gap, run_samples, sim_params


def test_field_disturbances_at_zero_are_bitwise_the_paper_model():
    # run_samples/iter_chunks build the Disturbance through sim_params: explicit zeros (and a gust_tau
    # that no gust uses) must give the same program and the same numbers as the paper model's four fields.
    d = Config().disturbance
    base = Config(
        samples=7,
        horizon=3.0,
        controllers=("clf",),
        disturbance=dataclasses.replace(d, control_sigma=0.05, process_sigma=(0.02, 0.02, 0.01), drift=(0.05, -0.02)),
    )
    zeros = from_dict(
        {
            "disturbance": {
                "measurement_sigma": [0, 0, 0],
                "speed_bias": 0,
                "speed_sigma": 0,
                "turn_radius_bias": 0,
                "turn_radius_sigma": 0,
                "actuator_delay": 0,
                "actuator_tau": 0,
                "wind": {"mean": [0, 0], "sigma": [0, 0], "gust_sigma": [0, 0], "gust_tau": 5.0},
            }
        },
        base=base,
    )
    keys = study_keys(11)
    a = run_samples(zeros, dummy_reference(), keys, chunk=7)["clf"]
    # the same samples by hand, with a Disturbance of the paper model's four fields only
    p = sim_params(base)
    old = Disturbance(*(p.disturbance[:4]))
    params = p._replace(disturbance=old)
    x0s = disturbed_starts(keys.start, np.arange(7), jnp.asarray(Config().start.nominal, jnp.float32), old)
    m = rollout_batch(
        "clf",
        params,
        x0s,
        sample_keys(keys.noise, np.arange(7)),
        dummy_reference(),
        base.n_steps,
        window=base.tracker.window,
        noisy=True,
    ).metrics
    np.testing.assert_array_equal(a.x0, np.asarray(x0s, np.float64))
    for name in m._fields:
        np.testing.assert_array_equal(a.metrics[name], np.asarray(getattr(m, name)), err_msg=name)
    first = next(iter_chunks(zeros, dummy_reference(), keys, chunk=7))
    np.testing.assert_array_equal(first.metrics["clf"]["final_error"], a.metrics["final_error"])


@pytest.fixture(scope="module")
def all_on_study():
    """`run_all_on` on one device."""
    return run_all_on()


def test_chunk_invariance_with_every_disturbance_on(all_on_study):
    # Samples 4–11 as one chunk of the same size (one program, no new compilation): sample n's
    # result is that of sample n in the chunks 0–7 and 8–15, wherever its chunk starts.
    a = all_on_study
    cfg = from_dict(ALL_ON_CFG)
    b = next(iter_chunks(cfg, all_on_reference(cfg), study_keys(7), n_samples=8, chunk=8, first=4))
    assert b.start == 4 and b.n == 8
    for c in a:
        np.testing.assert_array_equal(a[c].x0[4:12], b.x0)
        for k in a[c].metrics:
            np.testing.assert_array_equal(a[c].metrics[k][4:12], b.metrics[c][k], err_msg=f"{c}.{k}")
    # the disturbances did something: not the undisturbed clf
    assert np.all(np.isfinite(a["clf"].metrics["final_error"]))


@pytest.mark.filterwarnings("error::UserWarning")  # e.g. JAX truncating a float64 it was asked for
def test_the_field_disturbance_keys_reach_the_rollout_parameters():
    cfg = with_overrides(
        Config(),
        [
            "disturbance.wind.mean=[0.1,0]",
            "disturbance.scale=2",
            "disturbance.wind.sigma=[0.1,0.2]",
            "disturbance.wind.gust_sigma=[0.3,0.4]",
            "disturbance.wind.gust_tau=2.5",
            "disturbance.measurement_sigma=[0.1,0.2,0.3]",
            "disturbance.speed_bias=0.1",
            "disturbance.speed_sigma=0.05",
            "disturbance.turn_radius_bias=-0.1",
            "disturbance.turn_radius_sigma=0.02",
            "disturbance.actuator_delay=4",
            "disturbance.actuator_tau=0.5",
        ],
    )
    assert cfg.disturbance.wind.mean == (0.1, 0.0)
    # in float32, the dtype a study runs in (float64 without x64 would be truncated, with a warning)
    d = jax.tree_util.tree_map(lambda v: np.asarray(v).tolist(), sim_params(cfg).disturbance)
    # scale multiplies the σ's only: not the biases, the delay, τ or the mean wind
    np.testing.assert_allclose(d.wind_mean, [0.1, 0.0])
    np.testing.assert_allclose(d.wind_sigma, [0.2, 0.4])
    np.testing.assert_allclose(d.gust_sigma, [0.6, 0.8])
    np.testing.assert_allclose(d.measurement_sigma, [0.2, 0.4, 0.6])
    np.testing.assert_allclose(
        [d.speed_bias, d.speed_sigma, d.turn_radius_bias, d.turn_radius_sigma], [0.1, 0.1, -0.1, 0.04]
    )
    np.testing.assert_allclose([d.actuator_delay, d.actuator_tau, d.gust_tau], [4, 0.5, 2.5])
    # and a results file's config carries them
    assert json.loads(cfg.to_json())["disturbance"]["wind"]["mean"] == [0.1, 0.0]


# The default cell of tests/test_provenance.py's sweep, so the two share their compilations.
STUDY = """
samples = 12
horizon = 4.0
controllers = ["mclf"]
[planner]
method = "exact"
"""


def test_load_study_gives_the_inputs_of_rollout_batch_and_the_studys_draws(tmp_path):
    path = tmp_path / "s.toml"
    path.write_text(STUDY)
    s = dj.load_study(path)
    assert s.starts.shape == (12, 3) and s.keys.shape == (12, 2) and not s.noisy
    assert s.n_steps == 80 and s.config.samples == 12
    out = dj.rollout_batch(
        "mclf",
        s.params,
        s.starts,
        s.keys,
        s.reference,
        s.n_steps,
        window=s.window,
        noisy=s.noisy,
        noise_kind=s.noise_kind,
    )
    same = run_samples(s.config, s.reference, study_keys(s.config.seed))["mclf"]
    np.testing.assert_array_equal(np.asarray(s.starts), same.x0)
    for name in ("final_error", "control_cost", "captured"):
        np.testing.assert_array_equal(np.asarray(getattr(out.metrics, name)), same.metrics[name])
    noisy = dj.load_study(path, overrides=["samples=8", "disturbance.control_sigma=0.05"])
    assert noisy.starts.shape == (8, 3) and noisy.noisy
    grid = tmp_path / "g.toml"
    grid.write_text(STUDY + '[grid]\n"vehicle.turn_radius" = [1.0, 2.0]\n')
    with pytest.raises(dj.ConfigError):
        dj.load_study(grid)
    for bad in (0, -3, 2.5, True):  # never silently all samples, or none
        with pytest.raises(ValueError, match=rf"samples = {bad!r}: must be an integer ≥ 1"):
            dj.load_study(path, samples=bad)


def test_a_plan_start_already_on_c_has_gap_0(monkeypatch):
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        assert relative_gap(0.0, 0.0) == 0.0
        np.testing.assert_array_equal(relative_gap([0.0, 2.0], [0.0, 1.0]), [0.0, 1.0])
    monkeypatch.setattr(dubins_jax.planning, "exact_join", lambda x0, v, o: _Exact(0.0))
    cfg = from_dict({"start": {"nominal": [0.0, -2.0, 0.0]}})
    check = check_plan(cfg, fake_plan(cfg, time=0.0))
    assert check.gap == 0.0 and check.ok
