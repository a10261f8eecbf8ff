"""The disturbance of a rollout as one standard-normal vector z per sample.

Notation: S samples, H = n_steps steps; `Features` f of the disturbance (static).

    z = [ z_start (3) | z_sample (f.n_sample) | z_steps (H · f.n_step, row-major (H, n_step)) ]

    start offset   x0 + start_sigma ⊙ ξ(z_start)
    per sample     ξ_v, ξ_r, ξ_w, ξ_g = z_sample                  (see `disturbances`)
    per step i     [η, ζ] = ξ(z_steps[i, :4]), [μ, γ] = z_steps[i, 4:]

ξ(z) is z itself for the "gaussian" kind and √3·(2Φ(z) − 1) for "uniform" (U(−√3, √3): the
same unit variance), Φ the standard normal CDF.  Every draw of a key-based study is a
function of its keys; `z_from_keys` gives the z of those draws, so that `rollout_z(z)`
reproduces `rollout_batch(keys)` (bitwise for the gaussian kind; through Φ⁻¹ and back, to
round-off, for the uniform one).  `rollout_z` is differentiable in z and in params: the
reliability methods (FORM, importance sampling, subset simulation) and falsification work
in this space, where the distribution is N(0, I).
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from .closed_loop import DEFAULT_UNROLL, Rollout, SimParams, noise_flag, rollout_batch
from .disturbances import Features, from_normal, sample_draws, split_draws, standard_draws, step_draws, to_normal
from .reference import DEFAULT_WINDOW, Reference


class LatentLayout(NamedTuple):
    """The widths of z's parts (static Python ints).

    Attributes:
        n_start: 3 (x, y, θ offsets).
        n_sample: per-sample draws (mismatch, random wind, the gusts' start).
        n_step: draws per step (control and process noise, measurement noise, gusts).
        n_steps: H.
        features: the `Features` the layout was made for.
    """

    n_start: int
    n_sample: int
    n_step: int
    n_steps: int
    features: Features

    @property
    def dim(self) -> int:
        """len(z) = 3 + n_sample + H · n_step."""
        return self.n_start + self.n_sample + self.n_steps * self.n_step


def latent_layout(params: SimParams, n_steps: int, noisy=None) -> LatentLayout:
    """The layout of z for concrete `params` (or the given `Features`/bool `noisy`, see `rollout`)."""
    f = noise_flag(params.disturbance, noisy)
    return LatentLayout(3, f.n_sample, f.n_step, int(n_steps), f)


def split(layout: LatentLayout, z, kind: str = "gaussian"):
    """One sample's z (dim,) → (start draws (3,), per-sample (n_sample,), per-step (H, n_step)),
    the start and the control/process columns mapped to `kind` (`disturbances.split_draws`)."""
    return split_draws(z, layout.features, layout.n_steps, kind)


def z_from_keys(layout: LatentLayout, start_key, noise_key, indices, kind: str = "gaussian", dtype=jnp.float32):
    """The z (S, dim) of a key-based study's samples `indices` (S,): the same draws as
    `disturbed_starts(start_key, ...)` and `rollout_batch(..., sample_keys(noise_key, ...))`."""
    f = layout.features

    def one(n):
        ks, kn = jax.random.fold_in(start_key, n), jax.random.fold_in(noise_key, n)
        parts = [to_normal(standard_draws(ks, (3,), kind, dtype), kind)]
        if f.n_sample:
            parts.append(sample_draws(kn, f, dtype))
        if f.n_step:
            steps = jax.vmap(lambda i: step_draws(kn, i, f, kind, dtype))(jnp.arange(layout.n_steps, dtype=jnp.int32))
            if f.step_noise and kind != "gaussian":
                steps = jnp.concatenate([to_normal(steps[:, :4], kind), steps[:, 4:]], axis=1)
            parts.append(steps.reshape(-1))
        return jnp.concatenate(parts)

    return jax.vmap(one)(jnp.asarray(indices, jnp.uint32))


def starts_from_z(layout: LatentLayout, params: SimParams, x0, z, kind: str = "gaussian"):
    """The disturbed starts (S, 3) of z (S, dim) around the nominal x0 (3,).

    Not jitted, as `disturbances.disturbed_starts` is not: under jit XLA may fuse x0 + σ·ξ into
    one FMA, and the starts would differ from the key-based ones in the last bit."""
    sigma = jnp.asarray(params.disturbance.start_sigma, z.dtype)
    return x0 + sigma * from_normal(z[:, :3], kind)


def rollout_z(
    controller,
    params: SimParams,
    x0,
    z,
    ref: Reference,
    n_steps: int,
    *,
    window: int = DEFAULT_WINDOW,
    noisy=None,
    noise_kind: str = "gaussian",
    keep_trajectory: bool = False,
    unroll: int = DEFAULT_UNROLL,
) -> Rollout:
    """Closed loops whose every random input is the standard-normal z (jitted; differentiable
    in z and params).

    Args:
        controller: a built-in's name in `BUILTINS` or a `Controller`.
        params: `SimParams` (concrete here, so that the layout can be derived; pass `noisy`
            as a `Features` to differentiate with respect to the disturbance's own values).
        x0: (3,) the nominal start.
        z: (S, dim) standard normals, laid out as `latent_layout(params, n_steps)`.
        ref, n_steps, window, noise_kind, keep_trajectory, unroll: as in `rollout_batch`.
        noisy: as in `rollout` (None: follow params).

    Returns:
        `Rollout` with (S,) metrics (trajectories (S, H+1, 3) when kept); the starts flown
        are `starts_from_z(...)`.

    Example:
        >>> params = as_params(SimParams(disturbance=Disturbance(control_sigma=0.05)))
        >>> lay = latent_layout(params, 50)
        >>> z = jax.random.normal(jax.random.PRNGKey(0), (8, lay.dim))
        >>> x0 = jnp.array([10.0, 1.0, jnp.pi - 0.2])
        >>> loss = lambda z: rollout_z("clf", params, x0, z, dummy_reference(), 50).metrics.final_error.sum()
        >>> jax.jit(jax.grad(loss))(z).shape == z.shape
        True
    """
    feats = noise_flag(params.disturbance, noisy)
    layout = LatentLayout(3, feats.n_sample, feats.n_step, int(n_steps), feats)
    if np.ndim(z) != 2 or np.shape(z)[1] != layout.dim:
        raise ValueError(
            f"z has shape {tuple(np.shape(z))}: expected (S, {layout.dim}) for this disturbance "
            f"(3 + {layout.n_sample} + {n_steps} × {layout.n_step})"
        )
    x0s = starts_from_z(layout, params, jnp.asarray(x0), z, noise_kind)
    return rollout_batch(
        controller,
        params,
        x0s,
        None,
        ref,
        n_steps,
        window=window,
        noisy=feats,
        keep_trajectory=keep_trajectory,
        noise_kind=noise_kind,
        unroll=unroll,
        z=z,
    )


__all__ = ["LatentLayout", "latent_layout", "rollout_z", "split", "starts_from_z", "z_from_keys"]
