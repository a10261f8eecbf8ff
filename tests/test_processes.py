"""Multi-process runs: `--coordinator HOST:PORT --num-processes N --process-id I`
(or DUBINS_JAX_COORDINATOR, DUBINS_JAX_NUM_PROCESSES, DUBINS_JAX_PROCESS_ID) start
`jax.distributed` with gloo CPU collectives; process 0 alone writes.

The two-process runs are `slow` (each process compiles for a two-device mesh and the
processes connect through gloo: about a minute on a loaded 2-core machine). They use the
stand-in planner of test_sweep_cells (`STAND_IN`), and compare files as it does: dataset
for dataset bitwise, attribute for attribute, but for the run's own root attributes.
"""
import os
import socket
import subprocess
import sys

import h5py
import pytest

from dubins_jax.cli import main
from test_sweep_cells import STAND_IN, TINY, assert_equal_files


def run(argv, capsys):
    try:
        code = main([str(a) for a in argv])
    except SystemExit as exc:
        code = exc.code
    out, err = capsys.readouterr()
    return code, err.strip().splitlines(), out


@pytest.mark.parametrize("flags, env, words", [
    (["--coordinator", "localhost:1234"], {}, "--num-processes, --process-id: missing"),
    (["--coordinator", "localhost", "--num-processes", "2", "--process-id", "0"], {}, "expected HOST:PORT"),
    (["--coordinator", "h:99999", "--num-processes", "2", "--process-id", "0"], {}, "port in [1, 65535]"),
    (["--coordinator", "h:1234", "--num-processes", "2", "--process-id", "2"], {}, "--process-id = '2'"),
    (["--coordinator", "h:1234", "--process-id", "0"], {"DUBINS_JAX_NUM_PROCESSES": "0"},
     "$DUBINS_JAX_NUM_PROCESSES = '0'"),
    ([], {"DUBINS_JAX_PROCESS_ID": "1"}, "--coordinator, --num-processes: missing"),
])
@pytest.mark.parametrize("command", [["study"], ["sweep", "--grid", "seed=0,1"]])
def test_bad_process_settings_get_one_line_and_exit_2(tmp_path, capsys, monkeypatch, command, flags, env, words):
    for var, value in env.items():
        monkeypatch.setenv(var, value)
    cfg = tmp_path / "c.toml"
    cfg.write_text(TINY)
    code, err, _ = run([command[0], cfg, *command[1:], "--out", tmp_path / "o.h5", *flags], capsys)
    assert code == 2 and len(err) == 1 and words in err[0], err
    assert sorted(p.name for p in tmp_path.iterdir()) == ["c.toml"]


def _free_port():
    with socket.socket() as s:
        s.bind(("localhost", 0))
        return s.getsockname()[1]


@pytest.mark.slow
@pytest.mark.parametrize("command", [["study"], ["sweep", "--grid", "seed=0,1"]])
def test_two_processes_write_the_file_of_one(tmp_path, command):
    cfg = tmp_path / "c.toml"
    cfg.write_text(TINY)
    script = tmp_path / "stand_in.py"
    script.write_text(STAND_IN)
    argv = [sys.executable, str(script), command[0], str(cfg), *command[1:], "--no-progress"]
    one = subprocess.run([*argv, "--out", str(tmp_path / "one.h5")], capture_output=True, text=True, timeout=600)
    assert one.returncode == 0, one.stderr
    port = _free_port()
    # process 0 from the flags, process 1 from the environment
    procs = [subprocess.Popen([*argv, "--out", str(tmp_path / "two.h5"), "--coordinator", f"localhost:{port}",
                               "--num-processes", "2", "--process-id", "0"],
                              stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True),
             subprocess.Popen([*argv, "--out", str(tmp_path / "two.h5")], stdout=subprocess.PIPE,
                              stderr=subprocess.PIPE, text=True,
                              env={**os.environ, "DUBINS_JAX_COORDINATOR": f"localhost:{port}",
                                   "DUBINS_JAX_NUM_PROCESSES": "2", "DUBINS_JAX_PROCESS_ID": "1"})]
    outs = [p.communicate(timeout=600) for p in procs]
    for p, (_, stderr) in zip(procs, outs):
        assert p.returncode == 0, stderr
    assert "wrote" in outs[0][0] and "wrote" not in outs[1][0]  # process 0 alone writes
    assert_equal_files(tmp_path / "one.h5", tmp_path / "two.h5")
    with h5py.File(tmp_path / "two.h5") as fh:
        assert fh.attrs["process_count"] == 2 and fh.attrs["device_count"] == 2
    # process 1 wrote nothing: no partial, lock or work folder of its own is left
    assert sorted(p.name for p in tmp_path.iterdir()) == ["c.toml", "one.h5", "stand_in.py", "two.h5"]
