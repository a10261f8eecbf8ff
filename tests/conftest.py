"""Shared fixtures, and one compilation cache for the whole test run.

Most of the suite's time is XLA compilation, and the command-line tests compile the same
programs again in each subprocess they start.  JAX's persistent compilation cache (and the
package's own, `DUBINS_JAX_CACHE_DIR`) is pointed at one folder for the whole run, through
environment variables set before jax is imported, so that this process and every subprocess
it starts share it.  The folder is new for each run and removed at its end, so a run starts
from a cold cache and tests never read or write a user's ~/.cache; set
DUBINS_JAX_TEST_CACHE_DIR to a folder of your own to keep a warm cache between runs.
"""
import os
import shutil
import tempfile

_KEEP_CACHE = bool(os.environ.get("DUBINS_JAX_TEST_CACHE_DIR"))
CACHE_DIR = os.environ.get("DUBINS_JAX_TEST_CACHE_DIR") or tempfile.mkdtemp(prefix="dubins-jax-test-cache-")
os.environ.update({
    "JAX_ENABLE_COMPILATION_CACHE": "true",
    "JAX_COMPILATION_CACHE_DIR": CACHE_DIR,
    # cache every program, however quick to compile or small: the many small ones add up
    "JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS": "0",
    "JAX_PERSISTENT_CACHE_MIN_ENTRY_SIZE_BYTES": "-1",
    "DUBINS_JAX_CACHE_DIR": CACHE_DIR,
})
# One CPU device everywhere (the API's default) unless the caller chose a count: without
# it the CLI would ask for one device per core in its subprocesses, and those programs,
# compiled for another device count under other XLA_FLAGS, would share nothing with this
# process's.  The tests about devices set the count themselves.
if "xla_force_host_platform_device_count" not in os.environ.get("XLA_FLAGS", ""):
    os.environ["XLA_FLAGS"] = (os.environ.get("XLA_FLAGS", "") + " --xla_force_host_platform_device_count=1").strip()

import jax  # noqa: E402  (after the environment above, which jax reads on import)
import numpy as np  # noqa: E402
import pytest  # noqa: E402

# In case a plugin imported jax before this file: the same settings, for this process.
jax.config.update("jax_enable_compilation_cache", True)
jax.config.update("jax_compilation_cache_dir", CACHE_DIR)
jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.0)
jax.config.update("jax_persistent_cache_min_entry_size_bytes", -1)

from dubins_jax import Orbit, Vehicle  # noqa: E402


def pytest_unconfigure(config):
    if not _KEEP_CACHE:
        shutil.rmtree(CACHE_DIR, ignore_errors=True)


PAPER_X0 = (10.0, 1.0, np.pi - 0.2)
EXACT_TIME = 8.6895  # exact minimum time to join C from PAPER_X0 (r = R = 2, v = 1)


@pytest.fixture
def x64():
    """Run a test in float64."""
    with jax.enable_x64(True):
        yield


@pytest.fixture
def paper_model():
    return Vehicle(1.0, 2.0), Orbit((0.0, 0.0), 2.0)


@pytest.fixture(scope="session")
def paper_plan():
    """The shooting plan from the paper's start (computed once per session)."""
    from dubins_jax.config import Config
    from dubins_jax.study import nominal_plan
    return nominal_plan(Config())


def rk4(f, s, u, dt, substeps):
    """Classical RK4 with `substeps` equal steps over dt (a `fori_loop`, so that a caller
    can jit it once rather than dispatch 4·substeps evaluations of f one op at a time)."""
    h = dt / substeps

    def one(_, s):
        k1 = f(s, u)
        k2 = f(s + 0.5 * h * k1, u)
        k3 = f(s + 0.5 * h * k2, u)
        k4 = f(s + h * k3, u)
        return s + h / 6.0 * (k1 + 2 * k2 + 2 * k3 + k4)
    return jax.lax.fori_loop(0, substeps, one, s)
