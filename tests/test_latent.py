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


@pytest.mark.fusion_emitters  # one ulp apart in control_cost with the older emitters
def test_z_space_equals_the_keys_with_every_disturbance_on_and_is_differentiable():
    # ALL_ON_CFG's horizon and reference (with XLA's default emitters this runs in a subprocess of
    # its own, sharing no program with the study's chunk-invariance test)
    cfg = from_dict(ALL_ON_CFG)
    h, s, ref = cfg.n_steps, 6, all_on_reference(cfg)
    params = as_params(SimParams(disturbance=ALL_ON))
    keys = study_keys(5)
    idx = np.arange(s)
    x0 = jnp.asarray(X0, jnp.float32)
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
    grad = jax.grad(lambda z: rollout_z("clf", params, x0, z, ref, h).metrics.final_error.sum())(z)
    grad = np.asarray(grad)
    assert grad.shape == z.shape and np.all(np.isfinite(grad))
    # every kind of draw reaches the result: start, per-sample (mismatch, wind, gust start), per step
    assert np.abs(grad[:, :3]).sum() > 0 and np.abs(grad[:, 3:9]).sum() > 0 and np.abs(grad[:, 9:]).sum() > 0
