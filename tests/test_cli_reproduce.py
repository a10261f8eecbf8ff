"""`dubins-jax reproduce`: bad input is one line and exit 2 with nothing written; the paper's
run end to end (table, results layout, figures)."""

import contextlib
import io
import json

import h5py
import numpy as np
import pytest
from helpers import PAPER_FIGURES, refused

from dubins_jax.cli import main

BAD = [
    (["--samples", "0"], "--samples"),
    (["--samples", "ten"], "--samples"),
    (["--seed", "-1"], "--seed"),
    (["--set", "vehicle.turn_radius=0"], "vehicle.turn_radius"),
    (["--set", "vehicle.turn_radius=-2"], "vehicle.turn_radius"),
    (["--set", "orbit.radius=0"], "orbit.radius"),
    (["--set", "vehicle.speed=-1"], "vehicle.speed"),
    (["--set", "dt=0"], "dt"),
    (["--set", "horizon=-5"], "horizon"),
    (["--set", "samples=0"], "samples"),
    (["--set", "clf.a=0.5"], "clf.a"),
    (["--set", "clf.a=-0.6"], "clf.a"),
    (["--set", "clf.eps=0"], "clf.eps"),
    (["--set", "start.nominal=[nan, 1.0, 2.0]"], "start.nominal"),
    (["--set", "start.nominal=[1.0, inf, 2.0]"], "start.nominal"),
    (["--set", "start.nominal=[1.0, 2.0]"], "start.nominal"),
    (["--set", "vehicle.wingspan=3"], "vehicle.wingspan"),
    (["--set", "tracker.heading_sign=sideways"], "tracker.heading_sign"),
    (["--set", 'controllers=["clf", "magic"]'], "controllers"),
    (["--set", 'dt="fast"'], "dt"),
    (["--set", "noequals"], "noequals"),
]


@pytest.mark.parametrize("args,field", BAD, ids=[" ".join(a) for a, _ in BAD])
def test_bad_input_is_one_line_exit_2_and_writes_nothing(tmp_path, capsys, args, field):
    out = tmp_path / "out"
    try:
        code = main(["reproduce", "--out", str(out), *args])
    except SystemExit as exc:  # argparse
        code = exc.code
    err = capsys.readouterr().err
    assert code == 2
    lines = err.strip().splitlines()
    assert len(lines) == 1, err
    assert field in lines[0]
    assert not out.exists()


def test_out_that_is_a_file_is_refused(tmp_path, capsys):
    f = tmp_path / "file"
    f.write_text("precious")
    assert main(["reproduce", "--out", str(f), "--samples", "4"]) == 2
    assert f.read_text() == "precious"


@pytest.fixture(scope="module")
def reproduced(tmp_path_factory):
    # In this process (its one device, as conftest sets; a subprocess would also get one, and
    # would import and load every program again): the whole main job, as `dubins-jax reproduce`.
    # stderr a file, as when a log is kept: the progress is one plain line per stage.
    out = tmp_path_factory.mktemp("paper")
    printed, log = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(printed), contextlib.redirect_stderr(log):
        code = main(["reproduce", "--out", str(out), "--samples", "96", "--seed", "3"])
    assert code == 0, log.getvalue()
    return out, printed.getvalue(), log.getvalue()


def test_reproduce_progress_in_a_log_file_is_one_line_per_stage(reproduced):
    _, _, log = reproduced
    assert "\r" not in log
    stages = [line.split(":")[0] for line in log.splitlines()]
    assert stages == ["planning", "nominal and alternate starts", "disturbed starts"], log
    assert log.splitlines()[-1].startswith("disturbed starts: 96 samples in ")


def test_reproduce_prints_the_table(reproduced):
    _, stdout, _ = reproduced
    for name in ("clf", "open_loop", "mclf", "mclf_paper"):
        assert any(line.startswith(name) for line in stdout.splitlines())
    assert "reached" in stdout and "captured" in stdout


def test_reproduce_results_layout(reproduced):
    out, _, _ = reproduced
    with h5py.File(out / "paper.h5", "r") as fh:
        cfg = json.loads(fh.attrs["config"])
        assert cfg["vehicle"]["turn_radius"] == 2.0 and cfg["orbit"]["radius"] == 2.0
        assert cfg["dt"] == 0.05 and cfg["horizon"] == 60.0 and cfg["delta"] == 0.5
        assert cfg["clf"] == {"a": 0.0, "eps": 1.0}
        assert cfg["disturbance"]["start_sigma"] == [1.0, 1.0, 0.2]
        assert set(cfg["tracker"]) >= {"lookahead", "closeness", "k_y", "k_theta", "heading_sign"}
        assert fh.attrs["seed"] == 3
        for attr in ("version", "jax_version", "prng_impl", "device_count", "git_commit"):
            assert attr in fh.attrs
        plan = fh["plan"]
        n = plan["controls"].shape[0]
        assert plan["x0"].shape == (3,) and plan["states"].shape == (n + 1, 3)
        assert plan.attrs["dt"] == 0.05 and abs(plan.attrs["time_to_orbit"] - 8.6895) < 0.17
        for name in ("clf", "open_loop", "mclf", "mclf_paper"):
            g = fh[name]
            assert g["x0"].shape == (96, 3)
            for m in ("t_reach", "control_cost", "reached", "t_capture", "captured", "final_error"):
                assert g[m].shape == (96,)
            a = g.attrs
            assert a["n"] == 96
            assert a["reached_rate_lo"] <= a["reached_rate"] <= a["reached_rate_hi"]
            assert a["captured_rate"] == pytest.approx(np.mean(g["captured"][()]))
            for m in ("t_reach", "control_cost", "final_error"):
                for q in ("median", "p05", "p95"):
                    assert f"{m}_{q}" in a
            assert fh[f"alternates/{name}/states"].shape == (10, 1201, 3)
            assert fh[f"nominal/{name}/states"].shape == (1201, 3)
        # every controller saw the same disturbed starts
        np.testing.assert_array_equal(fh["clf/x0"][()], fh["mclf/x0"][()])


def test_reproduce_writes_every_figure_and_no_partial_files(reproduced):
    out, _, _ = reproduced
    names = sorted(p.name for p in out.iterdir())
    for stem in PAPER_FIGURES:
        assert f"{stem}.png" in names
    assert not [n for n in names if n.startswith(".")]


def test_reproduce_refuses_a_folder_that_holds_files_unless_forced(tmp_path, capsys):
    out = tmp_path / "paper"
    out.mkdir()
    (out / "paper.h5").write_text("from another config")
    refused(["reproduce", "--out", out, "--samples", "4"], capsys, "--force")
    assert (out / "paper.h5").read_text() == "from another config"
