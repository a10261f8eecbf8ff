"""Shooting planner against the exact minimum time of the paper's start."""

import jax.numpy as jnp
import numpy as np
import pytest
from conftest import EXACT_TIME

from dubins_jax import Orbit, Vehicle, orbit_distance, tangent_heading_error


def test_plan_joins_within_two_percent_of_the_exact_time(paper_plan):
    p = paper_plan
    assert bool(p.converged)
    gap = (float(p.time_to_orbit) - EXACT_TIME) / EXACT_TIME
    assert -1e-4 <= gap <= 0.02, gap  # it cannot beat the optimum (up to float32 noise)
    # the default (switching-time) plan is the exact bang-off-bang LSR
    assert abs(gap) < 1e-4
    np.testing.assert_allclose(np.abs(np.asarray(p.knots_controls)), [0.5, 0.0, 0.5], atol=1e-6)


def test_one_compiled_solve_serves_every_grid(paper_plan):
    # plan_jit compiles the solve apart from its grid: a new horizon or step reuses the solve
    # that paper_plan (the default config's) compiled, and the two programs give the answer of
    # one program for the whole plan, bit for bit (checked with the exact method: the shooting
    # one's single program takes seconds to compile; it was compared by hand for 4 starts in
    # float32 and float64, every field equal).
    import jax

    from dubins_jax import PlannerOptions, plan, plan_jit
    from dubins_jax.config import Config
    from dubins_jax.planning import solve_jit
    from dubins_jax.study import planner_options, sim_params

    cfg = Config()
    params = sim_params(cfg, jnp.float32)
    x0 = jnp.asarray(paper_plan.x0)
    before = solve_jit._cache_size()
    for dt, n in ((0.05, 300), (0.1, 300), (0.05, 2000)):
        p = plan_jit(x0, params.vehicle, params.orbit, jnp.float32(dt), n, options=planner_options(cfg))
        assert p.states.shape == (n + 1, 3)
        assert float(p.time_to_orbit) == float(paper_plan.time_to_orbit)
    assert solve_jit._cache_size() == before  # no new solve compiled
    opts = PlannerOptions(method="exact")
    whole = jax.jit(plan, static_argnames=("n_steps", "options"))(
        x0, params.vehicle, params.orbit, 0.05, 256, options=opts
    )
    split = plan_jit(x0, params.vehicle, params.orbit, 0.05, 256, options=opts)
    for k in whole._fields:
        np.testing.assert_array_equal(np.asarray(getattr(split, k)), np.asarray(getattr(whole, k)), err_msg=k)


GRID = 512  # one grid length for the batched tests, so they share one compilation


FIXED_STARTS = np.array(
    [
        [10.0, 1.0, np.pi - 0.2],
        [6.0, -7.0, 0.5],
        [-9.0, 4.0, 2.0],
        [0.0, 11.0, -1.0],
        [-4.0, -10.0, 3.0],
        [11.0, -11.0, -2.5],
        [-11.5, 0.5, 0.0],
        [3.5, 3.5, 0.8],
        [-3.0, 4.0, -2.0],
        [7.0, 8.0, 1.5],
        [-8.0, -8.0, -0.7],
        [12.0, 6.0, 2.2],
    ]
)


@pytest.mark.parametrize("r", [2.0, 1.0])
def test_shooting_gap_on_fixed_starts(r):
    # Measured as the planner's targets define it: flown with the exact arc step, joined within
    # 2% of R and 0.02 rad and staying there 2 s, against the exact plan measured the same way.
    import jax

    from dubins_jax import PlannerOptions
    from dubins_jax.planning import plan_starts
    from dubins_jax.planning.evaluate import join_time

    veh, orb = Vehicle(1.0, r), Orbit()
    x0s = jnp.asarray(FIXED_STARTS, jnp.float32)
    measure = jax.jit(jax.vmap(lambda a, b, c: join_time(a, b, c, veh, orb)))
    # plan_starts pads to one bucket: every test here shares one compiled planner
    shoot = plan_starts(x0s, veh, orb, 0.05, GRID)
    exact = plan_starts(x0s, veh, orb, 0.05, GRID, options=PlannerOptions(method="exact"))
    js = np.asarray(measure(x0s, shoot.knots_controls, shoot.knots_durations))
    je = np.asarray(measure(x0s, exact.knots_controls, exact.knots_durations))
    assert np.all(np.isfinite(js)) and np.all(np.isfinite(je))
    gap = (js - je) / np.asarray(exact.time_to_orbit)
    assert np.median(gap) <= 0.005 and np.max(gap) <= 0.02, gap


def test_plan_is_feasible_and_ends_on_the_orbit(paper_plan):
    p = paper_plan
    assert float(jnp.max(jnp.abs(p.controls))) <= 0.5 + 1e-6
    orbit = Orbit()
    j = int(p.join_index)
    after = p.states[j:]
    d = np.abs(np.asarray(jnp.hypot(after[:, 0], after[:, 1])) - 2.0)
    assert d.max() < 1e-3
    # the grid state just before the projection is already on C (within the tolerances)
    s = p.states[j - 1]
    assert abs(float(orbit_distance(s, orbit))) < 0.04
    assert abs(float(tangent_heading_error(s, orbit))) < 0.05
    np.testing.assert_allclose(p.controls[j:], 0.5, atol=1e-6)
    # the rollout grid replays the plan: the grid's heading at the join matches the optimiser's
    T = float(p.time_to_orbit)
    assert (
        abs(
            float(jnp.sum(p.knots_controls * p.knots_durations))
            - float(jnp.sum(p.controls[:j]) * 0.05 - 0.5 * (j * 0.05 - T))
        )
        < 1e-3
    )


def test_plan_batch_respects_the_orbit_symmetry(paper_plan):
    # A rotation by π about c maps the counter-clockwise circle onto itself, so the start
    # (x, y, θ) and its image (−x, −y, θ + π) have the same minimum time and opposite
    # join points: the planner must find the mirrored side by itself.
    from dubins_jax.planning import plan_starts

    veh, orb = Vehicle(), Orbit()
    x0s = jnp.array([[8.0, 2.0, np.pi], [-8.0, -2.0, 0.0], [10.0, 1.0, np.pi - 0.2]])
    plans = plan_starts(x0s, veh, orb, 0.05, GRID)
    assert plans.states.shape == (3, GRID + 1, 3) and plans.controls.shape == (3, GRID)
    assert bool(jnp.all(plans.converged))
    np.testing.assert_allclose(plans.time_to_orbit[0], plans.time_to_orbit[1], rtol=5e-3)
    j0, j1 = int(plans.join_index[0]), int(plans.join_index[1])
    np.testing.assert_allclose(plans.states[0, j0, :2], -plans.states[1, j1, :2], atol=0.1)
    # batched (vmap, padded, sharded) equals the single jitted plan of the paper's start
    np.testing.assert_allclose(plans.time_to_orbit[2], paper_plan.time_to_orbit, rtol=1e-5)


def test_more_turn_authority_is_never_slower():
    # Any path flyable with turn radius r is flyable with r' < r: T(r) is non-decreasing in r.
    from dubins_jax.planning import plan_starts

    x0s = jnp.array([[10.0, 1.0, np.pi - 0.2], [6.0, -7.0, 0.5]])
    times = []
    for r in (0.5, 1.0, 2.0):
        p = plan_starts(x0s, Vehicle(1.0, r), Orbit(), 0.05, GRID)
        assert bool(jnp.all(p.converged))
        times.append(np.asarray(p.time_to_orbit))
    times = np.array(times)
    assert np.all(np.diff(times, axis=0) >= -1e-3 * times[1:]), times


@pytest.mark.slow
@pytest.mark.parametrize("r", [2.0, 1.0])
def test_shooting_gap_on_1000_random_starts(r):
    # The planner's targets: median gap ≤ 0.5%, p95 ≤ 2%, no start failing to join.
    import jax

    from dubins_jax import PlannerOptions, plan_batch
    from dubins_jax.bench import random_starts
    from dubins_jax.planning.evaluate import join_time

    veh, orb = Vehicle(1.0, r), Orbit()
    x0s = jnp.asarray(random_starts(1000, seed=0), jnp.float32)
    measure = jax.jit(jax.vmap(lambda a, b, c: join_time(a, b, c, veh, orb)))
    shoot = plan_batch(x0s, veh, orb, 0.05, 20)
    exact = plan_batch(x0s, veh, orb, 0.05, 20, options=PlannerOptions(method="exact"))
    js = np.asarray(measure(x0s, shoot.knots_controls, shoot.knots_durations))
    je = np.asarray(measure(x0s, exact.knots_controls, exact.knots_durations))
    assert np.all(np.isfinite(js))
    gap = (js - je) / np.asarray(exact.time_to_orbit)
    assert np.median(gap) <= 0.005 and np.quantile(gap, 0.95) <= 0.02
