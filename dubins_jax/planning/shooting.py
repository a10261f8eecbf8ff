"""Switching-time shooting on optax: the default planner (method "shooting").

Notation: start x0 (3,); a word is three constant-rate segments with signs
(s₁, s₂, s₃) ∈ {−1, 0, +1}³ (L = +u_max, S = 0, R = −u_max) and durations
τ_k = (r/v)·softplus(z_k) > 0, so the controls are bounded by construction and the
terminal state is three exact arcs (no discretisation, no scan over time).  The loss

    L(z) = T + μ/2 · [ d(s_T)² + 2 (1 − cos e(s_T)) ] + w_u · u_max² · Σ_{turns} τ_k

covers the time T = Στ_k, the distance d to C, the heading error e to C's
counter-clockwise tangent and the control effort.  μ grows geometrically from
`penalty_start` to `penalty_end` while Adam (cosine-decayed step) runs inside
`lax.scan`, keeping the loss and gradient-norm histories.

Adam gets close quickly but converges slowly at the end, so 200 iterations are
followed by 8 Newton steps on the KKT system of min T s.t. d = 0, sin e = 0 (three
unknowns, two constraints; multipliers started from μ·residual).

Multi-start: the six Dubins sign patterns (LSL, RSR, LSR, RSL, RLR, LRL) × three initial
turn durations (0.25, 1.5, 3.5 in units of r/v, around a middle part as long as the
distance to C) = 18 starts per plan; the feasible one (terminal residuals within the
tolerances) with the smallest T wins.  Time-optimal paths to C are bang-off-bang with at most
three segments (Dubins), so this parameterisation contains the optimum; what the
optimiser adds is finding the joining point on C by itself, with no Δθ trick.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

from ..dynamics import Vehicle, plain_sincos, step, wrap_angle
from ..frames import Orbit, orbit_distance, tangent_heading_error
from .exact import WORD_SIGNS
from .solution import Plan, PlannerOptions, Solution, minimise_with_penalty, on_orbit, solution_on_grid

DEFAULT_ITERATIONS = 200
DEFAULT_LEARNING_RATE = 0.07
NEWTON_STEPS = 8
_TURNS = (0.25, 1.5, 3.5)  # initial turn durations, in units of r/v


def _softplus_inv(y):
    return y + jnp.log(-jnp.expm1(-y))


def _arc_ends(x0, tau, signs, vehicle):
    """The states (3, 3) at the end of each of the three arcs."""
    s, ends = x0, []
    for k in range(3):
        s = step(s, signs[k] * vehicle.u_max, vehicle, tau[k], trig=plain_sincos)
        ends.append(s)
    return jnp.stack(ends)


def _arcs(x0, tau, signs, vehicle):
    return _arc_ends(x0, tau, signs, vehicle)[-1]


def _terminal(x0, z, signs, vehicle):
    tau = jax.nn.softplus(z) * vehicle.turn_radius / vehicle.speed
    return _arcs(x0, tau, signs, vehicle), tau


def _residual(tau, x0, signs, vehicle, orbit):
    s = _arcs(x0, tau, signs, vehicle)
    return jnp.stack([orbit_distance(s, orbit), jnp.sin(tangent_heading_error(s, orbit))])


def _terminal_terms(tau, x0, signs, vehicle, orbit):
    """Distance d and heading error e of the end of the three arcs to C, and their
    gradients ∂d/∂τ, ∂e/∂τ (3,) in closed form (small graphs compile fast).

    Lengthening arc k by dτ moves the end by v·e(θ_k)·dτ (e the unit heading at the end
    of arc k) and turns the rest of the path, p₃ − p_k, by s_k·ω·dτ about that point:
    ∂p₃/∂τ_k = v e(θ_k) + s_k ω J(p₃ − p_k), J the quarter turn; ∂θ₃/∂τ_k = s_k ω.
    """
    ends = _arc_ends(x0, tau, signs, vehicle)
    omega = signs * vehicle.u_max  # (3,)
    p3 = ends[-1, :2]
    rest = p3[None, :] - ends[:, :2]  # (3, 2)
    dp = vehicle.speed * jnp.stack([jnp.cos(ends[:, 2]), jnp.sin(ends[:, 2])], 1) + omega[:, None] * jnp.stack(
        [-rest[:, 1], rest[:, 0]], 1
    )  # (3, 2): row k = ∂p₃/∂τ_k
    q = p3 - jnp.asarray(orbit.center, p3.dtype)
    rho2 = jnp.dot(q, q)
    rho = jnp.sqrt(rho2)
    e = wrap_angle(ends[-1, 2] - jnp.arctan2(q[1], q[0]) - 0.5 * jnp.pi)
    return rho - orbit.radius, e, dp @ q / rho, omega - dp @ jnp.stack([-q[1], q[0]]) / rho2


def _residual_jacobian(tau, x0, signs, vehicle, orbit):
    """∂residual/∂τ (2, 3) in closed form; residual = (d, sin e)."""
    _, e, d_dist, d_e = _terminal_terms(tau, x0, signs, vehicle, orbit)
    return jnp.stack([d_dist, jnp.cos(e) * d_e])


def _loss_and_grad(z, mu, x0, signs, vehicle, orbit, opts: PlannerOptions):
    """`_loss` and its gradient in z, in closed form (no autodiff through the arcs)."""
    scale = vehicle.turn_radius / vehicle.speed
    tau = jax.nn.softplus(z) * scale
    d, e, d_dist, d_e = _terminal_terms(tau, x0, signs, vehicle, orbit)
    w = opts.effort_weight * vehicle.u_max**2 * jnp.abs(signs)
    loss = jnp.sum(tau) + 0.5 * mu * (d * d + 2.0 * (1.0 - jnp.cos(e))) + jnp.sum(w * tau)
    g_tau = 1.0 + mu * (d * d_dist + jnp.sin(e) * d_e) + w
    return loss, g_tau * jax.nn.sigmoid(z) * scale


def _lagrangian_hessian(tau, lam, x0, signs, vehicle, orbit):
    """Σᵢ λᵢ ∇²residualᵢ (3, 3) by central differences of the closed-form Jacobian.

    Six batched evaluations of a closed form compile far faster than forward mode through
    the arcs, and Newton needs the Hessian only to converge (the fixed point is set by the
    exact residual and Jacobian): a relative error of ~1e-4 in float32 slows it negligibly.
    """
    h = (1e-3 if tau.dtype == jnp.float32 else 1e-5) * vehicle.turn_radius / vehicle.speed
    pert = tau[None, :] + h * jnp.concatenate([jnp.eye(3, dtype=tau.dtype), -jnp.eye(3, dtype=tau.dtype)])
    grads = jax.vmap(lambda t: lam @ _residual_jacobian(t, x0, signs, vehicle, orbit))(pert)  # (6, 3)
    hess = (grads[:3] - grads[3:]) / (2.0 * h)  # row k: ∂(λᵀJ)/∂τ_k
    return 0.5 * (hess + hess.T)


def _polish(x0, tau, signs, vehicle, orbit, opts: PlannerOptions, steps: int = NEWTON_STEPS):
    """Newton steps on the KKT system of min Στ s.t. residual(τ) = 0 (τ ≥ 0 kept by clipping).

    Adam on the penalty gets close quickly but converges slowly at the end; with only
    three unknowns and two constraints, a few exact Newton-KKT steps finish the job.
    The constraint Jacobian is in closed form and the Hessian of the Lagrangian comes from
    its differences (`_lagrangian_hessian`): the autodiff Hessian of the three arcs made this
    the slowest part of the planner to compile.  A step that is not finite is not taken.
    """
    # At a minimum of the penalty, 1 + μ Jᵀg = 0: μ·g estimates the multipliers.
    lam = opts.penalty_end * _residual(tau, x0, signs, vehicle, orbit)

    def newton(carry, _):
        tau, lam = carry
        g = _residual(tau, x0, signs, vehicle, orbit)
        jac = _residual_jacobian(tau, x0, signs, vehicle, orbit)
        hess = _lagrangian_hessian(tau, lam, x0, signs, vehicle, orbit)
        kkt = jnp.block([[hess + 1e-6 * jnp.eye(3, dtype=tau.dtype), jac.T], [jac, jnp.zeros((2, 2), tau.dtype)]])
        rhs = -jnp.concatenate([jnp.ones(3, tau.dtype) + jac.T @ lam, g])
        sol = jnp.linalg.solve(kkt, rhs)
        new_tau = jnp.maximum(tau + sol[:3], 0.0)
        good = jnp.all(jnp.isfinite(sol))
        return (jnp.where(good, new_tau, tau), jnp.where(good, lam + sol[3:], lam)), None

    (tau_new, _), _ = jax.lax.scan(newton, (tau, lam), None, length=steps)
    # Keep the polished point only if it is feasible and near where Adam ended (Newton may
    # also find another stationary point; a penalty minimum is slightly infeasible with a
    # slightly smaller T, so "near" is a relative 5%).
    res_new = _residual(tau_new, x0, signs, vehicle, orbit)
    ok = (
        jnp.all(jnp.isfinite(tau_new))
        & (jnp.abs(res_new[0]) <= 1e-3 * orbit.radius)
        & (jnp.abs(res_new[1]) <= 1e-3)
        & (jnp.sum(tau_new) <= 1.05 * jnp.sum(tau))
    )
    return jnp.where(ok, tau_new, tau)


def _loss(z, x0, signs, mu, vehicle, orbit, opts: PlannerOptions):
    s, tau = _terminal(x0, z, signs, vehicle)
    d = orbit_distance(s, orbit)
    e = tangent_heading_error(s, orbit)
    effort = vehicle.u_max**2 * jnp.sum(jnp.abs(signs) * tau)
    return jnp.sum(tau) + 0.5 * mu * (d * d + 2.0 * (1.0 - jnp.cos(e))) + opts.effort_weight * effort


def _solve_one(x0, signs, turn, vehicle, orbit, opts: PlannerOptions):
    iterations = opts.iterations or DEFAULT_ITERATIONS
    c = jnp.asarray(orbit.center)
    dist = jnp.maximum(jnp.hypot(x0[0] - c[0], x0[1] - c[1]) - orbit.radius, 0.1 * orbit.radius)
    # Middle segment: as long as the distance to C when straight, a half turn when curved.
    middle = jnp.where(signs[1] == 0, dist / vehicle.turn_radius, jnp.pi)
    z0 = _softplus_inv(jnp.stack([turn, middle, turn]).astype(x0.dtype))
    z, losses, gnorms = minimise_with_penalty(
        lambda z, mu: _loss(z, x0, signs, mu, vehicle, orbit, opts),
        z0,
        opts,
        iterations,
        opts.learning_rate or DEFAULT_LEARNING_RATE,
        value_and_grad=lambda z, mu: _loss_and_grad(z, mu, x0, signs, vehicle, orbit, opts),
    )
    tau = _polish(x0, jax.nn.softplus(z) * vehicle.turn_radius / vehicle.speed, signs, vehicle, orbit, opts)
    return tau, on_orbit(_arcs(x0, tau, signs, vehicle), orbit, opts), losses, gnorms


def _starts(dtype):
    signs = jnp.asarray([w for w in WORD_SIGNS for _ in _TURNS], dtype)
    turns = jnp.asarray([t for _ in WORD_SIGNS for t in _TURNS], dtype)
    words = jnp.asarray([i for i in range(len(WORD_SIGNS)) for _ in _TURNS], jnp.int32)
    return signs, turns, words


def solve_shooting(x0, vehicle: Vehicle, orbit: Orbit, *, options: PlannerOptions = PlannerOptions()) -> Solution:
    """The minimum-time join of C from x0 by multi-start switching-time shooting.

    Args:
        x0: (3,) start.
        vehicle, orbit: model (numeric leaves).
        options: `PlannerOptions` (static).

    Returns:
        `Solution` whose knots (3,) are the segments; `direction` holds the winning start's
        signs (3,), `word` its word index.
    """
    signs, turns, words = _starts(x0.dtype)
    tau, ok, losses, gnorms = jax.vmap(lambda s, t: _solve_one(x0, s, t, vehicle, orbit, options))(signs, turns)
    total = jnp.sum(tau, axis=1)
    best = jnp.where(jnp.any(ok), jnp.argmin(jnp.where(ok, total, jnp.inf)), jnp.argmin(losses[:, -1]))
    return Solution(
        knots_controls=signs[best] * vehicle.u_max,
        knots_durations=tau[best],
        converged=ok[best],
        final_loss=losses[best, -1],
        direction=signs[best],
        loss_history=losses[best],
        grad_norm_history=gnorms[best],
        word=words[best],
    )


def plan_shooting(
    x0, vehicle: Vehicle, orbit: Orbit, dt, n_steps: int, *, options: PlannerOptions = PlannerOptions()
) -> Plan:
    """Plan the minimum-time join of C from x0 by multi-start switching-time shooting
    (`solve_shooting`, on the rollout grid).

    Args:
        x0: (3,) start.
        vehicle, orbit: model (numeric leaves).
        dt: rollout step.
        n_steps: N, length of the returned grid (the rollout horizon plus margin).
        options: `PlannerOptions` (static).

    Returns:
        `Plan` with controls (N,) and states (N+1, 3); knots (3,) are the segments;
        `direction` holds the winning start's signs (3,); `word` its word index.

    Example:
        >>> x0 = jnp.array([10., 1., jnp.pi - 0.2])
        >>> p = jax.jit(plan_shooting, static_argnums=4)(x0, Vehicle(), Orbit(), 0.05, 300)  # one program, N static
        >>> abs(float(p.time_to_orbit) - 8.6895) < 1e-3   # the exact optimum
        True
    """
    return solution_on_grid(x0, solve_shooting(x0, vehicle, orbit, options=options), vehicle, orbit, dt, n_steps)
