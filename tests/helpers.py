"""Helpers shared by several test files: command-line runs and refusals, stand-in plans,
minimal results files, the study configurations the command-line tests share, and the
rollouts with every field disturbance on."""

import contextlib
import dataclasses
import json

import h5py
import jax
import jax.numpy as jnp
import numpy as np
import pytest

import dubins_jax.planning
import dubins_jax.study
from dubins_jax import Disturbance, Orbit, Reference, orbit_pose, study_keys
from dubins_jax.cli import main
from dubins_jax.config import Config, VehicleConfig, from_dict
from dubins_jax.planning import Plan
from dubins_jax.provenance import RUN_ATTRS
from dubins_jax.study import nominal_plan, reference_steps, run_samples, sim_params


def run(argv, capsys):
    """main(argv) → (exit code, stderr lines, stdout)."""
    try:
        code = main([str(a) for a in argv])
    except SystemExit as exc:  # argparse
        code = exc.code
    out, err = capsys.readouterr()
    return code, err.strip().splitlines(), out


def refused(argv, capsys, field, code=2):
    c, err, _ = run(argv, capsys)
    assert c == code, (c, err)
    assert len(err) == 1 and field in err[0], err
    return err[0]


def listing(folder):
    return sorted(p.name for p in folder.iterdir())


# The config of the refusal tests: most are refused before any work, the others run with
# `stand_in` (conftest.py) in place of the planner.
QUICK = """
samples = 64
horizon = 15.0
controllers = ["clf", "open_loop", "mclf"]
"""


def fake_plan(cfg, time=8.6895, converged=True):
    n = reference_steps(cfg)
    f = np.float32
    return Plan(
        x0=np.asarray(cfg.start.nominal, f),
        controls=np.zeros(n, f),
        states=np.zeros((n + 1, 3), f),
        time_to_orbit=f(time),
        join_index=np.int32(0),
        converged=np.bool_(converged),
        final_loss=f(time),
        direction=np.zeros(3, f),
        loss_history=np.zeros(2, f),
        grad_norm_history=np.zeros(2, f),
        knots_controls=np.zeros(3, f),
        knots_durations=np.zeros(3, f),
        word=np.int32(2),
    )


class _Exact:
    def __init__(self, time):
        self.time = time


def study_file(path, controllers=("clf",), n=8):
    """A minimal study results file (what plot needs), written without computing."""
    with h5py.File(path, "w") as fh:
        fh.attrs["config"] = json.dumps({**Config().to_dict(), "controllers": list(controllers)})
        for c in controllers:
            fh.create_dataset(f"{c}/final_error", data=np.ones(n, np.float32))
    return path


# The study the command-line tests run (300 samples, per-step noise): one set of programs,
# compiled once for the test run's cache and shared by every test that runs it as it is.
SMALL = """
samples = 300
horizon = 20.0
controllers = ["clf", "open_loop", "mclf"]
[disturbance]
control_sigma = 0.02
process_sigma = [0.01, 0.01, 0.0]
"""


# Run as a script by the jobs, and executed here for the in-process runs.
STAND_IN = """
import sys

import numpy as np

import dubins_jax.planning
import dubins_jax.study
from dubins_jax.planning import Plan


class _Exact:
    time = 8.6895


def nominal_plan(cfg, dtype=None, n_steps=None):
    n = n_steps or dubins_jax.study.reference_steps(cfg)
    f = np.float32
    t = np.arange(n, dtype=f) * f(cfg.dt)
    states = np.stack([10 - np.arange(n + 1, dtype=f) * f(cfg.dt), np.ones(n + 1, f), np.full(n + 1, 2.94, f)], 1)
    return Plan(x0=np.asarray(cfg.start.nominal, f), controls=0.1 * np.sin(t), states=states,
                time_to_orbit=f(8.6895), join_index=np.int32(n // 2), converged=np.bool_(True),
                final_loss=f(8.6895), direction=np.zeros(3, f), loss_history=np.zeros(2, f),
                grad_norm_history=np.zeros(2, f), knots_controls=np.zeros(3, f),
                knots_durations=np.zeros(3, f), word=np.int32(2))


def exact_join(x0, vehicle, orbit):
    return _Exact()


if __name__ == "__main__":
    dubins_jax.study.nominal_plan = nominal_plan
    dubins_jax.planning.exact_join = exact_join
    from dubins_jax.cli import main
    sys.exit(main(sys.argv[1:]))
"""


# The sweep config of the stand-in planner's runs (tests/test_cli_sweep_cells.py, two processes).
TINY = """
samples = 16
horizon = 5.0
controllers = ["mclf"]
"""


def assert_equal_files(a_path, b_path):
    with h5py.File(a_path) as a, h5py.File(b_path) as b:

        def same(ga, gb):
            assert sorted(ga) == sorted(gb), ga.name
            names = set(ga.attrs) | set(gb.attrs)
            for k in names - ({"DIMENSION_LIST", "REFERENCE_LIST"} | (set(RUN_ATTRS) if ga.name == "/" else set())):
                va, vb = np.asarray(ga.attrs[k]), np.asarray(gb.attrs[k])
                assert va.dtype == vb.dtype and np.array_equal(va, vb, equal_nan=va.dtype.kind == "f"), (ga.name, k)
            for k in ga:
                if isinstance(ga[k], h5py.Group):
                    same(ga[k], gb[k])
                    continue
                assert [d.label for d in ga[k].dims] == [d.label for d in gb[k].dims], ga[k].name
                x, y = ga[k][()], gb[k][()]
                assert x.dtype == y.dtype and x.shape == y.shape, ga[k].name
                if x.dtype.hasobject:  # variable-length strings (labels): their values
                    assert x.tolist() == y.tolist(), ga[k].name
                else:
                    assert x.tobytes() == y.tobytes(), ga[k].name  # bitwise, NaN payloads included

        same(a, b)


def orbit_reference(n, orbit=Orbit(), dt=0.05, v=1.0):
    phase = jnp.arange(n) * dt * v / orbit.radius
    states = jax.vmap(lambda p: orbit_pose(p, orbit))(phase)
    return Reference(states=states, controls=jnp.full(n, v / orbit.radius))


DT = 0.05


PAPER_FIELDS = Disturbance(
    start_sigma=(1.0, 1.0, 0.2), control_sigma=0.05, process_sigma=(0.02, 0.02, 0.01), drift=(0.05, -0.02)
)


# Every field disturbance on at once (and the four of the paper's model).
ALL_ON = PAPER_FIELDS._replace(
    measurement_sigma=(0.1, 0.1, 0.02),
    speed_bias=0.05,
    speed_sigma=0.05,
    turn_radius_bias=0.1,
    turn_radius_sigma=0.05,
    actuator_delay=3.0,
    actuator_tau=0.2,
    wind_mean=(0.05, 0.02),
    wind_sigma=(0.05, 0.05),
    gust_sigma=(0.1, 0.05),
    gust_tau=1.0,
)


X0 = (6.0, 1.0, np.pi - 0.2)


def _assert_metrics_equal(a, b):
    for name in a._fields:
        np.testing.assert_array_equal(np.asarray(getattr(a, name)), np.asarray(getattr(b, name)), err_msg=name)


ALL_ON_CFG = dict(
    samples=16,
    horizon=4.0,
    controllers=["clf", "mclf"],
    disturbance={
        "control_sigma": 0.05,
        "process_sigma": [0.02, 0.02, 0.01],
        "drift": [0.05, -0.02],
        "measurement_sigma": [0.1, 0.1, 0.02],
        "speed_bias": 0.05,
        "speed_sigma": 0.05,
        "turn_radius_bias": 0.1,
        "turn_radius_sigma": 0.05,
        "actuator_delay": 3,
        "actuator_tau": 0.2,
        "wind": {"mean": [0.05, 0.02], "sigma": [0.05, 0.05], "gust_sigma": [0.1, 0.05], "gust_tau": 1.0},
    },
)


def all_on_reference(cfg):
    """The orbit as the reference of a study of `ALL_ON_CFG`."""
    from dubins_jax.study import reference_steps

    return orbit_reference(reference_steps(cfg))


def run_all_on():
    """Samples 0–15 of `ALL_ON_CFG` in two chunks of 8, on this process's devices (also the
    run that tests/test_device_invariance.py compares across device counts)."""
    cfg = from_dict(ALL_ON_CFG)
    return run_samples(cfg, all_on_reference(cfg), study_keys(7), chunk=8)


def _relaxed(authority, horizon=60.0):
    cfg = dataclasses.replace(
        Config(horizon=horizon), vehicle=VehicleConfig(turn_radius=1.0, speed_authority=authority)
    )
    return cfg, sim_params(cfg), nominal_plan(cfg).reference()


MODULE = """
from typing import NamedTuple
import jax.numpy as jnp
import dubins_jax as dj

class Gains(NamedTuple):
    k: float = 1.5

def act(gains, obs, carry):
    x, y, th = obs.state
    c = obs.orbit.center
    desired = (jnp.arctan2(y - c[1], x - c[0]) + jnp.pi / 2
               + jnp.arctan(gains.k * (jnp.hypot(x - c[0], y - c[1]) - obs.orbit.radius)))
    return -gains.k * dj.wrap_angle(th - desired), carry

heading_p = dj.Controller(act=act, gains=Gains(), init=lambda: (), uses_reference=False)
not_a_controller = 3
"""


def _run(argv):
    """main(argv)'s exit status, whether argparse exits or main returns."""
    from dubins_jax.cli import main

    try:
        return main(argv)
    except SystemExit as exc:
        return exc.code


# The figures of `dubins-jax reproduce`, in the order it draws them (the paper's numbering).
PAPER_FIGURES = (
    "fig02_clf_trajectory",
    "fig03_clf_control",
    "fig04_optimal_trajectory",
    "fig05_optimal_control",
    "fig06_disturbed_suboptimal",
    "fig07_mclf_disturbed",
    "fig08_open_loop_disturbed",
    "fig09_control_cost",
    "fig10_time_cost",
    "fig11_time_cost_ecdf",
    "fig12_control_cost_ecdf",
    "success_rates",
)


def flip_a_data_byte(path, dataset):
    """Invert one byte inside `dataset`'s data in the file (contiguous storage), leaving the
    file's structure intact: a cell or chunk whose contents changed after it was written."""
    with h5py.File(path, "r") as fh:
        offset = fh[dataset].id.get_offset()  # contiguous data: its bytes lie here in the file
    with open(path, "r+b") as raw:
        raw.seek(offset + 1)
        byte = raw.read(1)
        raw.seek(offset + 1)
        raw.write(bytes([byte[0] ^ 0xFF]))


@contextlib.contextmanager
def planned_by_stand_ins():
    """`STAND_IN`'s planner in place of the package's (in this process) while the block runs:
    the runs under test then need no real plan."""
    with pytest.MonkeyPatch.context() as mp:
        namespace = {"__name__": "stand_in_planner"}
        exec(compile(STAND_IN, "STAND_IN", "exec"), namespace)
        mp.setattr(dubins_jax.study, "nominal_plan", namespace["nominal_plan"])
        mp.setattr(dubins_jax.planning, "exact_join", namespace["exact_join"])
        yield
