"""Planning across methods: resampling knots onto a grid, batch sizes sharing one compilation, and
no gradient through a plan."""

import jax.numpy as jnp
import numpy as np
import pytest
from conftest import EXACT_TIME

from dubins_jax import Orbit, Vehicle
from dubins_jax.planning import resample


def test_resample_preserves_the_heading_integral():
    knots = jnp.array([0.5, 0.0, -0.5, 0.25])
    grid = resample(knots, jnp.full(4, 1.3 / 4), 0.1, 20, 0.5)
    np.testing.assert_allclose(np.sum(grid[:13]) * 0.1, float(jnp.sum(knots)) * 1.3 / 4, atol=1e-6)
    np.testing.assert_allclose(grid[14:], 0.5, atol=1e-6)


def test_batch_sizes_share_one_compilation():
    # 20 and 200 starts pad to one bucket, and their grids round to one power of two.
    from dubins_jax import Orbit, PlannerOptions, Vehicle
    from dubins_jax.planning import batch, plan_grid_steps, plan_starts

    rng = np.random.default_rng(0)
    opts = PlannerOptions(method="exact")
    sizes = []
    for b in (20, 200):
        x = np.c_[rng.uniform(-9, 9, (b, 2)), rng.uniform(-3, 3, b)]
        x = x[np.hypot(x[:, 0], x[:, 1]) > 3]
        before = batch._exact_plans._cache_size()
        p = plan_starts(x, Vehicle(), Orbit(), 0.05, plan_grid_steps(20.0 + b / 100, 0.05), options=opts)
        sizes.append(batch._exact_plans._cache_size() - before)
        assert p.controls.shape[0] == x.shape[0]
    assert sizes[1] == 0  # the second size compiled nothing new
    assert plan_grid_steps(20.0, 0.05) == plan_grid_steps(22.0, 0.05) == 1024


@pytest.mark.parametrize("method", ["shooting", "exact"])
def test_grad_through_a_plan_raises_instead_of_nan(method):
    import jax

    from dubins_jax import PlannerOptions, plan, plan_jit

    x0 = jnp.array([10.0, 1.0, np.pi - 0.2])
    with pytest.raises(TypeError, match="not differentiable"):
        jax.grad(
            lambda r: (
                plan_jit(x0, Vehicle(1.0, r), Orbit(), 0.05, 256, options=PlannerOptions(method=method)).time_to_orbit
            )
        )(2.0)
    # differentiating something else through a fixed plan is fine
    g = jax.jit(
        jax.grad(
            lambda k: k * plan(x0, Vehicle(), Orbit(), 0.05, 64, options=PlannerOptions(method="exact")).time_to_orbit
        )
    )(1.0)
    assert float(g) == pytest.approx(EXACT_TIME, abs=1e-3)


_TWO_DEVICE_SCRIPT = """
import sys
import numpy as np
from dubins_jax import Orbit, Vehicle
from dubins_jax.bench.planner import random_starts
from dubins_jax.planning import plan_starts

orbit = Orbit((0.0, 0.0), 2.0)
p = plan_starts(random_starts(300, 0, orbit=orbit), Vehicle(1.0, 2.0), orbit, 0.05, 20)
np.savez(sys.argv[1], **{f: np.asarray(getattr(p, f)) for f in p._fields})
"""


@pytest.mark.slow
def test_hundreds_of_starts_on_two_host_devices_finish_and_match_one_device(tmp_path):
    # The scenario that once hung (`planning.batch.BUCKETS`: a 256-start batch on two XLA CPU
    # host devices deadlocks in the LAPACK solve): 300 starts, five chunks of 64, on two
    # devices and on one, each in a process of its own (the count is fixed when JAX starts)
    # with XLA's default flags, as the command line compiles.  Both finish, and a start's plan
    # is bitwise the same with 32 starts a device as with 64.
    import os
    import subprocess
    import sys

    plans = []
    for n in (2, 1):
        out = tmp_path / f"plans_{n}.npz"
        env = {**os.environ, "XLA_FLAGS": f"--xla_force_host_platform_device_count={n}"}
        r = subprocess.run(
            [sys.executable, "-c", _TWO_DEVICE_SCRIPT, str(out)], env=env, capture_output=True, text=True, timeout=300
        )
        assert r.returncode == 0, r.stderr[-2000:]
        plans.append(np.load(out))
    two, one = plans
    assert two["time_to_orbit"].shape == (300,)
    for f in two.files:
        assert np.array_equal(two[f], one[f]), f
