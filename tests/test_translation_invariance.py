"""Translation invariance: a study or a plan gives the same answer wherever
the problem sits, in float32, because every computation runs in coordinates centred on the
orbit and only the edges (results files, returned starts and trajectories) add the centre
back, in float64 (CONTRIBUTING.md, "Numbers that must hold anywhere").

The offsets and the starts below are exactly representable, and so is start − centre, so the
centred problem the rollouts see is the same float32 problem at every offset: the metrics are
then bitwise equal (stronger than 1e-5 relative up to offsets of 1e7).
"""

import h5py
import numpy as np
import pytest

from dubins_jax.cli import main

# every controller of the default config, and the comparison controllers
CONTROLLERS = ["clf", "open_loop", "mclf", "mclf_paper", "vector_field", "pure_pursuit", "tvlqr"]


NOMINAL = (10.0, 1.0, 2.9415926)


OFFSETS = [(1e4, 1e4), (1e6, 1e6), (1e7, -1e7), (-3141592.5, 2718281.75)]


METRICS = ("t_reach", "control_cost", "reached", "t_capture", "captured", "final_error", "lag", "finite")


# The start disturbance only (per-step noise doubles the compile time of every controller; it
# is translated with the rest in `test_kept_trajectories_...` below).  The horizon of
# the comparison controllers' runs (tests/test_controllers_*.py), whose programs these share through the test
# run's compilation cache.
STUDY = f"""
samples = 64
horizon = 20.0
controllers = {CONTROLLERS!r}
"""


def _study(tmp_path, name, offset, *extra):
    cfg = tmp_path / "study.toml"
    if not cfg.exists():
        cfg.write_text(STUDY.replace("'", '"'))
    out = tmp_path / f"{name}.h5"
    ox, oy = offset
    nominal = [NOMINAL[0] + ox, NOMINAL[1] + oy, NOMINAL[2]]
    code = main(
        [
            "study",
            str(cfg),
            "--out",
            str(out),
            "--no-progress",
            "--set",
            f"orbit.center=[{ox!r}, {oy!r}]",
            "--set",
            f"start.nominal={nominal!r}",
            *extra,
        ]
    )
    assert code == 0, f"study at offset {offset} exited {code}"
    return out


@pytest.fixture(scope="module")
def base(tmp_path_factory):
    return _study(tmp_path_factory.mktemp("translation"), "base", (0.0, 0.0))


@pytest.mark.parametrize("offset", OFFSETS, ids=lambda o: f"{o[0]:g},{o[1]:g}")
def test_every_metric_of_a_study_is_invariant_to_translation(tmp_path, base, offset):
    moved = _study(tmp_path, "moved", offset)
    shift = np.array([offset[0], offset[1], 0.0])
    with h5py.File(base, "r") as a, h5py.File(moved, "r") as b:
        for c in CONTROLLERS:
            for m in METRICS:
                np.testing.assert_array_equal(b[c][m][()], a[c][m][()], err_msg=f"{c}.{m} at {offset}")
            # the stored starts are the translated starts, in float64
            assert b[c]["x0"].dtype == np.float64
            np.testing.assert_allclose(
                b[c]["x0"][()] - shift, a[c]["x0"][()], rtol=0, atol=1e-8, err_msg=f"{c}.x0 at {offset}"
            )
        np.testing.assert_array_equal(b["plan"]["x0"][()], np.array(NOMINAL) + shift)
        np.testing.assert_allclose(b["plan"]["states"][()] - shift, a["plan"]["states"][()], rtol=0, atol=1e-8)
        # the shooting plan: uncentred, it gave 8.897 s instead of 8.6895 s at (1e6, 1e6)
        assert a["plan"].attrs["time_to_orbit"] == pytest.approx(8.6895, abs=2e-3)
        for k in ("time_to_orbit", "exact_time", "gap", "converged", "word"):
            assert b["plan"].attrs[k] == a["plan"].attrs[k], (k, offset)


def test_kept_trajectories_with_per_step_noise_and_drift_are_translated(tmp_path):
    """mclf with control and process noise and a drift, its kept trajectories in float64."""
    # 12 s: long enough to be captured, not so long that the drift carries the vehicle out again
    noisy = [
        "--set",
        "horizon=12.0",
        "--set",
        'controllers=["mclf"]',
        "--set",
        "disturbance.control_sigma=0.02",
        "--set",
        "disturbance.process_sigma=[0.01, 0.01, 0.0]",
        "--set",
        "disturbance.drift=[0.05, -0.02]",
        "--keep-trajectories",
        "3",
    ]
    files = [_study(tmp_path, f"s{i}", o, *noisy) for i, o in enumerate([(0.0, 0.0), (1e6, 1e6)])]
    shift = np.array([1e6, 1e6, 0.0])
    with h5py.File(files[0], "r") as a, h5py.File(files[1], "r") as b:
        for m in METRICS:
            np.testing.assert_array_equal(b["mclf"][m][()], a["mclf"][m][()], err_msg=m)
        assert a["mclf"]["captured"][()].mean() > 0.9  # uncentred, this fell to 0%
        sa, sb = a["mclf/trajectories/states"][()], b["mclf/trajectories/states"][()]
        assert sb.dtype == np.float64 and sa.shape == sb.shape == (3, 241, 3)
        np.testing.assert_allclose(sb - shift, sa, rtol=0, atol=1e-8)
        np.testing.assert_allclose(sb[:, 0], b["mclf/x0"][:3], rtol=0, atol=0)
        np.testing.assert_array_equal(b["mclf/trajectories/controls"][()], a["mclf/trajectories/controls"][()])
        final = sb[:, -1, :2] - shift[:2]
    # the figure, drawn from the file alone, puts C where the stored trajectories end
    import matplotlib

    matplotlib.use("Agg")
    from dubins_jax.figures import build_study_figures
    from dubins_jax.results import read_results

    ax = build_study_figures(read_results(files[1]))["trajectories"].axes[0]
    circle = next(line for line in ax.get_lines() if line.get_label() == "C")
    np.testing.assert_allclose([circle.get_xdata().mean(), circle.get_ydata().mean()], shift[:2], atol=1e-6)
    ends = np.array([line.get_xydata()[-1] for line in ax.get_lines() if line.get_label() != "C"][-3:])
    np.testing.assert_allclose(ends - shift[:2], final, atol=1e-6)
    assert np.all(np.abs(np.hypot(*final.T) - 2.0) < 0.3)  # the captured samples end on C


@pytest.mark.parametrize("method", ["exact", pytest.param("shooting", marks=pytest.mark.slow)])
def test_the_plan_command_is_invariant_to_translation(tmp_path, method):
    starts = np.array([NOMINAL, (-6.0, 4.0, 0.3), (3.0, -2.5, -1.2), (0.5, 0.25, 2.0)])
    results = {}
    for offset in [(0.0, 0.0), (1e6, 1e6), (1e7, -1e7)]:
        shift = np.array([offset[0], offset[1], 0.0])
        path = tmp_path / f"starts-{offset[0]:g}.npy"
        np.save(path, starts + shift)
        out = tmp_path / f"plan-{offset[0]:g}.h5"
        code = main(
            [
                "plan",
                "--starts",
                str(path),
                "--method",
                method,
                "--center",
                f"{offset[0]!r},{offset[1]!r}",
                "--out",
                str(out),
            ]
        )
        assert code == 0
        with h5py.File(out, "r") as fh:
            results[offset] = {k: v[()] for k, v in fh["plan"].items()}
        got = results[offset]
        np.testing.assert_array_equal(got["x0"], starts + shift)  # as read, in float64
        assert got["states"].dtype == np.float64
        # the stored trajectory starts at the start and never jumps (uncentred, it jumped by 229,900 units)
        np.testing.assert_allclose(got["states"][:, 0], (starts + shift), rtol=0, atol=1e-6)
        step = np.hypot(*np.diff(got["states"][:, :, :2], axis=1).transpose(2, 0, 1))
        assert step.max() <= 0.05 * 1.0 + 1e-4  # v·dt, but for float32 round-off
    a = results[(0.0, 0.0)]
    for offset in [(1e6, 1e6), (1e7, -1e7)]:
        b = results[offset]
        shift = np.array([offset[0], offset[1], 0.0])
        assert b["states"].shape == a["states"].shape
        for k in (
            "time_to_orbit",
            "exact_time",
            "gap",
            "converged",
            "word",
            "controls",
            "join_index",
            "knots_controls",
            "knots_durations",
        ):
            np.testing.assert_array_equal(b[k], a[k], err_msg=f"{k} at {offset}")
        np.testing.assert_allclose(b["states"] - shift, a["states"], rtol=0, atol=1e-8)
    np.testing.assert_allclose(a["time_to_orbit"][0], 8.6895, atol=2e-3)


def test_a_plan_start_too_far_from_c_for_float32_is_refused_in_one_line(tmp_path, capsys):
    """Centring cannot help a start that is itself 1.4e6 from C (a 679 MB file with
    jumps of 229,900 units): one line, exit 2, nothing written, before any planning."""
    path = tmp_path / "far.npy"
    np.save(path, np.array([[1e6, 1e6, 0.0]]))
    out = tmp_path / "far.h5"
    assert main(["plan", "--starts", str(path), "--out", str(out)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "joins C after 1.414" in err[0] and "at most 1,048,576 steps" in err[0], err
    assert not out.exists()
