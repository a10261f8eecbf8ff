"""A user's own controller: the public contract, one harness with the built-ins, TOML import.

Known answers: a user's copy of a built-in law (the same arithmetic through the public
`Controller`) gives bitwise the built-in's metrics, with and without disturbances, so the
public contract and the built-ins are one harness.
"""

from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from conftest import PAPER_X0
from helpers import _relaxed

import dubins_jax as dj
from dubins_jax import rollout_batch
from dubins_jax.controllers import CONTROLLERS, loiter_clf
from dubins_jax.disturbances import Disturbance, disturbed_starts, sample_keys, study_keys

H = 300


X0 = (10.0, 1.0, np.pi - 0.2)


class Gains(NamedTuple):
    k: float = 1.5


def _heading_act(gains, obs, carry):
    x, y, th = obs.state
    c = obs.orbit.center
    desired = (
        jnp.arctan2(y - c[1], x - c[0])
        + jnp.pi / 2
        + jnp.arctan(gains.k * (jnp.hypot(x - c[0], y - c[1]) - obs.orbit.radius))
    )
    return -gains.k * dj.wrap_angle(th - desired), carry


heading_p = dj.Controller(act=_heading_act, gains=Gains(), uses_reference=False, name="heading_p")


def _clf_copy(gains, obs, carry):
    return loiter_clf(gains, obs.state, obs.orbit, obs.vehicle), carry


clf_copy = dj.Controller(act=_clf_copy, gains=dj.ClfGains(), name="clf_copy")


def _replay(gains, obs, carry):
    return dj.clip_rate(obs.ref_u, obs.vehicle), carry


replay = dj.Controller(act=_replay, uses_reference=True, name="replay")


def batch(dist=Disturbance(start_sigma=(1.0, 1.0, 0.2)), n=64):
    params = dj.as_params(dj.SimParams(disturbance=dist))
    keys = study_keys(0)
    idx = np.arange(n)
    x0s = disturbed_starts(keys.start, idx, jnp.asarray(X0, jnp.float32), params.disturbance)
    return params, x0s, sample_keys(keys.noise, idx)


def same(a, b):
    for name, x, y in zip(a._fields, a, b):
        np.testing.assert_array_equal(np.asarray(x), np.asarray(y), err_msg=name)


@pytest.mark.parametrize(
    "dist",
    [
        Disturbance(start_sigma=(1.0, 1.0, 0.2)),
        Disturbance(
            start_sigma=(1.0, 1.0, 0.2),
            control_sigma=0.1,
            measurement_sigma=(0.05, 0.05, 0.02),
            speed_sigma=0.05,
            actuator_delay=2,
            actuator_tau=0.2,
            gust_sigma=(0.05, 0.05),
        ),
    ],
    ids=["start-only", "every-disturbance"],
)
def test_a_user_copy_of_the_clf_is_bitwise_the_builtin(dist):
    params, x0s, keys = batch(dist)
    ref = dj.dummy_reference()
    built = dj.rollout_batch("clf", params, x0s, keys, ref, H).metrics
    mine = dj.rollout_batch(clf_copy, params, x0s, keys, ref, H).metrics
    same(built, mine)
    assert float(built.captured.mean()) > 0.3  # a real closed loop, not a trivial one


def test_a_user_open_loop_reads_the_plan_like_the_builtin():
    params, x0s, keys = batch()
    # the default planner: the solve that the rest of the test run compiles
    plan = dj.plan_jit(jnp.asarray(X0, jnp.float32), params.vehicle, params.orbit, params.dt, H + 50)
    ref = plan.reference()
    same(
        dj.rollout_batch("open_loop", params, x0s, keys, ref, H).metrics,
        dj.rollout_batch(replay, params, x0s, keys, ref, H).metrics,
    )
    with pytest.raises(ValueError, match="ref has"):  # a reference-using controller needs a plan
        dj.rollout_batch(replay, params, x0s, keys, dj.dummy_reference(), H)


def test_gains_travel_in_params_and_another_value_does_not_recompile():
    params, x0s, keys = batch()
    ref = dj.dummy_reference()
    weak = dj.rollout_batch(heading_p._replace(gains=Gains(0.3)), params, x0s, keys, ref, H).metrics
    size = dj.rollout_batch.jitted._cache_size()
    strong = dj.rollout_batch(heading_p._replace(gains=Gains(2.0)), params, x0s, keys, ref, H).metrics
    assert dj.rollout_batch.jitted._cache_size() == size
    assert float(strong.captured.mean()) == 1.0 > float(weak.captured.mean())
    # params.gains, when set, wins over the object's own gains (how a sweep sets them)
    p2 = params._replace(gains={"heading_p": Gains(jnp.float32(2.0))})
    same(dj.rollout_batch(heading_p._replace(gains=Gains(0.3)), p2, x0s, keys, ref, H).metrics, strong)


def test_a_carry_is_threaded_through_the_steps():
    # turn hard left for the first 20 steps, then fly straight: the heading gains 20·dt·u_max
    def act(gains, obs, carry):
        return jnp.where(carry < 20, 10.0, 0.0), carry + 1

    counter = dj.Controller(act=act, init=lambda: jnp.int32(0), name="counter")
    params = dj.as_params(dj.SimParams())
    x0 = jnp.asarray([[20.0, 0.0, 0.0]], jnp.float32)
    out = dj.rollout_batch(
        counter, params, x0, sample_keys(study_keys(0).noise, [0]), dj.dummy_reference(), 40, keep_trajectory=True
    )
    # the harness clips 10 rad/s to the true limit v/r = 0.5
    np.testing.assert_allclose(np.asarray(out.controls[0]), [0.5] * 20 + [0.0] * 20)
    np.testing.assert_allclose(float(out.states[0, -1, 2]), 20 * 0.05 * 0.5, rtol=1e-6)


def test_the_observation_has_the_contracts_fields():
    assert {"state", "t", "i", "vehicle", "orbit", "ref_state", "ref_u"} <= set(dj.Observation._fields)
    seen = {}

    def act(gains, obs, carry):
        seen["obs"] = obs
        return 0.0, carry

    params = dj.as_params(dj.SimParams())
    dj.rollout_batch(
        dj.Controller(act=act, name="spy"),
        params,
        jnp.zeros((1, 3)) + 5.0,
        sample_keys(study_keys(0).noise, [0]),
        dj.dummy_reference(),
        3,
    )
    obs = seen["obs"]
    assert obs.state.shape == (3,) and obs.ref_state.shape == (3,) and obs.ref is None
    assert isinstance(obs.vehicle, dj.Vehicle) and isinstance(obs.orbit, dj.Orbit)


def _wrong_shape(gains, obs, carry):
    return jnp.ones(3) * obs.state[2], carry


def _only_u(gains, obs, carry):
    return -obs.state[2]


def _raises(gains, obs, carry):
    raise ValueError("my law is not written yet")


def _new_carry(gains, obs, carry):
    return -obs.state[2], (carry, 1.0)


def _speed_missing(gains, obs, carry):
    return -obs.state[2], carry


@pytest.mark.parametrize(
    "act, commands_speed, words",
    [
        (_wrong_shape, False, "act returned u = float32[3]; expected a scalar yaw rate"),
        (_only_u, False, "act returned float32[]; expected (u, carry) with u a scalar yaw rate"),
        (_raises, False, "act raised ValueError: my law is not written yet; expected it to return (u, carry)"),
        (
            _new_carry,
            False,
            "act returned the carry ((), a Python float); expected one like the carry it was given, ()",
        ),
        (_speed_missing, True, "act returned u = float32[]; expected a pair (rate, speed) of scalars"),
    ],
    ids=["wrong_shape", "only_u", "raises", "new_carry", "speed_missing"],
)
def test_a_controller_that_breaks_the_contract_is_named_in_one_line(act, commands_speed, words):
    """Checked as `act` is first traced: a TypeError naming the controller, what it returned and
    what was expected, not JAX's error about the harness's internal carry."""
    bad = dj.Controller(act=act, name="mine", commands_speed=commands_speed)
    params = dj.as_params(dj.SimParams())
    with pytest.raises(TypeError) as err:
        dj.rollout_batch(
            bad, params, jnp.zeros((1, 3)) + 5.0, sample_keys(study_keys(0).noise, [0]), dj.dummy_reference(), 3
        )
    assert isinstance(err.value, dj.ControllerError)
    text = str(err.value)
    assert text.startswith("controller 'mine': ") and words in text and "\n" not in text, text


def test_the_contract_check_adds_nothing_to_the_program():
    """The check reads shapes and dtypes while tracing: the traced step is the same program."""
    from dubins_jax.controllers import checked_act

    obs = dj.Observation(
        state=jnp.ones(3), t=0.0, i=jnp.int32(0), vehicle=dj.Vehicle(), orbit=dj.Orbit(), ref_state=jnp.zeros(3),
        ref_u=0.0, dt=0.05,
    )  # fmt: skip
    gains = dj.ClfGains()
    plain = jax.make_jaxpr(lambda o: CONTROLLERS["clf"].act(gains, o, ()))(obs)
    checked = jax.make_jaxpr(lambda o: checked_act(CONTROLLERS["clf"], gains, o, ()))(obs)
    assert str(plain) == str(checked)


def _readme_block(tag):
    import re
    from pathlib import Path

    text = (Path(__file__).resolve().parents[1] / "README.md").read_text()
    return re.search(rf"<!-- {tag} -->\s*```\w+\n(.*?)```", text, re.S).group(1)


def test_an_unnamed_controller_that_no_config_imported_is_refused_next_to_a_configs_gains():
    def act(gains, obs, carry):
        return jnp.zeros(()), carry

    params = dj.as_params(dj.SimParams())._replace(gains={**dj.SimParams().gains, "carrot": Gains()})
    x0s = jnp.asarray([X0], jnp.float32)
    with pytest.raises(ValueError, match="has no name.*'carrot'.*name="):
        dj.rollout_batch(
            dj.Controller(act=act, gains=Gains()),
            params,
            x0s,
            sample_keys(study_keys(0).noise, [0]),
            dj.dummy_reference(),
            20,
        )
    # named, it runs with its own gains next to the other's
    out = dj.rollout_batch(
        dj.Controller(act=act, gains=Gains(), name="mine"),
        params,
        x0s,
        sample_keys(study_keys(0).noise, [0]),
        dj.dummy_reference(),
        20,
    )
    assert out.metrics.final_error.shape == (1,)


def test_builtins_are_controllers_of_the_public_contract():
    from dubins_jax.controllers import BUILTINS, resolve

    assert sorted(BUILTINS) == [
        "clf",
        "kanayama_v",
        "mclf",
        "mclf_paper",
        "open_loop",
        "pure_pursuit",
        "tvlqr",
        "vector_field",
    ]
    for name, ctrl in BUILTINS.items():
        assert isinstance(ctrl, dj.Controller) and ctrl.name == name and resolve(name) is ctrl
    with pytest.raises(TypeError):
        BUILTINS["mine"] = BUILTINS["clf"]  # read-only
    assert resolve(heading_p) is heading_p
    with pytest.raises(ValueError, match="must be one of"):
        resolve("nope")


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


def test_the_observations_vehicle_fields_are_documented_where_a_controllers_author_looks():
    """`obs.vehicle`'s fields (and the orbit's) are named in the Observation docstring and in
    the own-controller guide, and they are what a Vehicle has."""
    from pathlib import Path

    guide = (Path(__file__).resolve().parents[1] / "docs" / "guides" / "own-controller.md").read_text()
    for field in ("speed", "turn_radius", "u_max", "v_min", "v_max"):
        assert hasattr(dj.Vehicle(), field)
        assert f"vehicle.{field}" in dj.Observation.__doc__, field
        assert f"obs.vehicle.{field}" in guide, field
    for field in ("center", "radius"):
        assert f"orbit.{field}" in dj.Observation.__doc__ and f"obs.orbit.{field}" in guide, field


def test_a_module_controller_named_otherwise_than_its_attribute_is_refused_not_run_with_other_gains(
    tmp_path, monkeypatch
):
    """`Controller(..., name="hp")` imported by a config as 'module:heading_p' is `heading_p` in
    the study, with the TOML's [gains.heading_p]; the same object passed from Python would go by
    "hp" and run with its defaults in silence, so it is refused, saying what to pass."""
    import importlib
    import sys

    module = _readme_block("user-controller-module").replace(
        "uses_reference=False)", 'uses_reference=False, name="hp")'
    )
    assert 'name="hp"' in module
    (tmp_path / "named_readme_controllers.py").write_text(module)
    toml = _readme_block("user-controller-toml").replace("samples = 1000", "samples = 8\nhorizon = 5.0")
    (tmp_path / "heading.toml").write_text(toml.replace("my_controllers:", "named_readme_controllers:"))
    monkeypatch.syspath_prepend(str(tmp_path))
    try:
        s = dj.load_study(tmp_path / "heading.toml")
        mod = importlib.import_module("named_readme_controllers")
        args = (s.params, s.starts, s.keys, s.reference, s.n_steps)
        with pytest.raises(ValueError, match=r"imported by a config as 'heading_p'.*controllers\['heading_p'\]"):
            dj.rollout_batch(mod.heading_p, *args)
        # what the message says to pass runs, and so does a copy given a name of its own (its defaults)
        assert dj.rollout_batch(s.controllers["heading_p"], *args).metrics.captured.shape == (8,)
        assert dj.rollout_batch(mod.heading_p._replace(name="other"), *args).metrics.captured.shape == (8,)
    finally:
        sys.modules.pop("named_readme_controllers", None)
