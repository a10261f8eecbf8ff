"""The progress bar: it says when it is compiling, leaves compilation out of its rate, and counts
a sweep's sample-steps."""

import io
import os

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


def _reproduce_stages(bar, clock):
    """What `reproduce` tells its bar: three stages, then the samples in chunks."""
    for desc in ("nominal runs", "alternate starts", "disturbed starts"):
        clock.t += 2.0
        bar.set_description(desc)
        bar.update(0)
    for _ in range(4):
        clock.t += 1.5
        bar.update(1024)
    bar.close()


def test_a_log_file_gets_one_line_per_stage_with_its_time_and_no_carriage_returns(monkeypatch):
    from dubins_jax.cli.bars import bar

    clock = FakeClock()
    monkeypatch.setattr(progress.time, "perf_counter", clock)
    log = io.StringIO()  # stderr redirected to a file: no terminal
    monkeypatch.setattr("sys.stderr", log)
    b = bar(4096, False, "planning")
    progress._on_duration(progress._LOWERED, 0.5)
    clock.t += 3.0
    progress._on_duration(progress._COMPILED, 3.0)  # 3.5 s of the planning stage compiled
    _reproduce_stages(b, clock)
    b.close()  # a second close (tqdm's __del__ does one) writes nothing more
    out = log.getvalue()
    assert "\r" not in out
    assert out.splitlines() == [
        "planning: 5.0 s (3.5 s compiling)",
        "nominal runs: 2.0 s",
        "alternate starts: 2.0 s",
        "disturbed starts: 4,096 samples in 6.0 s",
    ]


def test_no_progress_writes_nothing_to_a_log_file(monkeypatch):
    from dubins_jax.cli.bars import bar

    log = io.StringIO()
    monkeypatch.setattr("sys.stderr", log)
    b = bar(4096, True, "planning")
    _reproduce_stages(b, FakeClock())
    assert log.getvalue() == ""


def test_a_terminal_of_zero_columns_gets_lines_and_a_sized_one_the_bar():
    """A fresh pseudo-terminal reports 0 × 0 (what `script` and some CI runners give): tqdm
    would draw nothing there.  Sized to 80 columns, the same terminal gets the bar."""
    import struct

    fcntl = pytest.importorskip("fcntl")
    termios = pytest.importorskip("termios")

    master, slave = os.openpty()
    try:
        with open(slave, "w", closefd=False) as tty:
            fcntl.ioctl(slave, termios.TIOCSWINSZ, struct.pack("HHHH", 24, 0, 0, 0))
            assert tty.isatty() and os.get_terminal_size(slave).columns == 0
            assert not progress.can_draw(tty)
            bar = progress.Progress(total=8, desc="study", unit="sample", file=tty, lines=not progress.can_draw(tty))
            bar.update(8)
            bar.close()
            tty.flush()
            out = os.read(master, 4096).decode()
            assert "\r" not in out.replace("\r\n", "\n")  # the terminal's own CR LF only
            (line,) = out.splitlines()
            assert line.startswith("study: 8 samples in ") and line.endswith(" s")
            fcntl.ioctl(slave, termios.TIOCSWINSZ, struct.pack("HHHH", 24, 80, 0, 0))
            assert progress.can_draw(tty)
    finally:
        os.close(master)
        os.close(slave)


def test_zero_columns_reported_by_the_terminal_query_means_lines(monkeypatch):
    class Tty(io.StringIO):
        def isatty(self):
            return True

        def fileno(self):
            return 2

    monkeypatch.setattr(progress.os, "get_terminal_size", lambda fd: os.terminal_size((0, 24)))
    assert not progress.can_draw(Tty())
    monkeypatch.setattr(progress.os, "get_terminal_size", lambda fd: os.terminal_size((120, 40)))
    assert progress.can_draw(Tty())
    assert not progress.can_draw(io.StringIO())  # not a terminal at all


def test_a_bar_left_unclosed_by_a_failed_run_writes_no_stage_line_when_collected(monkeypatch):
    import gc

    log = io.StringIO()
    bar = progress.Progress(total=10, desc="study", file=log, lines=True)
    bar.update(5)
    del bar
    gc.collect()
    assert log.getvalue() == ""
