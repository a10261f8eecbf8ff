"""`dubins-jax falsify`: the JSON report and the results file of a verified design point."""

import json

import h5py
import numpy as np
import pytest
from helpers import _run

from dubins_jax.rare_events.falsify import normal_sf


@pytest.mark.slow
def test_falsify_json_and_file(tiny_config, tmp_path, capsys):
    fout = tmp_path / "z.h5"
    assert (
        _run(
            [
                "falsify",
                str(tiny_config),
                "--spec",
                "t_reach>2.0",
                "--restarts",
                "2",
                "--steps",
                "30",
                "--json",
                "--out",
                str(fout),
            ]
        )
        == 0
    )
    res = json.loads(capsys.readouterr().out)
    assert set(res) >= {"beta", "form_p", "verified", "x0", "rollouts"}
    assert res["verified"] is True and res["beta"] > 0 and len(res["x0"]) == 3
    assert res["form_p"] == pytest.approx(normal_sf(res["beta"]))
    with h5py.File(fout, "r") as fh:
        g = fh["falsify"]
        assert g.attrs["verified"] and g["states"].shape == (61, 3)
        assert np.linalg.norm(g["z"][()]) == pytest.approx(res["beta"], rel=1e-5)
