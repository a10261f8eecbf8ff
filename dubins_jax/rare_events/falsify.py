"""The most likely failure: min ‖z‖² subject to g(z) ≤ 0, by gradients through the rollout.

Notation: z (D,) the standard-normal disturbance vector of one sample (`limit_state`), g its
margin (g ≤ 0: failed); R restarts optimised side by side as one batch (R, D).

The design point z* (Hasofer–Lind; the first-order reliability method) is the failure
closest to the origin of z-space, so the most likely one: its density is φ(z*) ∝ e^{−β²/2}
with β = ‖z*‖, the reliability index.  Φ(−β) is the first-order (FORM) estimate of the
failure probability: exact when g is linear in z, and otherwise only a guide (a curved or
multi-modal failure set can make it wrong by orders of magnitude either way), which is why
`estimators.importance_sampling` samples around z* rather than trusting Φ(−β).

The constrained problem is solved with an augmented Lagrangian for the inequality
c(z) = g(z) + ε ≤ 0 (Nocedal & Wright, §17.4):

    L(z; λ, μ) = ½‖z‖² + (max(0, λ + μ c(z))² − λ²) / (2μ),

minimised by Adam (optax) for `inner` steps, then λ ← max(0, λ + μ c), μ ← min(γμ, μ_max).
Each step evaluates g exactly (the margin's sign is the metric's), so every iterate with
g ≤ 0 is a failure; the restart's answer is the smallest-‖z‖ such iterate.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
import optax

from .host_rng import rng
from .limit_state import LimitState


def normal_sf(beta: float) -> float:
    """Φ(−β), accurate far in the tail (erfc, not 1 − Φ)."""
    return 0.5 * math.erfc(beta / math.sqrt(2.0))


class FalsifyOptions(NamedTuple):
    """Settings of `falsify` (defaults: 8 restarts × 240 steps ≈ 5,800 rollout-equivalents)."""

    restarts: int = 8
    steps: int = 240
    learning_rate: float = 0.08
    inner: int = 20  # Adam steps between multiplier updates
    mu0: float = 10.0
    mu_growth: float = 2.0
    mu_max: float = 1e4
    epsilon: float = 1e-3  # aim at g ≤ −ε, so that the exact sign is on the failure side
    init_scale: float = 1.0  # restarts start at init_scale · N(0, I) ...
    screen: int = 0  # ... or at the best of `screen` samples of screen_scale · N(0, I)
    screen_scale: float = 2.5


class Falsification(NamedTuple):
    """The result of `falsify`.

    Attributes:
        z: (D,) the most likely failure found (NaN if none was found).
        beta: ‖z‖ (inf if none).
        form_p: Φ(−β).
        g: g(z) (≤ 0 when found).
        found: whether any restart reached g ≤ 0.
        rollouts: rollout-equivalents spent (one value-and-gradient row counts `grad_cost`).
        restarts_z: (R, D) each restart's best failure (NaN rows where it found none).
        restarts_beta: (R,) their norms (inf where none).
        history_g, history_norm: (steps, R) g and ‖z‖ of every iterate.
    """

    z: np.ndarray
    beta: float
    form_p: float
    g: float
    found: bool
    rollouts: float
    restarts_z: np.ndarray
    restarts_beta: np.ndarray
    history_g: np.ndarray
    history_norm: np.ndarray


def falsify(ls: LimitState, key, options: FalsifyOptions = FalsifyOptions()) -> Falsification:
    """Search for the most likely failure of `ls` from `options.restarts` random starts.

    Args:
        ls: the `LimitState` (needs `value_and_grad`).
        key: a JAX PRNG key (the restarts' starting points).
        options: `FalsifyOptions`.

    Returns:
        `Falsification`.

    Example:
        >>> from dubins_jax.rare_events import linear_limit_state
        >>> res = falsify(linear_limit_state(4.0, 3), jax.random.PRNGKey(0))
        >>> round(res.beta, 3)   # z* = (4, 0, 0)
        4.0
    """
    if ls.value_and_grad is None:
        raise ValueError(f"limit state {ls.name!r} has no gradient: falsify needs one")
    o = options
    r, d = int(o.restarts), int(ls.dim)
    rollouts = 0.0
    if o.screen:
        z, rollouts = _screened_starts(ls, key, r, int(o.screen), o.screen_scale)
    else:
        z = o.init_scale * rng(key).standard_normal((r, d))
    # a decaying rate settles each restart onto the boundary instead of circling it
    opt = optax.adam(optax.cosine_decay_schedule(o.learning_rate, o.steps, alpha=0.05))
    state = opt.init(jnp.asarray(z))
    lam = np.zeros(r)
    mu = float(o.mu0)
    best_z = np.full((r, d), np.nan)
    best_n = np.full(r, np.inf)
    hist_g = np.zeros((o.steps, r))
    hist_n = np.zeros((o.steps, r))
    update = jax.jit(opt.update)
    for it in range(o.steps):
        g, dg = ls.value_and_grad(z)
        rollouts += ls.grad_cost * r
        norm = np.linalg.norm(z, axis=1)
        hist_g[it], hist_n[it] = g, norm
        better = (g <= 0) & (norm < best_n)
        best_z[better], best_n[better] = z[better], norm[better]
        c = g + o.epsilon
        grad = z + np.maximum(0.0, lam + mu * c)[:, None] * dg
        upd, state = update(jnp.asarray(grad), state)
        z = z + np.asarray(upd, np.float64)
        if (it + 1) % o.inner == 0:
            lam = np.maximum(0.0, lam + mu * c)
            mu = min(mu * o.mu_growth, o.mu_max)
    # the last iterate too
    g = ls.g(z)
    rollouts += r
    norm = np.linalg.norm(z, axis=1)
    better = (g <= 0) & (norm < best_n)
    best_z[better], best_n[better] = z[better], norm[better]
    found = bool(np.isfinite(best_n).any())
    i = int(np.argmin(best_n)) if found else 0
    zstar = best_z[i] if found else np.full(d, np.nan)
    beta = float(best_n[i]) if found else math.inf
    gstar = float(ls.g(zstar[None])[0]) if found else math.nan
    rollouts += 1 if found else 0
    return Falsification(
        z=zstar,
        beta=beta,
        form_p=normal_sf(beta) if found else 0.0,
        g=gstar,
        found=found,
        rollouts=rollouts,
        restarts_z=best_z,
        restarts_beta=best_n,
        history_g=hist_g,
        history_norm=hist_n,
    )


def _screened_starts(ls: LimitState, key, r: int, m: int, scale: float):
    """R starting points from m samples of scale·N(0, I): the failures of smallest ‖z‖
    first, then the samples of smallest g. A gradient cannot cross a discontinuity of g (a
    controller that switches, a loop taken or not), so a failure mode whose basin the
    restarts do not start in is never found; an inflated screen puts starts inside the
    basins of modes that plain sampling would almost never visit."""
    z = scale * rng(key).standard_normal((m, ls.dim))
    g = ls.g(z)
    norm = np.linalg.norm(z, axis=1)
    order = np.lexsort((np.where(g <= 0, norm, np.inf), np.where(g <= 0, -np.inf, g)))
    return z[order[:r]], float(m)


def design_points(res: Falsification, separation: float = 1.0, beta_window: float = 1.5):
    """The distinct failure modes among the restarts: (K, D) points sorted by ‖z‖, each at
    least `separation` from the kept ones and within `beta_window` of the smallest β (modes
    further out weigh less than e^{−β·window} relative to the first, at most)."""
    ok = np.isfinite(res.restarts_beta)
    pts = res.restarts_z[ok][np.argsort(res.restarts_beta[ok])]
    kept: list[np.ndarray] = []
    for p in pts:
        if np.linalg.norm(p) > np.linalg.norm(pts[0]) + beta_window:
            break
        if all(np.linalg.norm(p - q) > separation for q in kept):
            kept.append(p)
    return np.asarray(kept).reshape(-1, res.restarts_z.shape[1])


__all__ = ["normal_sf", "FalsifyOptions", "Falsification", "falsify", "design_points"]
