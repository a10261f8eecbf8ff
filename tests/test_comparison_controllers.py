"""Known answers for the comparison controllers: TVLQR, vector field, pure pursuit, kanayama_v."""
import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from dubins_jax import Vehicle, dummy_reference, rollout_batch, rollout_jit
from dubins_jax.config import Config, ConfigError, VehicleConfig, from_dict
from dubins_jax.controllers import CONTROLLERS, riccati_gains, vector_field_law, VectorFieldGains
from dubins_jax.controllers.vector_field import desired_course
from dubins_jax.disturbances import sample_keys
from dubins_jax.frames import Orbit
from dubins_jax.study import nominal_plan, sim_params

from conftest import PAPER_X0

NEW = ("tvlqr", "vector_field", "pure_pursuit", "kanayama_v")


def _dare(a, b, q, r):
    """Stabilising solution of the discrete algebraic Riccati equation, from the stable
    eigenvectors of the symplectic matrix (independent of the recursion under test)."""
    n = a.shape[0]
    ait = np.linalg.inv(a).T
    g = np.outer(b, b) / r
    z = np.block([[a + g @ ait @ q, -g @ ait], [-ait @ q, ait]])
    w, v = np.linalg.eig(z)
    stable = v[:, np.abs(w) < 1]
    p = np.real(stable[n:] @ np.linalg.inv(stable[:n]))
    return p, (b @ p @ a) / (r + b @ p @ b)


def test_tvlqr_gains_on_an_lti_system_converge_to_the_dare_solution(x64):
    rng = np.random.default_rng(0)
    a = np.eye(3) + 0.1 * rng.normal(size=(3, 3))
    b = rng.normal(size=3)
    q, r, qf = np.diag([1.0, 2.0, 0.5]), 0.7, np.diag([5.0, 5.0, 5.0])
    m = 400
    ks = np.asarray(riccati_gains(jnp.tile(a, (m, 1, 1)), jnp.tile(b, (m, 1)), jnp.asarray(q), r, jnp.asarray(qf)))
    _, k_dare = _dare(a, b, q, r)
    np.testing.assert_allclose(ks[0], k_dare, rtol=1e-8, atol=1e-10)
    assert not np.allclose(ks[-1], k_dare, rtol=1e-3)  # the end of the horizon still feels Q_f


@pytest.fixture(scope="module")
def plan_cfg():
    cfg = Config()
    return cfg, sim_params(cfg), nominal_plan(cfg).reference()


def test_tvlqr_tracks_the_plan_undisturbed(plan_cfg):
    cfg, params, ref = plan_cfg
    m = rollout_jit("tvlqr", params, jnp.asarray(PAPER_X0, jnp.float32), jax.random.PRNGKey(0), ref,
                    cfg.n_steps, keep_trajectory=True)
    assert float(m.metrics.final_error) < 0.05
    # it stays on the plan all the way, not just at the end
    dev = np.hypot(*(np.asarray(m.states[:, :2]) - np.asarray(ref.states[: cfg.n_steps + 1, :2])).T)
    assert dev.max() < 0.05


def test_vector_field_converges_to_the_orbit_from_the_papers_start(plan_cfg):
    cfg, params, ref = plan_cfg
    m = rollout_jit("vector_field", params, jnp.asarray(PAPER_X0, jnp.float32), jax.random.PRNGKey(0),
                    dummy_reference(), cfg.n_steps, keep_trajectory=True)
    assert bool(m.metrics.captured) and float(m.metrics.final_error) < 1e-3
    d = np.abs(np.hypot(*np.asarray(m.states[:, :2]).T) - 2.0)
    assert d[-200:].max() < 1e-3  # settled, not passing through


def test_vector_field_course_is_the_tangent_on_the_orbit_and_inward_far_away():
    orbit, g = Orbit((1.0, -2.0), 3.0), VectorFieldGains()
    for bearing in (0.3, 2.0, -2.5):
        p = np.array([1.0 + 3.0 * np.cos(bearing), -2.0 + 3.0 * np.sin(bearing), 0.0])
        chi = float(desired_course(jnp.asarray(p), orbit, g)[0])
        assert np.isclose(np.cos(chi - bearing - np.pi / 2), 1.0, atol=1e-6)
        far = np.array([1.0 + 1e4 * np.cos(bearing), -2.0 + 1e4 * np.sin(bearing), 0.0])
        chi = float(desired_course(jnp.asarray(far), orbit, g)[0])
        assert np.isclose(np.cos(chi - bearing - np.pi), 1.0, atol=1e-3)
    # on the orbit, heading along it: the feedforward is exactly the orbit's rate v/R
    p = jnp.array([4.0, -2.0, np.pi / 2])
    assert float(vector_field_law(g, p, orbit, Vehicle(1.0, 1.0))) == pytest.approx(1.0 / 3.0, abs=1e-6)


def test_pure_pursuit_turns_towards_the_aim_point_with_curvature_2_sin_alpha_over_l(plan_cfg):
    from dubins_jax.controllers import PurePursuitGains, pure_pursuit_law
    g, veh = PurePursuitGains(2.0), Vehicle(1.0, 0.1)
    # aim point at distance L, 30 degrees to the left: kappa = 2 sin(30°)/L = 0.5
    u = pure_pursuit_law(g, jnp.array([0.0, 0.0, 0.0]), jnp.array([2.0 * np.cos(np.pi / 6), 2.0 * np.sin(np.pi / 6)]), veh)
    assert float(u) == pytest.approx(0.5, rel=1e-6)
    cfg, params, ref = plan_cfg
    m = rollout_jit("pure_pursuit", params, jnp.asarray(PAPER_X0, jnp.float32), jax.random.PRNGKey(0), ref,
                    cfg.n_steps).metrics
    assert bool(m.captured) and float(m.final_error) < 0.05


def _relaxed(authority, horizon=60.0):
    cfg = dataclasses.replace(Config(horizon=horizon), vehicle=VehicleConfig(turn_radius=1.0, speed_authority=authority))
    return cfg, sim_params(cfg), nominal_plan(cfg).reference()


def test_kanayama_v_with_speed_authority_drives_the_along_track_lag_to_zero():
    # r = 1 < R = 2: the turn limit leaves room on both sides of the orbit's rate
    x0s = jnp.asarray(PAPER_X0, jnp.float32) + jnp.array([[0.0, 0.0, 0.0], [0.8, -0.6, 0.3], [-0.7, 0.9, -0.4]])
    keys = sample_keys(jax.random.PRNGKey(0), np.arange(3))
    lags = {}
    for authority in (False, True):
        cfg, params, ref = _relaxed(authority)
        out = rollout_batch("kanayama_v", params, x0s, keys, ref, cfg.n_steps, keep_trajectory=True)
        states = np.asarray(out.states)
        # along-track error against the schedule at the start of the last quarter and at the end
        def along(i):
            d = states[:, i, :2] - np.asarray(ref.states[i, :2])
            th = states[:, i, 2]
            return np.abs(np.cos(th) * d[:, 0] + np.sin(th) * d[:, 1])
        lags[authority] = (along(cfg.n_steps // 2), along(cfg.n_steps), np.asarray(out.metrics.lag))
    early, late, lag = lags[True]
    assert np.all(late < 1e-3) and np.all(lag < 1e-2)
    assert np.all(late <= early + 1e-6)
    # without speed authority the disturbed starts keep a lag (the constant-speed limit)
    assert np.all(lags[False][1][1:] > 10 * lags[True][1][1:])


def test_without_speed_authority_every_other_controller_is_unchanged():
    # speed authority only reaches the controller that commands a speed
    x0s = jnp.asarray(PAPER_X0, jnp.float32) + jnp.array([[0.3, -0.2, 0.1], [-0.5, 0.4, -0.2]])
    keys = sample_keys(jax.random.PRNGKey(0), np.arange(2))
    # the horizon of the study below, whose programs (of the same shapes) these then share
    (cfg, p_off, ref), (_, p_on, _) = _relaxed(False, 20.0), _relaxed(True, 20.0)
    for c in CONTROLLERS:
        if CONTROLLERS[c].commands_speed:
            continue
        a = rollout_batch(c, p_off, x0s, keys, ref, cfg.n_steps).metrics
        b = rollout_batch(c, p_on, x0s, keys, ref, cfg.n_steps).metrics
        np.testing.assert_array_equal(np.asarray(a.final_error), np.asarray(b.final_error), err_msg=c)


@pytest.mark.parametrize("bad, field", [
    ({"vehicle": {"speed_authority": 1}}, "vehicle.speed_authority"),
    # cross-field rules hold where they apply: v_min/v_max with speed authority,
    # the pure-pursuit distance when pure pursuit runs
    ({"vehicle": {"v_min": 1.5, "speed_authority": True}}, "vehicle.v_min"),
    ({"vehicle": {"v_max": 0.5, "speed_authority": True}}, "vehicle.v_max"),
    ({"tvlqr": {"r": 0.0}}, "tvlqr.r"),
    ({"tvlqr": {"q": [1.0, -1.0, 1.0]}}, "tvlqr.q"),
    ({"vector_field": {"k_orbit": 0.0}}, "vector_field.k_orbit"),
    ({"pure_pursuit": {"distance": 50.0}, "controllers": ["pure_pursuit"]}, "pure_pursuit.distance"),
    ({"kanayama": {"k_x": -1.0}}, "kanayama.k_x"),
])
def test_bad_comparison_settings_name_the_field(bad, field):
    with pytest.raises(ConfigError, match=field.replace(".", r"\.")):
        from_dict(bad)


def test_new_controllers_run_in_a_study_with_the_same_draws(tmp_path):
    from dubins_jax.cli import main
    from dubins_jax.results import read_results
    out, cfg = tmp_path / "s.h5", tmp_path / "s.toml"
    # the horizon of test_study_cli's SMALL, and the default planner, whose solve the test run
    # has cached
    cfg.write_text('samples = 16\nhorizon = 20.0\n'
                   'controllers = ["clf", "tvlqr", "vector_field", "pure_pursuit", "kanayama_v"]\n'
                   '[vehicle]\nspeed_authority = true\n')
    assert main(["study", str(cfg), "--out", str(out), "--no-progress"]) == 0
    res = read_results(out)
    starts = [np.asarray(res[c]["x0"]) for c in NEW]
    for s in starts[1:]:
        np.testing.assert_array_equal(starts[0], s)
