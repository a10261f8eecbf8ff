"""`dubins-jax falsify`: the JSON report, the text report and the results file of a verified
design point and of every failure region, and the report when the nominal fails."""

import json

import h5py
import numpy as np
import pytest
from helpers import _run

from dubins_jax.rare_events.falsification import normal_sf

SMALL_SEARCH = ["--restarts", "2", "--steps", "30", "--screen", "200", "--refine", "2"]


@pytest.fixture
def reaching_config(tmp_path):
    """vector_field over 13 s: the nominal reaches, t_reach > 11.5 s fails with p ≈ 1e-3."""
    path = tmp_path / "reach.toml"
    path.write_text('horizon = 13.0\ncontrollers = ["vector_field"]\n')
    return path


@pytest.mark.slow
def test_falsify_json_and_file(reaching_config, tmp_path, capsys):
    fout = tmp_path / "z.h5"
    assert (
        _run(
            [
                "falsify",
                str(reaching_config),
                "--spec",
                "t_reach>11.5",
                *SMALL_SEARCH,
                "--json",
                "--out",
                str(fout),
            ]
        )
        == 0
    )
    res = json.loads(capsys.readouterr().out)
    assert set(res) >= {"beta", "form_p", "verified", "x0", "rollouts", "evaluated", "failures", "regions"}
    assert res["verified"] is True and res["beta"] > 0 and len(res["x0"]) == 3
    assert res["form_p"] == pytest.approx(normal_sf(res["beta"]))
    assert res["nominal_fails"] is False and res["warning"] is None
    regions = res["regions"]
    assert regions and regions[0]["beta"] == pytest.approx(res["beta"]) and regions[0]["x0"] == res["x0"]
    assert [r["beta"] for r in regions] == sorted(r["beta"] for r in regions)
    assert all(r["verified"] and r["g"] <= 0 and len(r["z"]) == 3 for r in regions)
    with h5py.File(fout, "r") as fh:
        g = fh["falsify"]
        assert g.attrs["verified"] and g["states"].shape == (261, 3)
        assert np.linalg.norm(g["z"][()]) == pytest.approx(res["beta"], rel=1e-5)
        assert g["regions_z"].shape == (len(regions), 3) and g["regions_x0"].shape == (len(regions), 3)
        assert np.allclose(g["regions_beta"][()], [r["beta"] for r in regions])
        assert g["regions_verified"][()].all() and g.attrs["evaluated"] == res["evaluated"]


@pytest.mark.slow
def test_falsify_text_names_each_region(reaching_config, capsys):
    argv = ["falsify", str(reaching_config), "--spec", "t_reach>11.5", *SMALL_SEARCH]
    assert _run([*argv, "--no-progress"]) == 0
    out = capsys.readouterr().out
    assert "most likely failure: beta = |z*| = " in out and "(verified)" in out
    assert "distinct failure region(s)" in out and "  region 1: beta = " in out
    assert "verified by the plain rollout" in out


def test_falsify_reports_a_failing_nominal(tiny_config, capsys):
    """t_reach > 0.5 s on a 3-second horizon (the nominal reaches after about 8.7 s): the
    nominal start itself fails, β = 0."""
    argv = ["falsify", str(tiny_config), "--spec", "t_reach>0.5"]
    assert _run([*argv, "--json"]) == 0
    res = json.loads(capsys.readouterr().out)
    assert res["nominal_fails"] is True and res["beta"] == 0.0 and res["verified"] is True
    assert res["rollouts"] == 1 and "nominal" in res["warning"] and len(res["regions"]) == 1
    assert _run([*argv, "--no-progress"]) == 0
    out = capsys.readouterr().out
    assert "the nominal (z = 0) fails t_reach>0.5: beta = 0" in out and "warning: " in out
