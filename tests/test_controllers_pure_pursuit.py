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
