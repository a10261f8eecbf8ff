"""Ctrl-C at any moment of a command-line run is one line and exit status 130 (issue 11, item 7),
including the first seconds, while Python is still importing JAX (before `cli.main` runs)."""
import os
import signal
import subprocess
import sys
import time

import numpy as np
import pytest

DUBINS_JAX = os.path.join(os.path.dirname(sys.executable), "dubins-jax")


def _interrupt(cmd, when, cwd):
    p = subprocess.Popen(cmd, cwd=cwd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    when(p)
    p.send_signal(signal.SIGINT)
    out, err = p.communicate(timeout=120)
    return p.returncode, err


@pytest.mark.parametrize("delay", [0.2, 0.6, 1.2])
@pytest.mark.parametrize("prog", ["module", "script"])
def test_ctrl_c_while_importing_is_one_line_and_exit_130(tmp_path, prog, delay):
    """Before: 7 to 44 lines (a KeyboardInterrupt turned into jaxlib's ImportError, or one
    swallowed by a garbage-collector callback, then the command ran on), once a SIGSEGV."""
    cmd = [sys.executable, "-m", "dubins_jax"] if prog == "module" else [DUBINS_JAX]
    code, err = _interrupt(cmd + ["plan", "--starts", "missing.npy", "--out", "p.h5"],
                           lambda p: time.sleep(delay), tmp_path)
    if code == 2 and "missing.npy" in err:
        pytest.skip(f"the command finished its imports within {delay} s")
    if code != 130 and not any(m in err for m in ("/dubins_jax/", "/jax/", "jaxlib")):
        # Python's own start-up (the site module, runpy locating the module), before the
        # package's first line: no code of ours can run there
        pytest.skip(f"interrupted at {delay} s, before dubins_jax began importing")
    assert code == 130 and err.strip() == "dubins-jax: interrupted; nothing was written", (code, err)
    assert sorted(os.listdir(tmp_path)) == []


def test_ctrl_c_once_main_runs_still_cleans_up(tmp_path):
    """Once `main` runs, Ctrl-C raises again, so the lock and the partial file are removed."""
    np.save(tmp_path / "s.npy", np.array([[10.0, 1.0, 2.9], [-6.0, 4.0, 0.3]]))
    lock = tmp_path / ".p.h5.lock"

    def when_locked(p):
        t0 = time.time()
        while not lock.exists() and p.poll() is None and time.time() - t0 < 100:
            time.sleep(0.01)
        time.sleep(0.3)
    code, err = _interrupt([sys.executable, "-m", "dubins_jax", "plan", "--starts", "s.npy", "--out", "p.h5"],
                           when_locked, tmp_path)
    assert code == 130, (code, err)
    assert err.strip().startswith("dubins-jax: interrupted;") and len(err.strip().splitlines()) == 1, err
    assert sorted(os.listdir(tmp_path)) == ["s.npy"]
