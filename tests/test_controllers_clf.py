"""Loiter CLF: Lyapunov decrease, escape time, capture from the paper's start, gradients."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from conftest import PAPER_X0
from hypothesis import given, settings
from hypothesis import strategies as st

from dubins_jax import (
    ClfGains,
    Orbit,
    SimParams,
    Vehicle,
    as_params,
    dummy_reference,
    escape_time,
    from_shifted_frame,
    kbar,
    loiter_clf,
    lyapunov,
    lyapunov_rate,
    rollout_jit,
    shifted_frame,
)
from dubins_jax.dynamics import vector_field
from dubins_jax.reference import simulate_controls

VEH, ORB = Vehicle(1.0, 2.0), Orbit((0.5, -1.0), 2.0)


@jax.jit
def _vdot_three_ways(s, gains):
    """u, V̇ in closed form, V̇ by the chain rule ∇V·f, and x̄ (jitted once: 200 examples
    of eager ops and an eager grad each took half a minute)."""
    u = loiter_clf(gains, s, ORB, VEH)
    chain = jnp.dot(jax.grad(lyapunov)(s, ORB), vector_field(s, u, VEH))
    return u, lyapunov_rate(s, u, ORB, VEH), chain, shifted_frame(s, ORB)[0]


@settings(max_examples=200, deadline=None)
@given(st.floats(-15, 15), st.floats(-15, 15), st.floats(-np.pi, np.pi), st.floats(-0.5, 0.49), st.floats(0.05, 3.0))
def test_vdot_closed_form_and_nonpositive_under_clf(x, y, th, a, eps):
    with jax.enable_x64(True):
        s = jnp.array([x, y, th])
        u, vdot, chain, xbar = _vdot_three_ways(s, ClfGains(jnp.float64(a), jnp.float64(eps)))
        assert vdot.dtype == jnp.float64
        np.testing.assert_allclose(vdot, chain, atol=1e-9 * (1 + abs(float(chain))))
        np.testing.assert_allclose(vdot, 2 * xbar * (1 - 2.0 * u), atol=1e-9 * (1 + abs(float(vdot))))
        assert float(vdot) <= 1e-12


_lyapunov_along = jax.jit(jax.vmap(lambda s: lyapunov(s, ORB)))  # one program, not one per operation


def test_v_does_not_grow_along_closed_loop(x64):
    params = as_params(SimParams(vehicle=VEH, orbit=ORB, dt=0.05), jnp.float64)
    for x0 in ([10.0, 1.0, np.pi - 0.2], [-6.0, 4.0, 0.3], [1.0, -1.5, 2.0]):
        out = rollout_jit(
            "clf",
            params,
            jnp.array(x0),
            jax.random.PRNGKey(0),
            dummy_reference(2, jnp.float64),
            800,
            keep_trajectory=True,
        )
        v = np.asarray(_lyapunov_along(out.states))
        # V̇ ≤ 0 in continuous time; the held-over-a-step rate allows O(dt²) growth per step.
        assert float(np.max(np.diff(v))) <= 2e-3
        assert float(v[-1]) < float(v[0])


_ESCAPE_DT, _ESCAPE_STEPS = 1e-3, 5200  # one length for every case: one program


@jax.jit
def _escape(xbar0, ybar0):
    """From (x̄0, ȳ0, θ = 0.4) on the orbit at the origin: the start's shifted frame, and the
    first time x̄ < 0 flying the full-rate turn, by the exact arc step (dt = 1 ms)."""
    veh, orb = Vehicle(1.0, 2.0), Orbit((0.0, 0.0), 2.0)
    s = from_shifted_frame(xbar0, ybar0, jnp.asarray(0.4, xbar0.dtype), orb)
    states = simulate_controls(s, jnp.full(_ESCAPE_STEPS, veh.u_max, xbar0.dtype), veh, _ESCAPE_DT)
    xbar = jax.vmap(lambda q: shifted_frame(q, orb)[0])(states)
    return shifted_frame(s, orb), jnp.argmax(xbar < 0.0) * _ESCAPE_DT


@pytest.mark.parametrize("ybar0", [-2.0, 0.0, 1.5])
def test_escape_time_of_section_3c(x64, ybar0):
    veh = Vehicle(1.0, 2.0)
    xbar0 = 1.2
    frame, t = _escape(jnp.float64(xbar0), jnp.float64(ybar0))
    np.testing.assert_allclose(frame, [xbar0, ybar0], atol=1e-12)
    if ybar0 < 0:  # the three cases as printed in Section III-C
        expected = -np.arctan(xbar0 / ybar0) / veh.u_max
    elif ybar0 == 0:
        expected = np.pi / (2 * veh.u_max)
    else:
        expected = (np.pi - np.arctan(xbar0 / ybar0)) / veh.u_max
    np.testing.assert_allclose(escape_time(xbar0, ybar0, veh), expected, rtol=1e-12)
    assert expected < _ESCAPE_STEPS * _ESCAPE_DT - 0.2
    assert abs(float(t) - expected) <= 2 * _ESCAPE_DT


def test_clf_captures_the_paper_start_with_default_gains():
    params = as_params(SimParams())
    out = rollout_jit("clf", params, jnp.array(PAPER_X0, jnp.float32), jax.random.PRNGKey(0), dummy_reference(), 1200)
    assert bool(out.metrics.captured)
    assert float(out.metrics.t_capture) < 30.0
    assert float(out.metrics.final_error) < 0.05


def test_gradients_finite_at_blend_edges(x64):
    gains = ClfGains(a=-0.2, eps=0.7)
    for xbar in (0.0, -0.7, -0.35, 0.3, -2.0):
        g = jax.grad(lambda x, a, e: kbar(x, ClfGains(a, e), 0.5), argnums=(0, 1, 2))(
            jnp.asarray(xbar), jnp.asarray(gains.a), jnp.asarray(gains.eps)
        )
        assert all(np.isfinite(float(v)) for v in g), (xbar, g)
    # Inside the blend the gradient matches central finite differences.
    f = lambda x: kbar(x, gains, 0.5)
    for xbar in (-0.1, -0.35, -0.6):
        fd = (f(xbar + 1e-6) - f(xbar - 1e-6)) / 2e-6
        np.testing.assert_allclose(jax.grad(f)(jnp.asarray(xbar)), fd, rtol=1e-6)


def test_kbar_values():
    gains = ClfGains(a=-0.2, eps=1.0)
    k = jax.jit(jax.vmap(lambda x: kbar(x, gains, 0.5)))  # one program for every value below
    assert np.asarray(k(jnp.asarray([0.0, -1.0, -5.0]))) == pytest.approx([0.5, -0.2, -0.2])
    # The blend is symmetric about its midpoint: exponent 1/(x+ε) + 1/x = 0 at x = −ε/2.
    xs = np.linspace(-1.0, 0.0, 101)
    ks = np.asarray(k(jnp.asarray(xs, jnp.float32)))
    assert ks[50] == pytest.approx(0.15, abs=1e-6) and xs[50] == -0.5
    assert bool(np.all(np.diff(ks) >= -1e-6))


def test_kbar_near_both_ends_of_the_blend_is_the_formula(x64):
    """k̄ evaluates its blend at x̄ clipped to [−ε + c, −c] (c = 10⁻³·min(ε, 1)): on the clipped
    stretches the formula itself is saturated, so k̄ is the formula there, down to x̄ = −5e-324."""
    a, u_top = -0.2, 0.5
    for eps in (0.02, 1.0, 50.0):
        c = 1e-3 * min(eps, 1.0)
        xs = np.concatenate(
            [
                -np.logspace(-320, np.log10(2 * c), 60),
                -eps + np.logspace(-12, np.log10(2 * c), 40),
                np.linspace(-1.5 * eps, 0.0, 301),
                [0.0, 5e-324, 1e-3, -5e-324],
            ]
        )
        k = np.asarray(jax.jit(jax.vmap(lambda x, a=a, eps=eps: kbar(x, ClfGains(a, eps), u_top)))(jnp.asarray(xs)))
        with np.errstate(over="ignore", divide="ignore", invalid="ignore"):
            blend = (u_top - a) / (1.0 + np.exp(1.0 / (xs + eps) + 1.0 / xs)) + a
        want = np.where(xs >= 0.0, u_top, np.where(xs > -eps, blend, a))
        np.testing.assert_allclose(k, want, rtol=2e-15, atol=1e-15, err_msg=f"eps={eps}")
