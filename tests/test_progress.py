"""The progress bar: it says when it is compiling, leaves compilation out of its rate, and counts
a sweep's sample-steps."""

import io

import pytest

from dubins_jax import progress


class FakeClock:
    def __init__(self):
        self.t = 100.0

    def __call__(self):
        return self.t


def test_bar_says_compiling_and_leaves_compilation_out_of_its_rate(monkeypatch):
    clock = FakeClock()
    monkeypatch.setattr(progress.time, "perf_counter", clock)
    out = io.StringIO()
    bar = progress.Progress(total=4096, desc="disturbed starts", file=out, mininterval=0, unit="sample")
    try:
        progress._on_duration(progress._LOWERED, 1.0)  # a lowering ended: XLA compiles now
        assert bar.description == "disturbed starts (compiling)"
        assert "disturbed starts (compiling)" in out.getvalue()  # shown at once, not at the next update
        assert bar.format_dict["rate"] == 0.0  # shown as "?", not a rate that includes compiling
        clock.t += 39.0
        progress._on_duration(progress._COMPILED, 37.0)
        assert bar.description == "disturbed starts"
        clock.t += 1.0
        bar.update(1024)  # 40 s of wall time, of which 38 s compiling: 2 s of work
        assert bar.rate == pytest.approx(512.0)
        clock.t += 2.0
        bar.update(1024)
        assert bar.rate == pytest.approx(512.0)
        d = bar.format_dict
        assert d["rate"] == pytest.approx(512.0)
        assert (d["total"] - d["n"]) / d["rate"] == pytest.approx(4.0)  # the time left: 2,048 more at 512/s
        bar.set_description("next")
        assert bar.description == "next"
        bar.skip(1024)  # done elsewhere (another job): shown, not in the rate
        assert bar.n == 3072 and bar.rate == pytest.approx(512.0)
    finally:
        bar.close()


def test_sweep_bar_counts_sample_steps_and_ignores_planning_time(monkeypatch):
    clock = FakeClock()
    monkeypatch.setattr(progress.time, "perf_counter", clock)
    # two cells of 100 samples: 1,000 steps, then 10 steps
    bar = progress.Progress(total=100 * 1000 + 100 * 10, desc="sweep", file=io.StringIO(), unit="sample-step")
    try:
        clock.t += 50.0  # planning every cell
        long_cell = bar.per(1000)
        long_cell.clock_from_now()
        clock.t += 10.0
        long_cell.update(100)
        assert bar.n == 100_000 and bar.rate == pytest.approx(10_000.0)
        d = bar.format_dict
        assert (d["total"] - d["n"]) / d["rate"] == pytest.approx(0.1)  # 1,000 sample-steps left, not a cell
    finally:
        bar.close()


def test_bar_sees_a_real_jax_compilation():
    import jax
    import jax.numpy as jnp

    seen = []
    bar = progress.Progress(total=1, desc="x", disable=True)
    orig = bar._show

    def spy(refresh=True):
        seen.append(bar.description)
        orig(refresh)

    bar._show = spy
    try:
        jax.jit(lambda v: jnp.cos(v) * 3.0 + 17.0)(jnp.zeros(7, jnp.float32)).block_until_ready()
    finally:
        bar.close()
    assert "x (compiling)" in seen and seen[-1] == "x", seen
