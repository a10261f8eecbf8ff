"""What the command line says about itself: --version, a bare call, the help of each flag."""

import re
import subprocess
import sys

import pytest

import dubins_jax
from dubins_jax.cli import main
from dubins_jax.study import DEFAULT_CHUNK

COMMANDS = ("reproduce", "study", "sweep", "plan", "bench", "plot")


def _exit_and_output(capsys, argv):
    with pytest.raises(SystemExit) as exc:
        main(argv)
    out, err = capsys.readouterr()
    return exc.value.code, out, err


def _help(capsys, command):
    code, out, _ = _exit_and_output(capsys, [command, "--help"])
    assert code == 0
    return re.sub(r"\s+", " ", out)  # argparse wraps lines wherever the terminal is narrow


def test_version_prints_the_package_version(capsys):
    code, out, _ = _exit_and_output(capsys, ["--version"])
    assert code == 0
    assert out.strip() == f"dubins-jax {dubins_jax.__version__}"


def test_version_from_the_installed_entry_point():
    proc = subprocess.run(
        [sys.executable, "-m", "dubins_jax", "--version"], capture_output=True, text=True, timeout=120
    )
    assert proc.returncode == 0, proc.stderr
    assert proc.stdout.strip() == f"dubins-jax {dubins_jax.__version__}"


def test_a_bare_call_prints_the_version_and_every_command_not_an_error(capsys):
    code, out, err = _exit_and_output(capsys, [])
    assert code == 0 and err == ""
    assert out.splitlines()[0] == f"dubins-jax {dubins_jax.__version__}"
    for name in COMMANDS:
        assert re.search(rf"^\s+{name}\b", out, re.M), (name, out)
    assert "error" not in out


@pytest.mark.parametrize("command", ["reproduce", "study", "sweep"])
def test_help_says_set_may_be_repeated(capsys, command):
    text = _help(capsys, command)
    assert re.search(r"--set KEY=VALUE [^-]*repeat", text), text


def test_help_says_grid_may_be_repeated(capsys):
    text = _help(capsys, "sweep")
    assert re.search(r"--grid KEY=V1,V2,\.\.\. [^-]*repeat", text), text


@pytest.mark.parametrize("command", ["study", "sweep"])
def test_help_shows_the_chunk_default(capsys, command):
    text = _help(capsys, command)
    assert f"(default {DEFAULT_CHUNK}," in text, text
