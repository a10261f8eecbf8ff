"""Pure pursuit: curvature 2 sin(α)/L towards the aim point, and capture along the plan."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from conftest import PAPER_X0

from dubins_jax import Vehicle, rollout_jit


def test_pure_pursuit_turns_towards_the_aim_point_with_curvature_2_sin_alpha_over_l(plan_cfg):
    from dubins_jax.controllers import PurePursuitGains, pure_pursuit_law

    g, veh = PurePursuitGains(2.0), Vehicle(1.0, 0.1)
    # aim point at distance L, 30 degrees to the left: kappa = 2 sin(30°)/L = 0.5
    u = pure_pursuit_law(
        g, jnp.array([0.0, 0.0, 0.0]), jnp.array([2.0 * np.cos(np.pi / 6), 2.0 * np.sin(np.pi / 6)]), veh
    )
    assert float(u) == pytest.approx(0.5, rel=1e-6)
    cfg, params, ref = plan_cfg
    m = rollout_jit(
        "pure_pursuit", params, jnp.asarray(PAPER_X0, jnp.float32), jax.random.PRNGKey(0), ref, cfg.n_steps
    ).metrics
    assert bool(m.captured) and float(m.final_error) < 0.05


def test_the_aim_point_is_the_reference_row_and_has_its_derivative():
    from dubins_jax.controllers.pure_pursuit import _aim_point

    states = jnp.asarray(np.random.default_rng(0).normal(size=(30, 3)), jnp.float32)
    aims = jnp.asarray([0, 7, 29, 7], jnp.int32)
    row = lambda s, a: (s[a][0], s[a][1])
    both = [jax.vmap(f, (None, 0))(states, aims) for f in (_aim_point, row)]
    for got, want in zip(*both):
        np.testing.assert_array_equal(np.asarray(got), np.asarray(want))
    # the reverse-mode derivative of a sum over samples (two of them at the same row)
    loss = lambda f: lambda s: sum(jnp.sum(jnp.sin(v)) for v in jax.vmap(f, (None, 0))(s, aims))
    grads = [np.asarray(jax.grad(loss(f))(states)) for f in (_aim_point, row)]
    np.testing.assert_array_equal(*grads)
