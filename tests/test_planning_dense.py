"""The dense planner against the exact minimum time of the paper's start."""

import jax.numpy as jnp
import numpy as np
from conftest import EXACT_TIME


def test_dense_planner_is_within_one_percent(paper_model):
    from dubins_jax import PlannerOptions, plan_jit

    veh, orb = paper_model
    p = plan_jit(jnp.array([10.0, 1.0, np.pi - 0.2]), veh, orb, 0.05, 400, options=PlannerOptions(method="dense"))
    assert bool(p.converged)
    assert 0.0 <= (float(p.time_to_orbit) - EXACT_TIME) / EXACT_TIME < 0.01
