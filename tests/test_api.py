"""The Python API past its snippet: per-step noise is never dropped silently, a study's
config gives rollout_batch's inputs in one call, and gradients through the gains pytree."""
import jax
import jax.numpy as jnp
import numpy as np
import pytest

import dubins_jax as dj
from dubins_jax.disturbances import Disturbance, study_keys
from dubins_jax.study import run_samples

S, H = 16, 100


@pytest.fixture(scope="module")
def batch():
    x0 = jnp.array([10.0, 1.0, jnp.pi - 0.2]) + 0.3 * jax.random.normal(jax.random.PRNGKey(0), (S, 3))
    return x0, dj.sample_keys(jax.random.PRNGKey(1), jnp.arange(S))


def test_per_step_noise_in_the_parameters_is_used_when_noisy_is_left_out(batch):
    x0, keys = batch
    noisy_params = dj.as_params(dj.SimParams(disturbance=Disturbance(control_sigma=0.3)))
    ref = dj.dummy_reference()
    out = dj.rollout_batch("clf", noisy_params, x0, keys, ref, H)
    explicit = dj.rollout_batch("clf", noisy_params, x0, keys, ref, H, noisy=True)
    np.testing.assert_array_equal(out.metrics.final_error, explicit.metrics.final_error)
    quiet = dj.rollout_batch("clf", dj.as_params(dj.SimParams()), x0, keys, ref, H)
    assert not np.array_equal(out.metrics.final_error, quiet.metrics.final_error)
    with pytest.raises(ValueError, match="noisy = False, but params.disturbance has per-step noise"):
        dj.rollout_batch("clf", noisy_params, x0, keys, ref, H, noisy=False)
    with pytest.raises(ValueError, match="control_sigma"):
        dj.rollout_jit("clf", noisy_params, x0[0], keys[0], ref, H, noisy=False)


def test_under_an_outer_jit_noisy_must_be_given(batch):
    x0, keys = batch
    params = dj.as_params(dj.SimParams(disturbance=Disturbance(control_sigma=0.3)))
    run = lambda p, noisy=None: dj.rollout_batch("clf", p, x0, keys, dj.dummy_reference(), H,
                                                 noisy=noisy).metrics.final_error
    with pytest.raises(ValueError, match="cannot follow traced disturbance parameters"):
        jax.jit(run)(params)
    inside = jax.jit(lambda p: run(p, True))(params)
    np.testing.assert_allclose(inside, run(params), rtol=1e-6, atol=1e-6)
    # parameters closed over are concrete, so they are followed under an outer jit too
    closed = jax.jit(lambda k: dj.rollout_batch("clf", params, x0, k, dj.dummy_reference(), H).metrics.final_error)
    np.testing.assert_allclose(closed(keys), inside, rtol=1e-6, atol=1e-6)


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
    out = dj.rollout_batch("mclf", s.params, s.starts, s.keys, s.reference, s.n_steps, window=s.window,
                           noisy=s.noisy, noise_kind=s.noise_kind)
    same = run_samples(s.config, s.reference, study_keys(s.config.seed))["mclf"]
    np.testing.assert_array_equal(np.asarray(s.starts), same.x0)
    for name in ("final_error", "control_cost", "captured"):
        np.testing.assert_array_equal(np.asarray(getattr(out.metrics, name)), same.metrics[name])
    noisy = dj.load_study(path, ["samples=8", "disturbance.control_sigma=0.05"])
    assert noisy.starts.shape == (8, 3) and noisy.noisy
    grid = tmp_path / "g.toml"
    grid.write_text(STUDY + '[grid]\n"vehicle.turn_radius" = [1.0, 2.0]\n')
    with pytest.raises(dj.ConfigError):
        dj.load_study(grid)


def test_gradients_through_the_gains_need_allow_int_for_the_lookahead():
    """As the README says: the trackers' lookahead is the one integer gain of SimParams."""
    params = dj.as_params(dj.SimParams())
    ints = [jax.tree_util.keystr(p) for p, leaf in jax.tree_util.tree_leaves_with_path(params) if leaf.dtype.kind == "i"]
    assert ints == [".gains['mclf'].lookahead", ".gains['mclf_paper'].lookahead"]
    x0 = jnp.array([10.5, 1.5, jnp.pi - 0.1])
    # any function of the whole pytree, e.g. a few exact steps at a rate set by the gains
    loss = lambda p: jnp.sum(dj.step(dj.step(x0, p.gains["clf"].a + 0.3, p.vehicle, p.dt), 0.2, p.vehicle, p.dt) ** 2)
    with pytest.raises(TypeError, match="int"):
        jax.grad(loss)(params)
    g = jax.jit(jax.grad(loss, allow_int=True))(params)  # jitted: one program, not one per primitive
    assert g.gains["mclf"].lookahead.dtype == jax.dtypes.float0
    assert np.isfinite(float(g.vehicle.speed)) and float(g.vehicle.speed) != 0.0
    # or differentiate a float leaf (or sub-pytree) only, the lookahead left out
    speed = jax.jit(jax.grad(lambda v: loss(params._replace(vehicle=params.vehicle._replace(speed=v)))))(
        params.vehicle.speed)
    np.testing.assert_allclose(float(speed), float(g.vehicle.speed), rtol=1e-6)
