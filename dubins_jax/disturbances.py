"""Disturbances: what a real vehicle meets between the plan and the orbit.

Notation: state s = (x, y, θ), shape (3,); time index i, t = i·dt; u the yaw rate.
Per sample (drawn once, constant over the run):

    s_0    = x0 + start_sigma ⊙ ξ_0                                  start offset
    v'     = v · (1 + speed_bias + speed_sigma · ξ_v)                 true speed
    r'     = r · (1 + turn_radius_bias + turn_radius_sigma · ξ_r)     true minimum turn radius
    w̄      = drift + wind_mean + wind_sigma ⊙ ξ_w                     constant wind (2,)
    g_0    = gust_sigma ⊙ ξ_g                                         gust, stationary start

Each step i, in this fixed order:

    1. measure   ŝ_i = s_i + measurement_sigma ⊙ μ_i       (what every controller sees)
    2. command   u_cmd = controller(ŝ_i, ...)               (nominal v, r: it knows no better)
    3. noise     u_n = u_cmd + control_sigma · η_i
    4. delay     u_d = u_n of step i − d  (0 for the first d = actuator_delay steps)
    5. lag       u_l ← u_l + (1 − e^(−dt/τ)) (u_d − u_l)    (τ = actuator_tau; exact for a
                                                            command held over the step; off at τ = 0)
    6. clip      u_i = clip(u_l, ±v'/r')                     (the true limit)
    7. arc       s' = step(s_i, u_i) at the true speed v'    (exact arc)
    8. wind      s' += (w̄ + g_i)·dt  in x, y
    9. gusts     g_{i+1} = g_i e^(−dt/T_g) + gust_sigma ⊙ √(1 − e^(−2dt/T_g)) · γ_i   (exact OU)
    10. process  s_{i+1} = s' + process_sigma ⊙ √dt · ζ_i

ξ_0, η, ζ are standardised draws (zero mean, unit variance) of the static `kind`:
"gaussian" (N(0, 1)) or "uniform" (U(−√3, √3)), so a σ means the same standard
deviation for both.  process_sigma is a diffusion (units per √s), so its effect does
not depend on dt.  ξ_v, ξ_r, ξ_w, ξ_g, μ and γ are always Gaussian.
Keys: sample n uses `fold_in(key, n)`; step i of that sample uses `fold_in(sample_key, i)`
for (η, ζ) and `fold_in(fold_in(sample_key, i), 1)` for (μ, γ); the per-sample draws
(ξ_v, ξ_r, ξ_w, ξ_g) use `fold_in(sample_key, 2^32 − 1)`.  Results therefore do not depend
on how samples are chunked or sharded, and turning a new disturbance on leaves every
other draw as it was (with all of them at zero a rollout is bitwise the same as before
they existed: each is a static `Features` switch, off unless its value is not zero).

Every draw is also a slice of one standard-normal vector z per sample (see `latent`).
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np


class Disturbance(NamedTuple):
    """Disturbance model (all entries ≥ 0 except drift).

    Attributes:
        start_sigma: (3,) std of the start offset in x, y, θ.
        control_sigma: std of the additive yaw-rate noise per step.
        process_sigma: (3,) diffusion of the state noise (per √s).
        drift: (2,) constant velocity of the medium (current or wind) added to ṗ.
        measurement_sigma: (3,) std of the noise on the state the controllers observe.
        speed_bias, speed_sigma: true speed v·(1 + bias + σ·ξ), per sample.
        turn_radius_bias, turn_radius_sigma: the same for the true minimum turn radius.
        actuator_delay: d whole steps of pure delay of the command.
        actuator_tau: τ (s) of the first-order actuator lag after the delay (0: none).
        wind_mean, wind_sigma: (2,) per-sample constant wind ~ N(mean, diag(σ²)), added to drift.
        gust_sigma, gust_tau: (2,) stationary std and correlation time (s) of the
            Ornstein–Uhlenbeck gusts per axis.
    """

    start_sigma: tuple = (0.0, 0.0, 0.0)
    control_sigma: float = 0.0
    process_sigma: tuple = (0.0, 0.0, 0.0)
    drift: tuple = (0.0, 0.0)
    measurement_sigma: tuple = (0.0, 0.0, 0.0)
    speed_bias: float = 0.0
    speed_sigma: float = 0.0
    turn_radius_bias: float = 0.0
    turn_radius_sigma: float = 0.0
    actuator_delay: float = 0.0  # whole steps d; read as the static `Features.delay`
    actuator_tau: float = 0.0
    wind_mean: tuple = (0.0, 0.0)
    wind_sigma: tuple = (0.0, 0.0)
    gust_sigma: tuple = (0.0, 0.0)
    gust_tau: float = 1.0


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


def from_normal(z, kind: str = "gaussian"):
    """Standard normals → the unit-variance draws of `kind`: z itself, or √3·(2Φ(z) − 1)."""
    if kind == "gaussian":
        return z
    if kind == "uniform":
        return jnp.sqrt(3.0).astype(z.dtype) * (2.0 * jax.scipy.special.ndtr(z) - 1.0)
    raise ValueError(f"disturbance kind {kind!r} is not one of {KINDS}")


def to_normal(x, kind: str = "gaussian"):
    """Inverse of `from_normal`."""
    if kind == "gaussian":
        return x
    return jax.scipy.special.ndtri((x / jnp.sqrt(3.0).astype(x.dtype) + 1.0) / 2.0)


def split_draws(z, feats: Features, n_steps: int, kind: str = "gaussian"):
    """One sample's standard-normal vector z (3 + n_sample + H·n_step,) → (start draws (3,),
    per-sample draws (n_sample,), per-step draws (H, n_step)), the start and the control and
    process columns mapped to `kind` (see `latent`)."""
    b = 3 + feats.n_sample
    steps = z[b:].reshape(n_steps, feats.n_step)
    if feats.step_noise and kind != "gaussian":
        steps = jnp.concatenate([from_normal(steps[:, :4], kind), steps[:, 4:]], axis=1)
    return from_normal(z[:3], kind), z[3:b], steps


def perturb_start(key, x0, dist: Disturbance, kind: str = "gaussian"):
    """One disturbed start x0 + start_sigma ⊙ ξ, shape (3,)."""
    xi = standard_draws(key, (3,), kind, jnp.result_type(x0, jnp.float32))
    return x0 + jnp.asarray(dist.start_sigma) * xi


def disturbed_starts(key, indices, x0, dist: Disturbance, kind: str = "gaussian"):
    """Disturbed starts (S, 3) for sample `indices` (S,): sample n from fold_in(key, n),
    around x0 (3,) or around its own row of x0 (S, 3)."""
    keys = sample_keys(key, indices)
    if jnp.ndim(x0) == 2:
        return jax.vmap(lambda k, x: perturb_start(k, x, dist, kind))(keys, x0)
    return jax.vmap(lambda k: perturb_start(k, x0, dist, kind))(keys)


def step_noise(key, i, dist: Disturbance, dt, kind: str = "gaussian"):
    """Noise of step i: (control noise scalar, state noise (3,))."""
    n = standard_draws(jax.random.fold_in(key, i), (4,), kind)
    du = dist.control_sigma * n[0]
    ds = jnp.asarray(dist.process_sigma) * jnp.sqrt(dt) * n[1:]
    return du, ds


class Features(NamedTuple):
    """Which parts of the disturbance model a rollout runs (static, hashable).

    Derived from concrete `Disturbance` values by `features`; each is off when its values
    are zero, so that a rollout without it pays nothing and is bitwise what it was before
    it existed.  Under an outer jit or vmap (traced values) pass one explicitly.
    """

    step_noise: bool = False  # control and process noise (η, ζ): the rollout's `noisy`
    measurement: bool = False  # μ
    gusts: bool = False  # g, γ
    mismatch: bool = False  # v', r'
    wind: bool = False  # ξ_w (a per-sample random wind; a constant mean needs no switch)
    delay: int = 0  # d
    lag: bool = False  # τ > 0

    @property
    def n_sample(self) -> int:
        """Width of the per-sample draws: [ξ_v, ξ_r] [ξ_wx, ξ_wy] [ξ_gx, ξ_gy]."""
        return 2 * self.mismatch + 2 * self.wind + 2 * self.gusts

    @property
    def n_step(self) -> int:
        """Width of the per-step draws: [η, ζx, ζy, ζθ] [μx, μy, μθ] [γx, γy]."""
        return 4 * self.step_noise + 3 * self.measurement + 2 * self.gusts

    @property
    def n_extra(self) -> int:
        """The per-step draws after (η, ζ): μ and γ."""
        return 3 * self.measurement + 2 * self.gusts


def _nonzero(*leaves) -> bool:
    # NumPy, not jnp: under an outer jit a jnp comparison of concrete values is traced too
    return any(bool(np.any(np.asarray(v) != 0)) for v in leaves)


def features(dist: Disturbance, step_noise=None) -> Features:
    """The static `Features` of concrete disturbance values (`step_noise` given: used for
    the control/process switch instead of the values, which `rollout` checks)."""
    d = float(dist.actuator_delay)
    if d < 0 or d != int(d):
        raise ValueError(f"actuator_delay = {d:g}: must be a whole number of steps ≥ 0")
    return Features(
        step_noise=has_step_noise(dist) if step_noise is None else bool(step_noise),
        measurement=_nonzero(dist.measurement_sigma),
        gusts=_nonzero(dist.gust_sigma),
        mismatch=_nonzero(dist.speed_bias, dist.speed_sigma, dist.turn_radius_bias, dist.turn_radius_sigma),
        wind=_nonzero(dist.wind_sigma),
        delay=int(d),
        lag=_nonzero(dist.actuator_tau),
    )


SAMPLE_DRAWS = 2**32 - 1  # fold_in data of the per-sample draws (no step index reaches it)


def sample_draws(key, feats: Features, dtype=jnp.float32):
    """The per-sample standard normals of `feats` (n_sample,) from a sample's noise key."""
    return jax.random.normal(jax.random.fold_in(key, SAMPLE_DRAWS), (feats.n_sample,), dtype)


def step_draws(key, i, feats: Features, kind: str = "gaussian", dtype=jnp.float32):
    """The standardised draws of step i (n_step,): [η, ζ] of `kind`, then Gaussian [μ, γ]."""
    k = jax.random.fold_in(key, i)
    parts = []
    if feats.step_noise:
        parts.append(standard_draws(k, (4,), kind, dtype))
    if feats.n_extra:
        parts.append(jax.random.normal(jax.random.fold_in(k, 1), (feats.n_extra,), dtype))
    return jnp.concatenate(parts) if parts else jnp.zeros((0,), dtype)


def has_step_noise(dist: Disturbance) -> bool:
    """Whether per-step noise is on (a static, Python-side check on concrete values)."""
    return bool(float(dist.control_sigma) != 0.0 or any(float(s) != 0.0 for s in dist.process_sigma))
