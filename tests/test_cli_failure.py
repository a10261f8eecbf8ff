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


def test_failure_says_whether_to_trust_it(tiny_config, tmp_path, capsys):
    """The default method is auto; every answer carries trusted and diagnostics (JSON, file,
    text); a single subset run is never trusted, and --strict then exits 3."""
    out = tmp_path / "a.h5"
    args = ["failure", str(tiny_config), "--spec", "t_reach>2.0", "--budget", "6000", "--json", "--out", str(out)]
    assert _run(args) == 0
    res = json.loads(capsys.readouterr().out)
    assert res["method"] == "auto" and isinstance(res["trusted"], bool) and isinstance(res["diagnostics"], list)
    # the nominal of this config fails (p near 1): the screen sends auto to plain sampling
    assert set(res["stages"]) == {"screen", "mc"} and res["trusted"]
    assert res["ci"][0] <= res["p"] <= res["ci"][1]
    with h5py.File(out, "r") as fh:
        assert fh["failure"].attrs["trusted"] == res["trusted"]
        assert json.loads(fh["failure"].attrs["diagnostics"]) == res["diagnostics"]
        assert set(fh["failure/stages"]) == {"screen", "mc"}
    assert _run(["plot", str(out)]) == 0  # the stages' estimates, from the file alone
    assert (tmp_path / "a_figures" / "estimates.png").stat().st_size > 0
    one = [
        "failure",
        str(tiny_config),
        "--spec",
        "t_reach>2.0",
        "--method",
        "subset",
        "--runs",
        "1",
        "--budget",
        "3000",
    ]
    assert _run(one) == 0
    assert "UNTRUSTED" in capsys.readouterr().out
    assert _run([*one, "--strict"]) == 3
    capsys.readouterr()
    four = ["failure", str(tiny_config), "--spec", "t_reach>2.0", "--method", "subset", "--budget", "4000"]
    assert _run(four) == 0
    text = capsys.readouterr().out
    assert "subset runs: p = " in text and "CoV Au–Beck" in text and "spread statistic" in text
    assert _run([*four, "--json"]) == 0
    assert len(json.loads(capsys.readouterr().out)["run_p"]) == 4
    capsys.readouterr()
    assert _run([*one, "--strict", "--json"]) == 3
    assert json.loads(capsys.readouterr().out)["trusted"] is False


@pytest.mark.parametrize(
    "extra, needle",
    [
        (["--budget", "1000"], "--budget = 1000: must be at least 5000 for --method auto"),
        (["--method", "mc", "--runs", "3"], "--runs = 3: only --method auto and subset take it"),
        (["--runs", "0"], "--runs"),
    ],
)
def test_failure_refuses_budgets_and_runs_it_cannot_use(tiny_config, tmp_path, capsys, extra, needle):
    out = tmp_path / "no.h5"
    assert _run(["failure", str(tiny_config), "--spec", "t_reach>2.0", "--out", str(out), *extra]) == 2
    err = capsys.readouterr().err
    assert needle in err and len(err.strip().splitlines()) == 1
    assert not out.exists()
