"""Rollouts and metrics: known answers, vmap = loop, seeds, chunk invariance."""

import dataclasses
import os

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from conftest import PAPER_X0

import dubins_jax as dj
import dubins_jax.planning
import dubins_jax.results
import dubins_jax.study
from dubins_jax import (
    Disturbance,
    Reference,
    SimParams,
    Vehicle,
    as_params,
    dummy_reference,
    rollout_batch,
    rollout_jit,
    sample_keys,
    study_keys,
)
from dubins_jax.closed_loop import padded_rows
from dubins_jax.config import Config
from dubins_jax.devices import rollout_settings
from dubins_jax.study import run_samples

# The disturbance, horizon and batch size of test_vmap_equals_python_loop's programs, which the
# tests below reuse (a new shape or a new static switch is a new compilation, most of this
# file's time).
NOISE = Disturbance(control_sigma=0.02, process_sigma=(0.01, 0.01, 0.0))


STEPS = 400


@pytest.mark.parametrize("controller", ["clf", "open_loop", "mclf", "mclf_paper"])
def test_vmap_equals_python_loop(controller, paper_plan):
    params = as_params(SimParams(disturbance=NOISE))
    keys = study_keys(3)
    x0s = jnp.asarray(PAPER_X0, jnp.float32) + 0.5 * jax.random.normal(keys.start, (5, 3))
    nkeys = sample_keys(keys.noise, np.arange(5))
    ref = paper_plan.reference()
    batch = rollout_batch(controller, params, x0s, nkeys, ref, 400, noisy=True)
    for i in range(5):
        one = rollout_jit(controller, params, x0s[i], nkeys[i], ref, 400, noisy=True)
        for name in one.metrics._fields:
            np.testing.assert_allclose(
                np.asarray(getattr(batch.metrics, name))[i],
                np.asarray(getattr(one.metrics, name)),
                rtol=1e-5,
                atol=1e-6,
                err_msg=f"{controller}.{name}[{i}]",
            )


def test_noise_depends_on_keys_only(paper_plan):
    params = as_params(SimParams(disturbance=NOISE))
    x0 = jnp.tile(jnp.asarray(PAPER_X0, jnp.float32), (5, 1))
    k = sample_keys(jax.random.PRNGKey(1), [0, 0, 1, 2, 3])
    out = rollout_batch("mclf", params, x0, k, paper_plan.reference(), STEPS, noisy=True)
    fe = np.asarray(out.metrics.control_cost)
    assert fe[0] == fe[1] and fe[0] != fe[2]


def _small_cfg(**kw):
    # 20 s and NOISE, as test_vmap_equals_python_loop's 400 steps, so that chunks of 5 are its
    # programs; the chunking does not depend on the controller: one without and one with a plan
    base = Config(samples=13, horizon=20.0, controllers=("clf", "mclf"))
    return dataclasses.replace(base, **kw)


def test_same_seed_same_results_and_chunk_invariance(paper_plan):
    cfg = _small_cfg(
        disturbance=dataclasses.replace(
            Config().disturbance, control_sigma=NOISE.control_sigma, process_sigma=NOISE.process_sigma
        )
    )
    ref = paper_plan.reference()
    a = run_samples(cfg, ref, study_keys(7), chunk=13)
    b = run_samples(cfg, ref, study_keys(7), chunk=5)  # 5 + 5 + 3, the last chunk padded
    c = run_samples(cfg, ref, study_keys(8), chunk=13)
    for name in cfg.controllers:
        np.testing.assert_array_equal(a[name].x0, b[name].x0)
        for m in a[name].metrics:
            np.testing.assert_array_equal(a[name].metrics[m], b[name].metrics[m], err_msg=f"{name}.{m}")
    assert not np.array_equal(a["clf"].x0, c["clf"].x0)
    # every controller saw the same starts
    np.testing.assert_array_equal(a["clf"].x0, a["mclf"].x0)


def test_a_call_with_other_numbers_of_the_same_shapes_does_not_recompile(paper_plan):
    ref = paper_plan.reference()
    x0s = jnp.tile(jnp.asarray(PAPER_X0, jnp.float32), (5, 1))
    keys = sample_keys(jax.random.PRNGKey(0), np.arange(5))
    p1 = as_params(SimParams(disturbance=NOISE))
    rollout_batch("mclf", p1, x0s, keys, ref, STEPS, noisy=True)
    size = rollout_batch._cache_size()
    p2 = as_params(
        SimParams(
            vehicle=Vehicle(1.0, 1.0),
            gains={**p1.gains, "mclf": p1.gains["mclf"]._replace(lookahead=2)},
            disturbance=Disturbance(control_sigma=0.1, process_sigma=(0.02, 0.0, 0.01)),
        )
    )
    rollout_batch("mclf", p2, x0s, keys, ref, STEPS, noisy=True)
    assert rollout_batch._cache_size() == size
    # defaults spelled out, positionally or by name, are the same call
    from dubins_jax.closed_loop import DEFAULT_TILE, DEFAULT_UNROLL, DEFAULT_WINDOW

    rollout_batch("mclf", p2, x0s, keys, ref, STEPS, window=DEFAULT_WINDOW, noisy=True, keep_trajectory=False)
    rollout_batch(
        "mclf",
        p2,
        x0s,
        keys,
        ref,
        n_steps=STEPS,
        window=DEFAULT_WINDOW,
        noisy=True,
        noise_kind="gaussian",
        unroll=DEFAULT_UNROLL,
        tile=DEFAULT_TILE,
        z=None,
    )
    assert rollout_batch._cache_size() == size


def test_small_batches_share_one_program_and_the_padding_changes_nothing(paper_plan):
    from dubins_jax.closed_loop import SMALL_BATCH, noise_flag, padded_rows

    assert padded_rows(3, STEPS) == padded_rows(5, STEPS) == SMALL_BATCH
    assert padded_rows(SMALL_BATCH + 1, STEPS) == SMALL_BATCH + 1 and padded_rows(5, 10**6) == 5
    assert padded_rows(5, STEPS, keep_trajectory=True) == 5
    ref = paper_plan.reference()
    params = as_params(SimParams(disturbance=NOISE))
    x0s = jnp.tile(jnp.asarray(PAPER_X0, jnp.float32), (5, 1))
    keys = sample_keys(jax.random.PRNGKey(4), np.arange(5))
    five = rollout_batch("clf", params, x0s, keys, ref, STEPS, noisy=True)
    size = rollout_batch._cache_size()
    three = rollout_batch("clf", params, x0s[:3], keys[:3], ref, STEPS, noisy=True)
    assert rollout_batch._cache_size() == size  # 3 and 5 rows: one program of SMALL_BATCH rows
    # the 5 rows as they are, in a program of their own, without the padding
    alone = rollout_batch.jitted("clf", params, x0s, keys, ref, STEPS, noisy=noise_flag(params.disturbance, True))
    for m in five.metrics._fields:
        a = np.asarray(getattr(five.metrics, m))
        assert a.shape == (5,)
        np.testing.assert_array_equal(a, np.asarray(getattr(alone.metrics, m)), err_msg=m)
        np.testing.assert_array_equal(a[:3], np.asarray(getattr(three.metrics, m)), err_msg=m)
    assert len(set(np.asarray(five.metrics.control_cost).tolist())) == 5  # five different noises


def test_metrics_only_mode_returns_no_trajectory(paper_plan):
    x0s = jnp.tile(jnp.asarray(PAPER_X0, jnp.float32), (2, 1))
    keys = sample_keys(jax.random.PRNGKey(0), np.arange(2))
    # test_vmap_equals_python_loop's program (no compilation of its own)
    out = rollout_batch(
        "clf", as_params(SimParams(disturbance=NOISE)), x0s, keys, paper_plan.reference(), STEPS, noisy=True
    )
    assert out.states is None and out.controls is None
    # params built inside the trace are traced: noisy cannot follow them, so it is given
    jaxpr = jax.make_jaxpr(
        lambda x: rollout_batch("clf", as_params(SimParams()), x, keys, paper_plan.reference(), 50, noisy=False).metrics
    )(x0s)
    shapes = [v.aval.shape for eqn in jaxpr.eqns for v in eqn.outvars]
    assert not any(len(s) >= 2 and 50 in s for s in shapes)


@pytest.mark.parametrize("controller", ["clf", "mclf"])
def test_tiles_devices_and_search_skipping_change_nothing(controller, paper_plan):
    # 5 starts (not a multiple of tiles 2 and 3), some far from the plan so that some tiles stop
    # searching for the nearest point early and others never do: tile size is a speed knob only.
    # (The default tile and the single rollouts are test_vmap_equals_python_loop's programs.)
    keys = study_keys(5)
    x0s = jnp.asarray(PAPER_X0, jnp.float32) + jnp.array([3.0, 3.0, 1.0]) * jax.random.normal(keys.start, (5, 3))
    nkeys = sample_keys(keys.noise, np.arange(5))
    params, ref = as_params(SimParams(disturbance=NOISE)), paper_plan.reference()
    # None: the device's tile (one tile here); and a GPU's settings, run on this CPU
    tiles = (2, 3, None, rollout_settings("gpu").tile)
    outs = [rollout_batch(controller, params, x0s, nkeys, ref, STEPS, noisy=True, tile=t).metrics for t in tiles]
    for other in outs[1:]:
        for name in other._fields:
            np.testing.assert_array_equal(
                np.asarray(getattr(outs[0], name)), np.asarray(getattr(other, name)), err_msg=name
            )
    for i in (0, 2, 4):
        one = rollout_jit(controller, params, x0s[i], nkeys[i], ref, STEPS, noisy=True).metrics
        np.testing.assert_allclose(float(one.final_error), float(outs[0].final_error[i]), rtol=1e-5, atol=1e-6)


def test_metrics_only_rollout_allocates_no_samples_by_steps_array(paper_plan):
    s, n = 4096, 1000
    x0s = jnp.tile(jnp.asarray(PAPER_X0, jnp.float32), (s, 1))
    keys = sample_keys(jax.random.PRNGKey(0), np.arange(s))
    ref = paper_plan.reference()  # held at its last point to 2n + 2 points (rollout_batch checks the length)
    pad = 2 * n + 2 - ref.states.shape[0]
    ref = Reference(jnp.pad(ref.states, ((0, pad), (0, 0)), mode="edge"), jnp.pad(ref.controls, (0, pad), mode="edge"))
    params = as_params(SimParams())
    for controller in ("clf", "mclf"):
        temp = [
            rollout_batch.lower(controller, params, x0s, keys, ref, steps)
            .compile()
            .memory_analysis()
            .temp_size_in_bytes
            for steps in (n, 2 * n)
        ]
        # scratch grows with the horizon only by the (N,) time index, not by S·N, and is far
        # below one (S, N) float32 array
        assert temp[1] - temp[0] <= 16 * n and temp[0] < s * n * 4 / 8, (controller, temp)


def test_a_non_finite_state_is_reported_not_raised(paper_plan):
    # test_vmap_equals_python_loop's program (no compilation of its own)
    params = as_params(SimParams(disturbance=NOISE))
    x0s = jnp.array([[5.0, 1.0, 0.0], [jnp.nan, 1.0, 0.0], [5.0, jnp.inf, 0.0]], jnp.float32)
    keys = sample_keys(jax.random.PRNGKey(0), np.arange(3))
    m = rollout_batch("clf", params, x0s, keys, paper_plan.reference(), STEPS, noisy=True).metrics
    assert np.asarray(m.finite).tolist() == [True, False, False]


S, H = 16, 100


@pytest.fixture(scope="module")
def batch():
    x0 = jnp.array([10.0, 1.0, jnp.pi - 0.2]) + 0.3 * jax.random.normal(jax.random.PRNGKey(0), (S, 3))
    return x0, dj.sample_keys(jax.random.PRNGKey(1), jnp.arange(S))


def test_per_step_noise_in_the_parameters_is_used_when_noisy_is_left_out(batch):
    x0, keys = batch
    noisy_params = dj.as_params(dj.SimParams(disturbance=Disturbance(control_sigma=0.3)))
    ref = dj.dummy_reference()
    out = dj.rollout_batch("clf", noisy_params, x0, keys, ref, H)
    explicit = dj.rollout_batch("clf", noisy_params, x0, keys, ref, H, noisy=True)
    np.testing.assert_array_equal(out.metrics.final_error, explicit.metrics.final_error)
    quiet = dj.rollout_batch("clf", dj.as_params(dj.SimParams()), x0, keys, ref, H)
    assert not np.array_equal(out.metrics.final_error, quiet.metrics.final_error)
    with pytest.raises(ValueError, match="noisy = False, but params.disturbance has per-step noise"):
        dj.rollout_batch("clf", noisy_params, x0, keys, ref, H, noisy=False)
    with pytest.raises(ValueError, match="control_sigma"):
        dj.rollout_jit("clf", noisy_params, x0[0], keys[0], ref, H, noisy=False)


def test_a_small_batch_with_a_bad_shape_is_reported_as_the_caller_gave_it():
    # a small batch runs padded to `padded_rows`: the error quotes the caller's 5 rows, not those
    keys = dj.sample_keys(jax.random.PRNGKey(1), jnp.arange(5))
    params = dj.as_params(dj.SimParams())
    for x0s, shape in ((jnp.zeros((5, 2)), "(5, 2)"), (np.zeros((5, 4)), "(5, 4)")):
        with pytest.raises(ValueError, match=r"x0s has shape \(5, [24]\): expected \(S, 3\)") as err:
            dj.rollout_batch("clf", params, x0s, keys, dj.dummy_reference(), H)
        assert shape in str(err.value) and str(padded_rows(5, H, False)) not in str(err.value)


def test_under_an_outer_jit_noisy_must_be_given(batch):
    x0, keys = batch
    params = dj.as_params(dj.SimParams(disturbance=Disturbance(control_sigma=0.3)))
    run = lambda p, noisy=None: (
        dj.rollout_batch("clf", p, x0, keys, dj.dummy_reference(), H, noisy=noisy).metrics.final_error
    )
    with pytest.raises(ValueError, match="cannot follow traced disturbance parameters"):
        jax.jit(run)(params)
    inside = jax.jit(lambda p: run(p, True))(params)
    np.testing.assert_allclose(inside, run(params), rtol=1e-6, atol=1e-6)
    # parameters closed over are concrete, so they are followed under an outer jit too
    closed = jax.jit(lambda k: dj.rollout_batch("clf", params, x0, k, dj.dummy_reference(), H).metrics.final_error)
    np.testing.assert_allclose(closed(keys), inside, rtol=1e-6, atol=1e-6)


def test_gradients_through_the_gains_need_allow_int_for_the_lookahead():
    """As the README says: the trackers' lookahead is the one integer gain of SimParams."""
    params = dj.as_params(dj.SimParams())
    ints = [
        jax.tree_util.keystr(p) for p, leaf in jax.tree_util.tree_leaves_with_path(params) if leaf.dtype.kind == "i"
    ]
    assert ints == [".gains['mclf'].lookahead", ".gains['mclf_paper'].lookahead"]
    x0 = jnp.array([10.5, 1.5, jnp.pi - 0.1])
    # any function of the whole pytree, e.g. a few exact steps at a rate set by the gains
    loss = lambda p: jnp.sum(dj.step(dj.step(x0, p.gains["clf"].a + 0.3, p.vehicle, p.dt), 0.2, p.vehicle, p.dt) ** 2)
    with pytest.raises(TypeError, match="int"):
        jax.grad(loss)(params)
    g = jax.jit(jax.grad(loss, allow_int=True))(params)  # jitted: one program, not one per primitive
    assert g.gains["mclf"].lookahead.dtype == jax.dtypes.float0
    assert np.isfinite(float(g.vehicle.speed)) and float(g.vehicle.speed) != 0.0
    # or differentiate a float leaf (or sub-pytree) only, the lookahead left out
    speed = jax.jit(jax.grad(lambda v: loss(params._replace(vehicle=params.vehicle._replace(speed=v)))))(
        params.vehicle.speed
    )
    np.testing.assert_allclose(float(speed), float(g.vehicle.speed), rtol=1e-6)


def _batch(s=4, width=3, dtype=jnp.float32):
    x0s = jnp.tile(jnp.asarray([10.0, 1.0, 2.9], dtype)[:width], (s, 1))
    return x0s, sample_keys(jax.random.PRNGKey(0), np.arange(s))


@pytest.mark.parametrize(
    "case",
    [
        "no_samples",
        "starts_S_by_2",
        "short_reference",
        "negative_steps",
        "float_steps",
        "keys_mismatch",
        "unknown_controller",
    ],
)
def test_rollout_batch_checks_its_arguments(case):
    params = as_params(SimParams())
    x0s, keys = _batch()
    args = dict(controller="mclf", x0s=x0s, keys=keys, ref=dummy_reference(200), n_steps=100)
    match = {
        "no_samples": "0 samples",
        "starts_S_by_2": r"\(S, 3\)",
        "short_reference": "n_steps \\+ 2",
        "negative_steps": "n_steps = -1",
        "float_steps": "n_steps",
        "keys_mismatch": "keys",
        "unknown_controller": "controller",
    }[case]
    if case == "no_samples":
        args.update(x0s=x0s[:0], keys=keys[:0])
    elif case == "starts_S_by_2":
        args.update(x0s=x0s[:, :2])
    elif case == "short_reference":
        args.update(ref=dummy_reference(50))
    elif case == "negative_steps":
        args.update(n_steps=-1)
    elif case == "float_steps":
        args.update(n_steps=10.0)
    elif case == "keys_mismatch":
        args.update(keys=keys[:2])
    else:
        args.update(controller="magic")
    err = TypeError if case == "float_steps" else ValueError
    with pytest.raises(err, match=match):
        rollout_batch(args["controller"], params, args["x0s"], args["keys"], args["ref"], args["n_steps"])


def test_rollout_batch_names_a_dtype_mismatch(x64):
    x0s, keys = _batch(dtype=jnp.float64)
    with pytest.raises(TypeError, match="float32 but x0s has dtype float64"):
        rollout_batch("clf", as_params(SimParams(), jnp.float32), x0s, keys, dummy_reference(), 10)


def test_each_platform_has_its_settings_and_the_top_level_programs_carry_the_options(paper_plan):
    from dubins_jax.closed_loop import COMPILER_OPTIONS
    from dubins_jax.devices import SETTINGS, platform

    assert platform() == "cpu" and rollout_settings() == SETTINGS["cpu"]
    assert rollout_settings("rocm_or_new") == SETTINGS["gpu"]  # an unknown platform: a GPU's
    assert SETTINGS["gpu"].tile >= SETTINGS["cpu"].tile and SETTINGS["gpu"].chunk >= SETTINGS["cpu"].chunk
    assert dict(COMPILER_OPTIONS) == {"xla_cpu_prefer_vector_width": 512}
    # under an outer jit the rollout is traced without them (a nested jit may not carry options):
    # test_vmap_equals_python_loop's program, traced, not compiled
    x0s = jnp.tile(jnp.asarray(PAPER_X0, jnp.float32), (2, 1))
    keys = sample_keys(jax.random.PRNGKey(0), np.arange(2))
    params = as_params(SimParams())
    jax.make_jaxpr(lambda x: rollout_batch("clf", params, x, keys, dummy_reference(), 50, noisy=False).metrics)(x0s)


def test_a_program_with_atan_is_compiled_without_the_compiler_options(monkeypatch):
    # XLA's CPU miscompiles atan for 512-bit vectors (closed_loop._ATAN), under its full
    # optimisation only (not the tests' cheap pipeline: test_the_vector_field_in_float64_...):
    # a program with atan in it is then compiled without the options.
    from dubins_jax import Controller
    from dubins_jax.closed_loop import _ATAN, _primitives

    cl = dj.closed_loop
    monkeypatch.setattr(cl, "_atan_ok", lambda: False)
    monkeypatch.setattr(cl, "_OPTIONS_OK", {})
    law = Controller(act=lambda g, obs, c: (jnp.arctan(obs.state[0]), c), name="atan_law")
    x0s = jnp.tile(jnp.asarray(PAPER_X0, jnp.float32), (2, 1))
    keys = sample_keys(jax.random.PRNGKey(0), np.arange(2))
    sig = cl.inspect.signature(cl.rollout_batch.__wrapped__)
    for ctrl, has_atan in ((law, True), ("clf", False)):
        bound = sig.bind(ctrl, as_params(SimParams()), x0s, keys, dummy_reference(), 20, noisy=False)
        bound.apply_defaults()
        ctrl_, params = cl.with_gains(ctrl, bound.arguments["params"])
        bound.arguments["controller"] = ctrl if isinstance(ctrl, str) else cl._static(ctrl_)
        bound.arguments["params"] = params
        bound.arguments["noisy"] = cl.noise_flag(params.disturbance, False)
        assert cl._options_ok(cl.rollout_batch.__wrapped__, bound, cl._STATIC + ("tile",)) is not has_atan
    jaxpr = jax.make_jaxpr(lambda x: jax.lax.scan(lambda c, _: (jnp.arctan2(c, 1.0), None), x, None, 3)[0])(1.0)
    assert _primitives(jaxpr.jaxpr) & _ATAN


@pytest.mark.slow
def test_the_vector_field_in_float64_is_right_under_xlas_full_optimisation():
    # the vector field's float64 arctan is XLA's: compiled with the options, 74% of these starts
    # were not captured (in a process of its own, with XLA's default pipeline and emitters)
    import subprocess
    import sys
    import textwrap

    code = textwrap.dedent(
        """
        import jax, jax.numpy as jnp, numpy as np
        from dubins_jax.bench.rollouts import _cast, workload
        from dubins_jax.closed_loop import dummy_reference, rollout_batch
        _, p, _, x0s, keys = workload(2048, 400)
        with jax.enable_x64(True):
            m = rollout_batch("vector_field", _cast(p, "float64"), jnp.asarray(x0s, "float64"), jnp.asarray(keys),
                              dummy_reference(2, jnp.float64), 400, noisy=False).metrics
            print(float(np.mean(m.captured)))
        """
    )
    env = {k: v for k, v in os.environ.items() if k != "XLA_FLAGS"}
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=env, check=True)
    assert float(out.stdout.split()[-1]) > 0.9, out.stdout


@pytest.mark.parametrize(
    "controller", ["clf", *(pytest.param(c, marks=pytest.mark.slow) for c in ("vector_field", "kanayama_v"))]
)
def test_a_controller_without_a_reference_carries_its_command_bitwise(controller, monkeypatch, paper_plan):
    """Step i + 1's command, computed at the end of step i and carried, gives the bits of the
    plain loop, under every disturbance but measurement noise (which keeps the plain loop); the
    trackers keep the plain loop unless they opt in (`Controller.carry_command`)."""
    cl = dj.closed_loop
    dist = Disturbance(
        control_sigma=0.05,
        process_sigma=(0.01, 0.01, 0.005),
        actuator_delay=1.0,
        actuator_tau=0.1,
        speed_sigma=0.05,
        turn_radius_sigma=0.05,
        wind_sigma=(0.05, 0.05),
        gust_sigma=(0.1, 0.1),
    )
    params = as_params(SimParams(disturbance=dist))
    keys = study_keys(5)
    x0s = jnp.asarray(PAPER_X0, jnp.float32) + 0.5 * jax.random.normal(keys.start, (6, 3))
    nkeys = sample_keys(keys.noise, np.arange(6))
    forms, step, seen = [], cl.closed_loop_step, []
    monkeypatch.setattr(cl, "closed_loop_step", lambda *a, **k: seen.append(k["pipelined"]) or step(*a, **k))

    def batch(ctrl, p, ref, n, trace_only=False):  # a new function each time: traced anew
        f = jax.vmap(lambda x0, k: cl.rollout(ctrl, p, x0, k, ref, n, keep_trajectory=not trace_only))
        return jax.make_jaxpr(f)(x0s, nkeys) if trace_only else jax.jit(f)(x0s, nkeys)

    for pipelined in (False, True):
        monkeypatch.setattr(cl, "_PIPELINE", pipelined)
        ref = paper_plan.reference() if controller == "kanayama_v" else dummy_reference(200)
        forms.append(batch(controller, params, ref, 120))
    assert seen == [False, True]
    for a, b in zip(jax.tree_util.tree_leaves(forms[0]), jax.tree_util.tree_leaves(forms[1])):
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b))
    seen.clear()
    measured = params._replace(disturbance=params.disturbance._replace(measurement_sigma=jnp.full(3, 0.01)))
    batch(controller, measured, dummy_reference(200), 20, trace_only=True)
    batch("tvlqr", params, paper_plan.reference(), 20, trace_only=True)
    batch("kanayama_v", params, paper_plan.reference(), 20, trace_only=True)  # opted in
    plain = dj.Controller(act=lambda g, obs, c: (0.1 * obs.state[0], c), name="plain", carry_command=False)
    batch(plain, params, dummy_reference(200), 20, trace_only=True)
    assert seen == [False, False, True, False]
    with pytest.raises(TypeError, match="carry_command must be True, False or None"):
        dj.controllers.check_controller(plain._replace(carry_command="yes"))
