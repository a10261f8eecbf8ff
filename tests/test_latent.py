"""The latent (z-space) rollout: the same metrics as the keyed rollout with every disturbance
on, and differentiable in z."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from helpers import ALL_ON, ALL_ON_CFG, X0, _assert_metrics_equal, all_on_reference

from dubins_jax import SimParams, as_params, disturbed_starts, rollout_batch, sample_keys, study_keys
from dubins_jax.config import from_dict
from dubins_jax.latent import latent_layout, rollout_z, z_from_keys

S = 6  # samples


def _all_on():
    """ALL_ON_CFG's horizon and reference, the rollout parameters with every disturbance on,
    and the nominal start: (n_steps, reference, params, x0)."""
    cfg = from_dict(ALL_ON_CFG)
    return cfg.n_steps, all_on_reference(cfg), as_params(SimParams(disturbance=ALL_ON)), jnp.asarray(X0, jnp.float32)


@pytest.mark.fusion_emitters  # one ulp apart in control_cost with the older emitters
def test_z_space_equals_the_keys_with_every_disturbance_on():
    # with XLA's default emitters this runs in a subprocess of its own, sharing no program with
    # the study's chunk-invariance test; the gradient is the next test's, in this process
    h, ref, params, x0 = _all_on()
    keys = study_keys(5)
    idx = np.arange(S)
    x0s = disturbed_starts(keys.start, idx, x0, ALL_ON)
    by_keys = rollout_batch("clf", params, x0s, sample_keys(keys.noise, idx), ref, h).metrics
    layout = latent_layout(params, h)
    f = layout.features
    assert (f.step_noise, f.measurement, f.gusts, f.mismatch, f.wind, f.delay, f.lag) == (
        True,
        True,
        True,
        True,
        True,
        3,
        True,
    )
    assert layout.dim == 3 + 6 + h * 9
    z = z_from_keys(layout, keys.start, keys.noise, idx)
    by_z = rollout_z("clf", params, x0, z, ref, h).metrics
    _assert_metrics_equal(by_keys, by_z)


def test_z_space_is_differentiable_with_every_disturbance_on():
    # At a standard-normal z of the layout (the point need not be a key's: the gradient is
    # checked, not the metrics), in this test process's compile mode, as one jitted program.
    h, ref, params, x0 = _all_on()
    layout = latent_layout(params, h)
    z = jax.random.normal(jax.random.PRNGKey(5), (S, layout.dim), jnp.float32)
    loss = lambda z: rollout_z("clf", params, x0, z, ref, h).metrics.final_error.sum()
    grad = np.asarray(jax.jit(jax.grad(loss))(z))
    assert grad.shape == z.shape and np.all(np.isfinite(grad))
    # every kind of draw reaches the result: start, per-sample (mismatch, wind, gust start), per step
    assert np.abs(grad[:, :3]).sum() > 0 and np.abs(grad[:, 3:9]).sum() > 0 and np.abs(grad[:, 9:]).sum() > 0
    # and per step: the draws of the first and of the last step both move the final error
    steps = np.abs(grad[:, 9:]).reshape(S, h, 9).sum(axis=(0, 2))
    assert steps[0] > 0 and steps[-1] > 0
