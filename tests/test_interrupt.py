"""Ctrl-C at any moment of a command-line run is one line and exit status 130,
including the first seconds, while Python is still importing JAX (before `cli.main` runs)."""
import os
import signal
import subprocess
import sys
import time

import numpy as np
import pytest

DUBINS_JAX = os.path.join(os.path.dirname(sys.executable), "dubins-jax")


# A shell's background job (and so a test run started with `&`) ignores SIGINT, and a child
# inherits that: the command would rightly go on ignoring it.  Ctrl-C at a terminal reaches a
# process whose SIGINT is the default, which is what these tests are about, so the command is
# exec'd from a tiny Python that first sets it to the default (kept across exec; a preexec_fn
# would make subprocess fork this multithreaded, JAX-importing process).
_EXEC_WITH_DEFAULT_SIGINT = ("import os, signal, sys; signal.signal(signal.SIGINT, signal.SIG_DFL); "
                             "os.execv(sys.argv[1], sys.argv[1:])")


def _interrupt(cmd, when, cwd):
    p = subprocess.Popen([sys.executable, "-c", _EXEC_WITH_DEFAULT_SIGINT, *cmd], cwd=cwd,
                         stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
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
    # 32 starts, and the signal 50 ms after the lock appears: with the plan's programs already in
    # the compilation cache (from another test), 2 starts and 0.3 s let the plan finish first
    starts = np.array([[10.0, 1.0, 2.9], [-6.0, 4.0, 0.3]])
    np.save(tmp_path / "s.npy", np.tile(starts, (16, 1)) + np.arange(32)[:, None] * [0.1, 0.0, 0.0])
    lock = tmp_path / ".p.h5.lock"

    def when_locked(p):
        t0 = time.time()
        while not lock.exists() and p.poll() is None and time.time() - t0 < 100:
            time.sleep(0.01)
        time.sleep(0.05)
    code, err = _interrupt([sys.executable, "-m", "dubins_jax", "plan", "--starts", "s.npy", "--out", "p.h5"],
                           when_locked, tmp_path)
    assert code == 130, (code, err)
    assert err.strip().startswith("dubins-jax: interrupted;") and len(err.strip().splitlines()) == 1, err
    assert sorted(os.listdir(tmp_path)) == ["s.npy"]


def test_importing_the_package_installs_no_signal_handler():
    """Only the command line handles Ctrl-C its own way: a program that imports dubins_jax
    (its names, the cli package included) keeps Python's default SIGINT handler."""
    script = ("import signal, sys\n"
              "import dubins_jax\n"
              "assert 'jax' not in sys.modules, 'import dubins_jax imported jax'\n"
              "import dubins_jax.cli\n"
              "dubins_jax.Vehicle, dubins_jax.__version__\n"
              "handler = signal.getsignal(signal.SIGINT)\n"
              "assert handler is signal.default_int_handler, handler\n"
              "print('default')\n")
    r = subprocess.run([sys.executable, "-c", _EXEC_WITH_DEFAULT_SIGINT, sys.executable, "-c", script],
                       capture_output=True, text=True, timeout=120)
    assert r.returncode == 0 and r.stdout.strip() == "default", r.stdout + r.stderr
