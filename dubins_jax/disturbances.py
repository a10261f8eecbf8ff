"""Disturbances: start offsets, control noise, process noise and a constant drift.

Notation: state s = (x, y, θ), shape (3,); time index i; dt the step.

    s_0       = x0 + start_sigma ⊙ ξ_0
    u_applied = clip(u_cmd + control_sigma · η_i)
    s_{i+1}   = step(s_i, u_applied) + (drift·dt, 0) + process_sigma ⊙ √dt · ζ_i

ξ, η, ζ are standardised draws (zero mean, unit variance) of the static `kind`:
"gaussian" (N(0, 1)) or "uniform" (U(−√3, √3)), so a σ means the same standard
deviation for both.  process_sigma is a diffusion (units per √s), so its effect does
not depend on dt.
Keys: sample n uses `fold_in(key, n)`; step i of that sample uses `fold_in(sample_key, i)`.
Results therefore do not depend on how samples are chunked or sharded.
"""
from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp


class Disturbance(NamedTuple):
    """Disturbance model (all entries ≥ 0 except drift).

    Attributes:
        start_sigma: (3,) std of the start offset in x, y, θ.
        control_sigma: std of the additive yaw-rate noise per step.
        process_sigma: (3,) diffusion of the state noise (per √s).
        drift: (2,) constant velocity of the medium (current or wind) added to ṗ.
    """

    start_sigma: tuple = (0.0, 0.0, 0.0)
    control_sigma: float = 0.0
    process_sigma: tuple = (0.0, 0.0, 0.0)
    drift: tuple = (0.0, 0.0)


class StudyKeys(NamedTuple):
    """Named subkeys split once from a study's root key."""

    start: jax.Array
    noise: jax.Array
    alternates: jax.Array


def study_keys(seed: int) -> StudyKeys:
    """Split the root key of `seed` into the named subkeys of a study."""
    start, noise, alternates = jax.random.split(jax.random.PRNGKey(seed), 3)
    return StudyKeys(start=start, noise=noise, alternates=alternates)


def sample_keys(key, indices):
    """Per-sample keys fold_in(key, n) for the (S,) integer `indices`, shape (S, 2)."""
    return jax.vmap(lambda n: jax.random.fold_in(key, n))(jnp.asarray(indices, jnp.uint32))


KINDS = ("gaussian", "uniform")


def standard_draws(key, shape, kind: str = "gaussian", dtype=jnp.float32):
    """Zero-mean, unit-variance draws of `kind` ("gaussian" or "uniform"; static)."""
    if kind == "gaussian":
        return jax.random.normal(key, shape, dtype)
    if kind == "uniform":
        return jax.random.uniform(key, shape, dtype, -jnp.sqrt(3.0), jnp.sqrt(3.0))
    raise ValueError(f"disturbance kind {kind!r} is not one of {KINDS}")


def perturb_start(key, x0, dist: Disturbance, kind: str = "gaussian"):
    """One disturbed start x0 + start_sigma ⊙ ξ, shape (3,)."""
    xi = standard_draws(key, (3,), kind, jnp.result_type(x0, jnp.float32))
    return x0 + jnp.asarray(dist.start_sigma) * xi


def disturbed_starts(key, indices, x0, dist: Disturbance, kind: str = "gaussian"):
    """Disturbed starts (S, 3) for sample `indices` (S,): sample n from fold_in(key, n)."""
    return jax.vmap(lambda k: perturb_start(k, x0, dist, kind))(sample_keys(key, indices))


def step_noise(key, i, dist: Disturbance, dt, kind: str = "gaussian"):
    """Noise of step i: (control noise scalar, state noise (3,))."""
    n = standard_draws(jax.random.fold_in(key, i), (4,), kind)
    du = dist.control_sigma * n[0]
    ds = jnp.asarray(dist.process_sigma) * jnp.sqrt(dt) * n[1:]
    return du, ds


def has_step_noise(dist: Disturbance) -> bool:
    """Whether per-step noise is on (a static, Python-side check on concrete values)."""
    return bool(float(dist.control_sigma) != 0.0 or any(float(s) != 0.0 for s in dist.process_sigma))
