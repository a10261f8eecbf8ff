"""Time-varying LQR about the plan.

Notation: reference poses s_r,i and rates u_r,i on the rollout's time grid (i = time index);
error e_i = (x − x_r,i, y − y_r,i, wrap(θ − θ_r,i)) in the world frame.

Linearise the exact step s_{i+1} = f(s_i, u_i) about the reference (`jax.jacfwd`):
A_i = ∂f/∂s, B_i = ∂f/∂u at (s_r,i, u_r,i).  The backward Riccati recursion (`lax.scan`)

    P_M = Q_f,   K_i = (R + B_iᵀ P_{i+1} B_i)⁻¹ B_iᵀ P_{i+1} A_i,
    P_i = Q + A_iᵀ P_{i+1} (A_i − B_i K_i)

gives the feedback u_i = clip(u_r,i − K_i e_i).  The gains depend on the reference and the
parameters only, so the rollout computes them once per batch (`prepare`), not per sample.
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp

from ..dynamics import Vehicle, clip_rate, step, wrap_angle
from ..reference import time_index
from .contract import Controller


class TvlqrGains(NamedTuple):
    """Diagonal weights of the LQR cost Σ eᵀQe + R u² + e_Mᵀ Q_f e_M.

    Attributes:
        q: (3,) state weights (x, y, θ).
        r: control weight (> 0).
        q_final: (3,) terminal weights.
    """

    q: tuple = (1.0, 1.0, 1.0)
    r: float = 1.0
    q_final: tuple = (10.0, 10.0, 10.0)


def linearize(ref_states, ref_controls, vehicle: Vehicle, dt):
    """A (M, 3, 3) and B (M, 3) of the exact step about each reference point."""
    fa = jax.jacfwd(lambda s, u: step(s, u, vehicle, dt), argnums=(0, 1))
    return jax.vmap(fa)(ref_states, ref_controls)


def riccati_gains(a, b, q, r, q_final):
    """Feedback gains K_i (M, 3) of the backward Riccati recursion for x_{i+1} = A_i x_i + B_i u_i.

    Args:
        a: (M, 3, 3); b: (M, 3); q: (3, 3); r: scalar; q_final: (3, 3).
    """

    def back(p, ab):
        ai, bi = ab
        pb = p @ bi
        k = (bi @ p @ ai) / (r + bi @ pb)
        p_new = q + ai.T @ p @ (ai - jnp.outer(bi, k))
        return 0.5 * (p_new + p_new.T), k

    _, ks = jax.lax.scan(back, q_final, (a, b), reverse=True)
    return ks


def tvlqr_gains(gains: TvlqrGains, ref_states, ref_controls, vehicle: Vehicle, dt):
    """K (M, 3) about a reference (states (M, 3), controls (M,))."""
    a, b = linearize(ref_states, ref_controls, vehicle, dt)
    dtype = ref_states.dtype
    q = jnp.diag(jnp.asarray(gains.q, dtype))
    qf = jnp.diag(jnp.asarray(gains.q_final, dtype))
    return riccati_gains(a, b, q, jnp.asarray(gains.r, dtype), qf)


def tvlqr_law(k_i, state, ref_pose, u_ref, vehicle: Vehicle):
    """u = clip(u_ref − K_i e), e = (x − x_r, y − y_r, wrap(θ − θ_r)) (scalar)."""
    e = jnp.stack([state[0] - ref_pose[0], state[1] - ref_pose[1], wrap_angle(state[2] - ref_pose[2])])
    return clip_rate(u_ref - k_i @ e, vehicle)


def _prepare(gains: TvlqrGains, ref, vehicle: Vehicle, dt):
    return tvlqr_gains(gains, ref.states, ref.controls, vehicle, dt)


def _act(gains: TvlqrGains, obs, carry):
    k = time_index(obs.ref, obs.i)
    return tvlqr_law(obs.data[k], obs.state, obs.ref.states[k], obs.ref.controls[k], obs.vehicle), carry


TVLQR = Controller(act=_act, gains=TvlqrGains(), name="tvlqr", uses_reference=True, prepare=_prepare, clipped=True)
"""TVLQR about the plan as a `Controller` (its gains K_i computed once per batch by `prepare`)."""
