"""A user's controller ('module:attribute') goes wherever a built-in's name goes: `falsify`,
`failure` and `tune` run it with the config's `[gains.NAME]`, record it under the name a
study's results group has, and `plot` draws their files.

Known answers: with k = 0.4 the README's heading law does not capture from the nominal start,
with its default k = 1.5 it does; so a run whose nominal fails ran the config's gain.
"""

import json
import sys

import h5py
import pytest
from helpers import _run

MODULE = "cli_user_ctl"  # a name no other test imports, so sys.modules holds this file's module

SOURCE = """
from typing import NamedTuple
import jax.numpy as jnp
import dubins_jax as dj

class Gains(NamedTuple):
    k: float = 1.5

def act(gains, obs, carry):
    x, y, th = obs.state
    cx, cy = obs.orbit.center
    rho = jnp.hypot(x - cx, y - cy)
    desired = jnp.arctan2(y - cy, x - cx) + jnp.pi / 2 + jnp.arctan(gains.k * (rho - obs.orbit.radius))
    return -gains.k * dj.wrap_angle(th - desired), carry

heading_p = dj.Controller(act=act, gains=Gains(), init=lambda: (), uses_reference=False)
"""

SPEC = f"{MODULE}:heading_p"
FALSIFY = ["--restarts", "2", "--steps", "3", "--screen", "16", "--refine", "0"]


@pytest.fixture(scope="module")
def user_config(tmp_path_factory):
    """A folder with the user's module and a config whose first controller is it, k = 0.4."""
    folder = tmp_path_factory.mktemp("user_ctl")
    (folder / f"{MODULE}.py").write_text(SOURCE)
    cfg = folder / "u.toml"
    cfg.write_text(f'samples = 32\nhorizon = 15.0\ncontrollers = ["{SPEC}", "clf"]\n\n[gains.heading_p]\nk = 0.4\n')
    yield cfg
    sys.modules.pop(MODULE, None)


def _identity(path):
    """(controller attr, identity's controller, config's controllers, config's gains) of a file."""
    with h5py.File(path, "r") as fh:
        cfg = json.loads(fh.attrs["config"])
        return str(fh.attrs["controller"]), json.loads(fh.attrs["identity"])["controller"], cfg["controllers"], cfg


def _as_a_study_names_it(user_config, tmp_path, path):
    """The file names the controller as a study's results group, with the config's entry and gain."""
    assert _run(["study", str(user_config), "--out", str(tmp_path / "s.h5"), "--no-progress"]) == 0
    with h5py.File(tmp_path / "s.h5", "r") as fh:
        assert "heading_p" in fh and json.loads(fh.attrs["config"])["controllers"][0] == SPEC
    attr, ident, controllers, cfg = _identity(path)
    assert attr == ident == "heading_p"
    assert controllers == [SPEC] and cfg["gains"]["heading_p"] == {"k": 0.4}


def test_falsify_takes_the_configs_user_controller_with_its_gains(user_config, tmp_path, capsys):
    out = tmp_path / "f.h5"
    assert _run(["falsify", str(user_config), "--spec", "not_captured", *FALSIFY, "--json", "--out", str(out)]) == 0
    res = json.loads(capsys.readouterr().out)
    assert res["controller"] == "heading_p" and res["nominal_fails"] is True  # k = 0.4, not the default
    _as_a_study_names_it(user_config, tmp_path, out)
    assert _run(["plot", str(out), "--out", str(tmp_path / "fig"), "--dpi", "30"]) == 0
    assert list((tmp_path / "fig").iterdir())


def test_failure_takes_a_user_controller_by_flag(user_config, tmp_path, capsys):
    out = tmp_path / "p.h5"
    argv = ["failure", str(user_config), "--spec", "not_captured", "--controller", SPEC, "--method", "mc"]
    assert _run([*argv, "--budget", "200", "--json", "--out", str(out)]) == 0
    res = json.loads(capsys.readouterr().out)
    assert res["controller"] == "heading_p" and res["p"] == 1.0  # k = 0.4 captures from no start
    _as_a_study_names_it(user_config, tmp_path, out)
    capsys.readouterr()
    # with its default gain it captures from some starts: the run above used the config's
    assert _run([*argv, "--budget", "200", "--json", "--set", "gains.heading_p.k=1.5"]) == 0
    assert json.loads(capsys.readouterr().out)["p"] < 0.5
    assert _run(["plot", str(out), "--out", str(tmp_path / "fig"), "--dpi", "30"]) == 0


# slow: a whole tune run; failure and falsify check the same recording in the default run
@pytest.mark.slow
def test_tune_records_a_user_controller_as_a_study_does(user_config, tmp_path, capsys):
    out = tmp_path / "t.h5"
    argv = ["tune", str(user_config), "--controller", SPEC, "--params", "gains.heading_p.k"]
    assert _run([*argv, "--budget", "64", "--batch", "16", "--json", "--out", str(out), "--no-progress"]) == 0
    capsys.readouterr()
    _as_a_study_names_it(user_config, tmp_path, out)
    assert _run(["plot", str(out), "--out", str(tmp_path / "fig"), "--dpi", "30"]) == 0
    assert list((tmp_path / "fig").iterdir())


@pytest.mark.parametrize("command", ["falsify", "failure"])
@pytest.mark.parametrize(
    ("controller", "says"),
    [
        ("nope", "or a user controller 'module:attribute'"),
        ("no_such_module_xyz:ctl", "no module named 'no_such_module_xyz'"),
        (f"{MODULE}:nothing", "has no attribute 'nothing'"),
    ],
)
def test_a_controller_that_cannot_be_found_is_one_line_exit_2_nothing_written(
    user_config, tmp_path, capsys, command, controller, says
):
    out = tmp_path / "x.h5"
    argv = [command, str(user_config), "--spec", "not_captured", "--controller", controller, "--out", str(out)]
    assert _run(argv) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and says in err[0] and not out.exists()


def test_falsify_takes_a_user_controller_whose_default_gains_are_arrays(tmp_path, capsys, monkeypatch):
    """Gains of JAX arrays (a study runs them) are not hashed as a static setting."""
    name = "cli_user_ctl_arrays"
    (tmp_path / f"{name}.py").write_text(SOURCE.replace("gains=Gains()", "gains=Gains(jnp.asarray(1.5))"))
    cfg = tmp_path / "a.toml"
    cfg.write_text(f'horizon = 3.0\ncontrollers = ["{name}:heading_p"]\n')
    monkeypatch.delitem(sys.modules, name, raising=False)
    try:
        assert _run(["falsify", str(cfg), "--spec", "not_reached", *FALSIFY, "--json"]) == 0
        assert json.loads(capsys.readouterr().out)["controller"] == "heading_p"
    finally:
        sys.modules.pop(name, None)
