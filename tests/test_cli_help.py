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


def _commands():
    from dubins_jax.cli import build_parser

    parser = build_parser()
    (sub,) = (a for a in parser._actions if a.dest == "command")
    return parser, list(sub.choices)


def test_the_bare_calls_description_names_every_command_the_parser_has(capsys):
    parser, commands = _commands()
    assert set(COMMANDS) < set(commands)  # tune, falsify, failure too
    _, out, _ = _exit_and_output(capsys, [])
    described = re.sub(r"\s+", " ", out.split("options:")[0])
    assert f"`dubins-jax {' | '.join(commands)}`" in described, described
    assert parser.description in re.sub(r"\s+", " ", parser.format_help())


# flags every command that has them shares, described once on the reference page, not in a guide
_MACHINERY = {"-h", "--help", "--no-progress", "--cache-dir", "--no-cache", "--coordinator", "--num-processes"}
_MACHINERY |= {"--process-id", "--cells", "--coordinator-timeout"}  # the cluster guide's


@pytest.mark.parametrize("command", ["study", "sweep"])
def test_the_studies_guides_usage_lines_list_every_flag(command):
    """The `- `study CONFIG.toml ...`` and `- `sweep ...`` lines of the studies guide name every
    flag the parser has (but the shared machinery's)."""
    from pathlib import Path

    parser, _ = _commands()
    (sub,) = (a for a in parser._actions if a.dest == "command")
    flags = {o for a in sub.choices[command]._actions for o in a.option_strings if o.startswith("--")} - _MACHINERY
    guide = (Path(__file__).resolve().parents[1] / "docs" / "guides" / "studies.md").read_text()
    line = re.search(rf"^- `{command} CONFIG\.toml ([^`]*)`", guide, re.M)
    assert line, f"the studies guide lost its {command} usage line"
    assert flags <= set(re.findall(r"--[a-z-]+", line.group(1))), sorted(
        flags - set(re.findall(r"--[a-z-]+", line.group(1)))
    )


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
