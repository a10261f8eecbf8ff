"""`dubins-jax failure`: the JSON report and the results file, and no overwriting."""

import json

import h5py
import pytest
from helpers import _run


def test_failure_json_and_file(tiny_config, tmp_path, capsys):
    out = tmp_path / "f.h5"
    assert (
        _run(
            [
                "failure",
                str(tiny_config),
                "--spec",
                "t_reach>2.0",
                "--method",
                "mc",
                "--budget",
                "256",
                "--json",
                "--out",
                str(out),
            ]
        )
        == 0
    )
    res = json.loads(capsys.readouterr().out)
    assert set(res) >= {"p", "ci", "cov", "rollouts", "method"}
    assert res["method"] == "mc" and res["rollouts"] == 256
    with h5py.File(out, "r") as fh:
        assert fh.attrs["kind"] == "failure"
        assert fh["failure"].attrs["p"] == pytest.approx(res["p"])
        assert fh["failure"].attrs["rollouts"] == 256
    # no overwriting without --force
    assert (
        _run(
            [
                "failure",
                str(tiny_config),
                "--spec",
                "t_reach>2.0",
                "--method",
                "mc",
                "--budget",
                "256",
                "--out",
                str(out),
            ]
        )
        == 2
    )
    assert "--force" in capsys.readouterr().err
