"""One study and one sweep on four devices against one device: a study is chunk and device
invariant, so is every field disturbance, and a sweep killed (kill -9) on four devices
resumes on one into the file of an uninterrupted run; `plot` draws the one-device study from
its file alone (the same study run, not a second one)."""

import json
import os
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import h5py
import numpy as np
import pytest
from helpers import SMALL

from dubins_jax.cli import main
from dubins_jax.provenance import RUN_ATTRS


def assert_same_groups(a, b, skip_root_attrs=RUN_ATTRS):
    """Recursively equal datasets and attributes (NaN equal to NaN), but for the root
    attributes that describe the run (its command line, time, devices)."""
    assert sorted(a.keys()) == sorted(b.keys()), (a.name, list(a.keys()), list(b.keys()))
    for k in set(a.attrs) | set(b.attrs):
        if a.name == "/" and k in skip_root_attrs:
            continue
        if k in ("DIMENSION_LIST", "REFERENCE_LIST"):  # object references into each file: see dims
            continue
        va, vb = a.attrs[k], b.attrs[k]
        if isinstance(va, (float, np.floating)) and np.isnan(va):
            assert np.isnan(vb), (a.name, k)
        else:
            assert np.array_equal(np.asarray(va), np.asarray(vb)), (a.name, k, va, vb)
    for k in a:
        if isinstance(a[k], h5py.Group):
            assert_same_groups(a[k], b[k])
        else:
            assert [d.label for d in a[k].dims] == [d.label for d in b[k].dims], a[k].name
            x, y = a[k][()], b[k][()]
            for f in x.dtype.names or [None]:
                xf, yf = (x, y) if f is None else (x[f], y[f])
                if xf.dtype.kind == "f":
                    np.testing.assert_array_equal(xf, yf, err_msg=f"{a.name}/{k}.{f}")
                else:
                    assert np.array_equal(xf, yf), f"{a.name}/{k}.{f}"


SWEEP_GRID = ["--grid", "tracker.lookahead=0,5"]


SWEEP = (
    SMALL
    + """
[grid]
"vehicle.turn_radius" = [1.0, 2.0]
"""
)


# One process on four devices does every device-count check of the suite, since each process
# with a device count of its own compiles everything again (none of this process's compiled
# programs serve it): SMALL as a study in chunks of 64; every field disturbance
# through the API (`helpers.run_all_on`); then SWEEP, also in chunks of 64 (the
# study's programs), during which it is killed.
_FOUR_DEVICES_SCRIPT = textwrap.dedent("""
    import sys
    import jax
    import numpy as np
    from dubins_jax.cli import main
    from helpers import run_all_on
    assert jax.device_count() == 4, jax.devices()
    small, four, all_on, sweep, killed = sys.argv[1:6]
    assert main(["study", small, "--out", four, "--chunk", "64", "--keep-trajectories", "3", "--no-progress"]) == 0
    out = run_all_on()
    np.savez(all_on, **{f"{c}.{k}": v for c, b in out.items() for k, v in b.metrics.items()}, x0=out["clf"].x0)
    main(["sweep", sweep, *sys.argv[6:], "--chunk", "64", "--out", killed, "--no-progress"])  # killed mid-sweep
""")


class FourDevices:
    """The four-device process, started at once (it runs beside this process's own studies)
    and killed once the sweep has written its first cell (`result`)."""

    def __init__(self, folder: Path):
        self.folder = folder
        (folder / "small.toml").write_text(SMALL)
        (folder / "sweep.toml").write_text(SWEEP)
        self.four, self.all_on, self.killed = folder / "four.h5", folder / "all_on.npz", folder / "killed.h5"
        self.cells = folder / ".killed.h5.cells"
        here = os.path.dirname(os.path.abspath(__file__))
        kept = [f for f in os.environ.get("XLA_FLAGS", "").split() if "device_count" not in f]  # conftest's flags
        env = dict(
            os.environ,
            XLA_FLAGS=" ".join(["--xla_force_host_platform_device_count=4", *kept]),
            PYTHONPATH=os.pathsep.join([here, os.environ.get("PYTHONPATH", "")]),
        )
        self._stderr = open(folder / "stderr.txt", "w")
        self.proc = subprocess.Popen(
            [
                sys.executable,
                "-c",
                _FOUR_DEVICES_SCRIPT,
                str(folder / "small.toml"),
                str(self.four),
                str(self.all_on),
                str(folder / "sweep.toml"),
                str(self.killed),
                *SWEEP_GRID,
            ],
            env=env,
            stdout=subprocess.DEVNULL,
            stderr=self._stderr,
        )
        self.finished = None

    def stderr(self) -> str:
        return (self.folder / "stderr.txt").read_text()[-3000:]

    def stop(self) -> None:
        if self.proc.poll() is None:
            os.kill(self.proc.pid, signal.SIGKILL)
        self.proc.wait()
        self._stderr.close()

    def result(self) -> "FourDevices":
        """Wait for the sweep's first cell (or the process's end), then kill -9 the process."""
        if self.finished is None:
            deadline = time.time() + 600
            while time.time() < deadline and self.proc.poll() is None and not list(self.cells.glob("cell-*.h5")):
                time.sleep(0.02)
            self.stop()
            self.finished = sorted(self.cells.glob("cell-*.h5"))
            assert self.all_on.exists(), self.stderr()
        return self


@pytest.fixture(scope="module")
def four_devices(tmp_path_factory):
    run = FourDevices(tmp_path_factory.mktemp("four_devices"))
    yield run
    run.stop()


@pytest.fixture(scope="module")
def one_device_study(tmp_path_factory, four_devices):
    """SMALL as one chunk on one device, 3 trajectories kept: the reference of the
    invariance test, and the file the plot test draws (one study run, not two).  It asks for
    `four_devices` first, so that the four-device process runs while this one computes."""
    folder = tmp_path_factory.mktemp("one_device_study")
    cfg, one = folder / "small.toml", folder / "one.h5"
    cfg.write_text(SMALL)
    # here, on this process's one device (conftest), where the other tests' studies of SMALL in
    # chunks of 300 then find its programs already compiled
    assert (
        main(["study", str(cfg), "--out", str(one), "--chunk", "300", "--keep-trajectories", "3", "--no-progress"]) == 0
    )
    return one


def test_study_is_chunk_and_device_invariant(one_device_study, four_devices):
    one, four = one_device_study, four_devices.result().four
    with h5py.File(one) as a, h5py.File(four) as b:
        assert a.attrs["device_count"] == 1 and b.attrs["device_count"] == 4
        assert_same_groups(a, b)
        assert a["mclf/trajectories/states"].shape == (3, 401, 3)
        assert a["clf/x0"].shape == (300, 3)
        cfg = json.loads(a.attrs["config"])
        assert cfg["samples"] == 300 and cfg["disturbance"]["control_sigma"] == 0.02


def test_sweep_resumes_after_kill_9_and_equals_an_uninterrupted_run(tmp_path, capsys, one_device_study, four_devices):
    # The sweep was killed in the four-device process, in chunks of 64, once its first cell was
    # written (a cell takes far longer than the 20 ms between looks); it is resumed here, on one
    # device, in chunks of SMALL's 300, whose programs `one_device_study` compiled.
    args = ["sweep", str(four_devices.folder / "sweep.toml"), *SWEEP_GRID, "--chunk", "300"]
    clean = tmp_path / "clean.h5"
    assert main([*args, "--out", str(clean), "--no-progress"]) == 0
    run = four_devices.result()
    out, work = run.killed, run.cells
    assert 1 <= len(run.finished) < 4, (run.finished, run.stderr())
    assert not out.exists()  # nothing looks complete
    assert main([*args, "--out", str(out), "--no-progress"]) == 0
    assert not work.exists()
    with h5py.File(clean) as a, h5py.File(out) as b:
        assert_same_groups(a, b)  # the cells of four devices and of one, in either chunk size, are the same
        assert len(a["cells"]) == 4
        assert a["cells/2"].attrs["vehicle.turn_radius"] == 2.0 and a["cells/2"].attrs["tracker.lookahead"] == 0
        table = a["summary"][()]
        assert len(table) == 4 * 3
        assert set(table.dtype.names) >= {
            "cell",
            "controller",
            "vehicle.turn_radius",
            "tracker.lookahead",
            "captured_rate",
            "control_cost_median",
        }
    # Running the finished sweep again does nothing and keeps the file.
    before = out.read_bytes()
    capsys.readouterr()
    assert main([*args, "--out", str(out), "--no-progress"]) == 0
    assert "already complete" in capsys.readouterr().out
    assert out.read_bytes() == before


def test_plot_draws_from_the_file_alone(tmp_path, one_device_study):
    assert main(["plot", str(one_device_study), "--out", str(tmp_path / "fig")]) == 0
    names = {p.name for p in (tmp_path / "fig").iterdir()}
    assert {
        "distribution_t_reach.png",
        "distribution_control_cost.png",
        "distribution_final_error.png",
        "success_rates.png",
        "trajectories.png",
    } <= names


def test_device_invariance_with_every_disturbance_on(four_devices):
    # `helpers.run_all_on`, the run with every disturbance on, here on one device, there on four.
    # Last in this file, so that the other worker (which starts tests/test_study.py early,
    # conftest.py) has most likely compiled its programs for the test run's cache by now.
    from helpers import run_all_on

    one = run_all_on()
    four = np.load(four_devices.result().all_on)
    np.testing.assert_array_equal(four["x0"], one["clf"].x0)
    for c, batch in one.items():
        for k, v in batch.metrics.items():
            np.testing.assert_array_equal(four[f"{c}.{k}"], v, err_msg=f"{c}.{k}")
