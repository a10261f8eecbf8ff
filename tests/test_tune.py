"""`dubins-jax tune`: the box never proposes an invalid value, smooth objectives tend to
their exact partners (reach time and cost as τ → 0, CVaR), gradients match central differences
in float64 (at the CLF's blend boundaries and through the tracker's switch), and the command's
edge."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from dubins_jax import Orbit, from_shifted_frame
from dubins_jax.closed_loop import dummy_reference
from dubins_jax.config import ConfigError, from_dict
from dubins_jax.disturbances import sample_keys
from dubins_jax.reference import Reference
from dubins_jax.tune import Settings, make_problem, make_space, parse_keys
from dubins_jax.tune.objectives import cvar, smooth_cvar, smooth_loss, soft_cost_to_reach, soft_reach_time
from dubins_jax.tune.search import batch_rollout, draw_batch, with_values

SHORT = {"horizon": 12.0}  # 240 steps: long enough for the CLF's blend, short to compile


OBJECTIVES = (
    Settings("capture"),
    Settings("cost"),
    Settings("cvar", alpha=0.25),
    Settings("cvar", alpha=0.25, cvar_of="t_reach"),
)


def test_box_never_proposes_an_invalid_value():
    cfg = from_dict({"controllers": ["clf"]})
    space = make_space(cfg, ("clf.a", "clf.eps"))
    for z in (-1e9, -40.0, -15.0, 0.0, 15.0, 40.0, 1e9):
        values = np.asarray(space.to_values(jnp.full((2,), z, jnp.float32)), np.float64)
        assert np.all(values >= np.asarray(space.lo)) and np.all(values <= np.asarray(space.hi))
        from_dict({"clf": {"a": float(values[0]), "eps": float(values[1])}}, base=cfg)  # validates
    assert np.allclose(space.to_values(jnp.asarray(space.to_z(space.default))), space.default, atol=1e-6)
    # the box of a: the whole valid range [-u_max, min(u_max, v/R)), less its open end
    assert space.lo[0] == -0.5 and 0.49 < space.hi[0] < 0.5


@pytest.mark.parametrize(
    "text, fragment",
    [
        ("tracker.lookahead", "integer"),
        ("tracker.k_y", "clf does not read tracker.k_y"),
        ("clf.a,clf.a", "more than once"),
        ("clf.nope", "not a tunable key"),
        ("", "expected KEY"),
    ],
)
def test_bad_params_are_one_line(text, fragment):
    with pytest.raises(ConfigError) as err:
        parse_keys(text, "clf")
    assert fragment in str(err.value) and "\n" not in str(err.value)


def test_exact_cvar_is_the_mean_of_the_tail_and_the_smooth_one_tends_to_it():
    x = np.random.default_rng(0).exponential(size=400)
    tail = np.sort(x)[-40:].mean()
    assert cvar(x, 0.1) == pytest.approx(tail)
    assert float(smooth_cvar(jnp.asarray(x), 0.1, 1e-4)) == pytest.approx(tail, rel=1e-3)


def _clf_problem(dtype, settings=Settings()):
    cfg = from_dict({"controllers": ["clf"], **SHORT})
    space = make_space(cfg, ("clf.a", "clf.eps"))
    return make_problem(cfg, "clf", space, settings, 0, dummy_reference(dtype=dtype), dtype), cfg


def _boundary_starts(eps):
    """Starts (x̄ = −ε, 0, inside the blend, far out) at several ȳ: k̄'s pieces meet at s_0."""
    orbit = Orbit((0.0, 0.0), 2.0)
    rows = [
        from_shifted_frame(xb, yb, th, orbit)
        for xb in (-eps, 0.0, -0.5 * eps, -3.0)
        for yb, th in ((4.0, 0.3), (-3.0, 2.0), (6.0, -1.0))
    ]
    return jnp.stack(rows)


def _objectives(problem, values, x0s, keys, objectives=OBJECTIVES, with_metrics=False):
    params = with_values(problem.params, problem.space, values)
    out = batch_rollout(problem, params, x0s, keys)
    f = jnp.stack([smooth_loss(s, out.states, out.controls, params, problem.n_steps) for s in objectives])
    if not with_metrics:
        return f
    # the soft reach time and cost at a tiny temperature, beside the metrics they tend to
    p = params
    soft = (
        soft_reach_time(out.states, p.orbit, p.delta, p.dt, 1e-4),
        soft_cost_to_reach(out.states, out.controls, p.orbit, p.delta, p.dt, 1e-4),
    )
    return f, soft, out.metrics


def _check_against_central_differences(problem, points, x0s, keys, h=1e-5, objectives=OBJECTIVES):
    """∂/∂z of the smooth `objectives`, by reverse mode and by central differences, at each z0
    of `points` (one compilation of each for all of them)."""
    f_all = jax.jit(
        lambda z, x0s, keys: _objectives(problem, problem.space.to_values(z), x0s, keys, objectives, with_metrics=True)
    )
    f = lambda z, x0s, keys: f_all(z, x0s, keys)[0]
    jac_fn = jax.jit(
        jax.jacrev(lambda z, x0s, keys: _objectives(problem, problem.space.to_values(z), x0s, keys, objectives))
    )
    jacs = []
    for z0, (x, k) in zip(points, zip(x0s, keys)):
        z0 = np.asarray(z0)  # the perturbed points made on the host: no eager program for each
        jac = np.asarray(jac_fn(z0, x, k))
        assert np.all(np.isfinite(jac))
        scale = 1e-6 * (1 + float(np.max(np.abs(f(z0, x, k)))))
        for j in range(z0.shape[0]):
            e = np.zeros_like(z0)
            e[j] = h
            fd = (np.asarray(f(z0 + e, x, k)) - np.asarray(f(z0 - e, x, k))) / (2 * h)
            np.testing.assert_allclose(jac[:, j], fd, rtol=1e-2, atol=scale)
        jacs.append((jac, f_all(z0, x, k)))
    return jacs


def test_clf_gradients_match_central_differences_at_the_blend_boundaries(x64):
    problem, cfg = _clf_problem(jnp.float64)
    gains = ((0.0, 1.0), (-0.2, 2.0))
    x0s = [_boundary_starts(eps) for _, eps in gains]
    keys = [sample_keys(problem.keys.noise, np.arange(x.shape[0])) for x in x0s]
    points = [jnp.asarray(problem.space.to_z(g), jnp.float64) for g in gains]
    reached = []
    for jac, (_, (soft_t, soft_c), m) in _check_against_central_differences(problem, points, x0s, keys):
        assert np.any(np.abs(jac) > 1e-6)  # the objectives do depend on a and ε here
        # as τ → 0 the smooth reach time and cost are the metrics' (T for a sample never reached)
        t = np.where(np.asarray(m.reached), np.asarray(m.t_reach), cfg.horizon)
        np.testing.assert_allclose(soft_t, t, atol=cfg.dt * 1.01)
        np.testing.assert_allclose(soft_c, m.control_cost, atol=0.05 * cfg.dt + 1e-4)
        reached += list(np.asarray(m.reached))
    assert 0 < np.mean(reached) < 1  # both kinds of sample are checked


@pytest.mark.slow  # 20 CPU s, most of it compiling the tracker's reverse pass
def test_tracker_gradients_match_central_differences_through_its_switch(x64):
    cfg = from_dict({"controllers": ["mclf"], **SHORT})
    # A reference without the planner: the CLF's own closed loop from the nominal start (a
    # feasible path that joins C), long enough for the lookahead and the search window.
    clf, _ = _clf_problem(jnp.float64)
    m = cfg.n_steps + cfg.tracker.lookahead + 2 * cfg.tracker.window + 2
    long = clf._replace(n_steps=m)
    path = batch_rollout(long, clf.params, clf.x_nom[None], sample_keys(clf.keys.noise, np.arange(1)))
    ref = Reference(path.states[0, :m], path.controls[0])
    space = make_space(cfg, ("tracker.k_y", "tracker.k_theta"))
    problem = make_problem(cfg, "mclf", space, Settings(), 0, ref, jnp.float64)
    x0s, keys = draw_batch(problem, 0, 12)
    # the nominal start is on the reference and switches to "close" at once; the disturbed
    # ones switch later, on the way
    x0s = x0s.at[0].set(problem.x_nom)
    _check_against_central_differences(
        problem, [jnp.asarray(space.to_z(space.default), jnp.float64)], [x0s], [keys], objectives=(Settings("cost"),)
    )


def test_closeness_has_no_pathwise_derivative_and_gets_a_central_difference():
    cfg = from_dict({"controllers": ["mclf"]})
    space = make_space(cfg, ("tracker.k_y", "tracker.closeness"))
    assert space.pathwise == (True, False)
    from dubins_jax.tune.search import rollouts_per_step

    assert rollouts_per_step(space, 100) == 300


@pytest.mark.slow  # its three stages compile a gradient and a line search for each batch size: ~20 s
def test_bfgs_counts_every_rollout_stays_in_the_box_and_descends_its_fixed_batch():
    from dubins_jax.tune.search import gradient_search, largest_batch, rollouts_per_step

    problem, _ = _clf_problem(jnp.float32, Settings("cost"))
    space, batch, budget = problem.space, 16, 60 * 16
    h = gradient_search(problem, budget, batch, method="bfgs")
    # every row: its gradient (B per pathwise gradient) plus whole line-search trials of its batch
    spent = np.diff(np.concatenate([[0], h.rollouts])) - [rollouts_per_step(space, b) for b in h.batch]
    assert np.all(spent >= 0) and np.all(spent % h.batch == 0)
    assert h.rollouts[-1] <= budget
    # batches B, 2B, 4B, each a stage of its own
    assert set(h.batch) <= {batch, 2 * batch, largest_batch("bfgs", batch)} and np.all(np.diff(h.batch) >= 0)
    assert len(set(h.batch)) > 1
    assert h.z.shape == (len(h.smooth) + 1, 2)
    assert np.all(h.values >= np.asarray(space.lo)) and np.all(h.values <= np.asarray(space.hi))
    # on one batch the line search only accepts a decrease, and it makes progress
    first = h.smooth[h.batch == batch]
    assert len(first) >= 3 and np.all(np.diff(first) <= 0) and first[-1] < first[0] - 1e-3
    # the tuned gains (the last point accepted) are better than the start on the first batch
    from dubins_jax.tune.search import batch_objectives

    x0s, keys = draw_batch(problem, 0, batch)
    start, tuned = (
        float(batch_objectives(problem, jnp.asarray(v, jnp.float32), x0s, keys)[0]) for v in (h.values[0], h.values[-1])
    )
    assert tuned < start


def test_a_user_controllers_gains_are_keys_gains_name_field(tmp_path):
    from dubins_jax.config import load_toml
    from dubins_jax.study import sim_params
    from dubins_jax.tune.space import config_override

    (tmp_path / "tune_uc_module.py").write_text(
        "from typing import NamedTuple\nimport dubins_jax as dj\n"
        "class G(NamedTuple):\n    k: float = -1.5\n    off: float = 0.0\n"
        "law = dj.Controller(act=lambda g, obs, c: (g.k * obs.state[2], c), gains=G())\n"
    )
    (tmp_path / "c.toml").write_text('controllers = ["tune_uc_module:law"]\n')
    cfg = load_toml(tmp_path / "c.toml")
    keys = parse_keys("gains.law.k", "tune_uc_module:law", cfg)
    space = make_space(cfg, keys)
    assert space.kinds == ("negative",) and np.allclose((space.lo[0], space.hi[0]), (-15.0, -0.15))
    for z in (-50.0, 0.0, 50.0):
        v = float(space.to_values(jnp.asarray([z]))[0])
        assert -15.0 - 1e-4 <= v <= -0.15 + 1e-5
    params = with_values(sim_params(cfg), space, jnp.asarray([-3.0]))
    assert float(params.gains["law"].k) == -3.0
    assert config_override(space, [-3.0]) == {"gains": {"law": {"k": -3.0}}}
    with pytest.raises(ConfigError, match="its value is 0"):
        make_space(cfg, parse_keys("gains.law.off", "tune_uc_module:law", cfg))
    with pytest.raises(ConfigError, match="tunes gains.law.k, gains.law.off"):
        parse_keys("clf.a", "tune_uc_module:law", cfg)


def test_paired_difference_cancels_what_the_draws_share():
    from dubins_jax.tune.objectives import paired_difference

    rng = np.random.default_rng(1)
    n = 500
    base = {
        "captured": rng.random(n) < 0.9,
        "finite": np.ones(n, bool),
        "reached": np.ones(n, bool),
        "t_reach": rng.exponential(10.0, n),
        "control_cost": rng.exponential(1.0, n),
        "final_error": rng.exponential(0.1, n),
    }
    shifted = {**base, "t_reach": base["t_reach"] + 0.5}
    d = paired_difference(Settings("cost"), shifted, base, 60.0)
    assert d.value == pytest.approx(0.5) and d.lo == pytest.approx(0.5) and d.hi == pytest.approx(0.5)
    same = paired_difference(Settings("capture"), base, base, 60.0)
    assert (same.value, same.lo, same.hi) == (0.0, 0.0, 0.0)
