"""The trackers' window searches: the compiled CPU kernel gives the pure-JAX search's bits (index
and distance, ties, the reference's ends, skipped samples, batched references), its distance has
the right derivative, rollouts are bitwise the same with either, and without the kernel (no
compiler, switched off, another backend) the pure-JAX search runs."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from dubins_jax import window_search as ws

needs_kernel = pytest.mark.skipif(ws.compiler() is None, reason="no C++ compiler")


def _data(dtype, m=200, b=3000, seed=0):
    rng = np.random.default_rng(seed)
    t = np.linspace(0.0, 12.0, m)
    xs, ys = (np.stack([3 * np.cos(t), 3 * np.sin(t)]) + 0.01 * rng.normal(size=(2, m))).astype(dtype)
    px, py = (np.stack([xs[rng.integers(0, m, b)], ys[rng.integers(0, m, b)]]) + rng.normal(size=(2, b))).astype(dtype)
    center = rng.integers(-25, m + 25, size=b).astype(np.int32)
    xs[60], ys[60] = xs[59], ys[59]  # an exact tie
    px[:3], py[:3], center[:3] = xs[59], ys[59], 59
    return xs, ys, px, py, center


@needs_kernel
@pytest.mark.parametrize("dtype", ["float32", "float64"])
def test_the_kernel_gives_the_pure_jax_searchs_bits(dtype):
    with jax.enable_x64(dtype == "float64"):
        # its check at first use compares both searches bit for bit (W = 20: vector chunks, ties,
        # the reference's ends, skipped samples, infinite positions)
        assert ws.kernel_status(np.dtype(dtype)).startswith("compiled kernel")
        if dtype == "float64":
            return
        xs, ys, px, py, center = (jnp.asarray(v) for v in _data(dtype))
        skip = jnp.arange(px.shape[0]) % 5 == 1
        r2 = jnp.asarray(np.linspace(0.0, 9.0, px.shape[0]), dtype)
        for window in (3,):  # windows shorter than a vector: the scalar loops
            kernel = jax.vmap(lambda a, b, c, s, w=window: ws.nearest(xs, ys, a, b, c, w, skip=s))
            plain = jax.vmap(lambda a, b, c, s, w=window: ws.nearest_jax(xs, ys, a, b, c, w, s))
            for got, want in zip(jax.jit(kernel)(px, py, center, skip), jax.jit(plain)(px, py, center, skip)):
                np.testing.assert_array_equal(np.asarray(got), np.asarray(want))
            far = lambda f, w=window: jax.jit(jax.vmap(lambda a, b, c, r: f(xs, ys, a, b, c, r, 4 * w)))
            np.testing.assert_array_equal(
                np.asarray(far(ws.first_beyond)(px, py, center, r2)),
                np.asarray(far(ws.first_beyond_jax)(px, py, center, r2)),
            )
        i, _ = ws.nearest(xs, ys, px[0], py[0], center[0], 20)
        assert int(i) == 59  # the tie goes to the lower index
        # a batch of references, each with its own positions (the kernel broadcasts operands)
        refs = jnp.stack([xs, xs[::-1], xs + 1]), jnp.stack([ys, ys[::-1], ys])
        nested = lambda f: jax.jit(jax.vmap(jax.vmap(f, (None, None, 0, 0, 0)), (0, 0, None, None, None)))
        got = nested(lambda a, b, c, d, e: ws.nearest(a, b, c, d, e, 20))(*refs, px[:50], py[:50], center[:50])
        want = nested(lambda a, b, c, d, e: ws.nearest_jax(a, b, c, d, e, 20))(*refs, px[:50], py[:50], center[:50])
        for g, w in zip(got, want):
            np.testing.assert_array_equal(np.asarray(g), np.asarray(w))


@needs_kernel
@pytest.mark.parametrize("dtype", ["float32", "float64"])
def test_every_window_length_and_both_searches_in_one_call_give_the_pure_jax_bits(dtype):
    # W = 5, 12, 40 (n = 11, 25, 81): shorter than a vector of floats (the scalar loops), two or
    # four vectors in registers, and too long for them (the one-pass loop); aim searches shorter
    # and longer than the kernel's head of 48 points
    with jax.enable_x64(dtype == "float64"):
        xs, ys, px, py, center = (jnp.asarray(v) for v in _data(dtype))
        px, py = px.at[3].set(jnp.nan), py.at[4].set(jnp.inf)
        r2 = jnp.asarray(np.linspace(0.0, 9.0, px.shape[0]), dtype)
        for window in (5, 12, 40):
            n = 4 * window
            both = lambda f, w=window, n=n: jax.jit(jax.vmap(lambda a, b, c, r: f(xs, ys, a, b, c, w, r, n)))
            got = both(ws.nearest_then_beyond)(px, py, center, r2)
            want = both(ws.pursuit_jax)(px, py, center, r2)
            for g, w in zip(got, want):
                np.testing.assert_array_equal(np.asarray(g), np.asarray(w))
            near = lambda f, w=window: jax.jit(jax.vmap(lambda a, b, c: f(xs, ys, a, b, c, w)))
            finite = (px[5:], py[5:], center[5:])
            for g, w in zip(near(ws.nearest)(*finite), near(ws.nearest_jax)(*finite)):
                np.testing.assert_array_equal(np.asarray(g), np.asarray(w))


@needs_kernel
def test_a_non_finite_position_gives_the_windows_last_index_and_is_never_close():
    xs, ys, *_ = (jnp.asarray(v) for v in _data("float32"))
    for p in (jnp.nan, jnp.inf):
        i, d = ws.nearest(xs, ys, jnp.float32(p), jnp.float32(0.0), jnp.int32(100), 20)
        j, e = ws.nearest_jax(xs, ys, jnp.float32(p), jnp.float32(0.0), jnp.int32(100), 20)
        assert int(i) == int(j) and not bool(d < 1e30) and not bool(e < 1e30)


@needs_kernel
def test_the_kernels_distance_has_the_derivative_of_the_distance_to_the_nearest_point():
    xs, ys, px, py, center = (jnp.asarray(v) for v in _data("float32"))
    grads = [
        jax.jit(jax.vmap(jax.grad(lambda a, b, c, f=f: f(xs, ys, a, b, c, 20)[1], argnums=(0, 1))))(px, py, center)
        for f in (ws.nearest, ws.nearest_jax)
    ]
    for g, w in zip(*grads):
        np.testing.assert_allclose(np.asarray(g), np.asarray(w), rtol=1e-5, atol=1e-6)
    # with respect to the reference too (a gradient through the plan)
    dref = lambda f: jax.grad(lambda a: f(a, ys, px[5], py[5], center[5], 20)[1])(xs)
    np.testing.assert_allclose(np.asarray(dref(ws.nearest)), np.asarray(dref(ws.nearest_jax)), rtol=1e-5, atol=1e-6)


@needs_kernel
@pytest.mark.parametrize("controller", ["mclf", "pure_pursuit"])
def test_tracker_rollouts_are_bitwise_the_same_with_the_kernel_and_without(controller, plan_cfg):
    from conftest import PAPER_X0

    from dubins_jax import closed_loop
    from dubins_jax.disturbances import sample_keys

    _, params, ref = plan_cfg
    rng = np.random.default_rng(3)
    x0s = jnp.asarray(np.asarray(PAPER_X0) + rng.normal(size=(200, 3)) * [1, 1, 0.2], jnp.float32)
    keys = sample_keys(jax.random.PRNGKey(0), jnp.arange(200))

    def run():  # `rollout_batch` jitted afresh, exactly as the package jits it: a new trace
        fresh = closed_loop._follow_noise(
            closed_loop.rollout_batch.__wrapped__, closed_loop._STATIC + ("tile",), pad_small=True
        )
        return fresh(controller, params, x0s, keys, ref, 300, keep_trajectory=True)  # all close by step 300

    with_kernel = run()
    with ws.pure_jax():
        plain = run()
    np.testing.assert_array_equal(np.asarray(with_kernel.states), np.asarray(plain.states))
    np.testing.assert_array_equal(np.asarray(with_kernel.metrics.t_reach), np.asarray(plain.metrics.t_reach))


def test_without_the_kernel_the_pure_jax_search_runs(monkeypatch):
    xs, ys, px, py, center = (jnp.asarray(v) for v in _data("float32", b=8))
    for case in ("switch", "compiler"):
        monkeypatch.setattr(ws, "_STATE", {})
        if case == "switch":
            monkeypatch.setenv(ws.ENV_SWITCH, "0")
        else:
            monkeypatch.delenv(ws.ENV_SWITCH, raising=False)
            monkeypatch.setattr(ws, "compiler", lambda: None)
        status = ws.kernel_status()
        assert status.startswith("pure JAX (") and (
            "SEARCH_KERNEL=0" in status if case == "switch" else "compiler" in status
        )
        text = jax.jit(jax.vmap(lambda a, b, c: ws.nearest(xs, ys, a, b, c, 20))).lower(px, py, center).as_text()
        assert "custom_call" not in text


@needs_kernel
def test_another_backend_lowers_the_pure_jax_search():
    xs, ys, px, py, center = (jnp.asarray(v) for v in _data("float32", b=8))
    f = jax.jit(jax.vmap(lambda a, b, c: ws.nearest(xs, ys, a, b, c, 20)))
    assert "dubins_jax_nearest" in f.lower(px, py, center).as_text()
    exported = jax.export.export(f, platforms=["cuda"])(px, py, center)
    assert "dubins_jax_nearest" not in exported.mlir_module()
    r2 = jnp.float32(2.0)
    both = jax.jit(jax.vmap(lambda a, b, c: ws.nearest_then_beyond(xs, ys, a, b, c, 20, r2, 80)))
    assert "dubins_jax_pursuit" in both.lower(px, py, center).as_text()
    assert "dubins_jax_pursuit" not in jax.export.export(both, platforms=["cuda"])(px, py, center).mlir_module()
