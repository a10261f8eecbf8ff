"""Shared fixtures, and one compilation cache for the whole test run.

Most of the suite's time is XLA compilation, and the command-line tests compile the same
programs again in each subprocess they start.  JAX's persistent compilation cache (and the
package's own, `DUBINS_JAX_CACHE_DIR`) is pointed at one folder for the whole run, through
environment variables set before jax is imported, so that this process and every subprocess
it starts share it.  The folder is new for each run and removed at its end, so a run starts
from a cold cache and tests never read or write a user's ~/.cache; set
DUBINS_JAX_TEST_CACHE_DIR to a folder of your own to keep a warm cache between runs.

The tests run in two pytest-xdist workers (`-n 2` in pyproject.toml's addopts).  The process
that starts them makes the folder and names it in `_DUBINS_JAX_TEST_RUN_CACHE`, which the
workers inherit, so both workers and their subprocesses share one cache, and only that first
process removes it.  JAX writes a cache entry in place (no temporary name and rename), so a
process reading an entry that another is still writing would read it cut short (a warning and a
second compilation); a size limit turns on JAX's own file lock around every read and write of
the cache (it needs the `filelock` package, a test extra), which makes the sharing safe.
"""

import os
import shutil
import signal
import subprocess
import sys
import tempfile

_RUN_CACHE = "_DUBINS_JAX_TEST_RUN_CACHE"  # the folder of this run, made by its first process
_KEEP_CACHE = bool(os.environ.get("DUBINS_JAX_TEST_CACHE_DIR"))
_OWN_CACHE = not _KEEP_CACHE and not (os.environ.get("PYTEST_XDIST_WORKER") and os.environ.get(_RUN_CACHE))
if _KEEP_CACHE:
    CACHE_DIR = os.environ["DUBINS_JAX_TEST_CACHE_DIR"]
elif _OWN_CACHE:
    CACHE_DIR = tempfile.mkdtemp(prefix="dubins-jax-test-cache-")
    os.environ[_RUN_CACHE] = CACHE_DIR  # for the xdist workers, started after this file is read
else:
    CACHE_DIR = os.environ[_RUN_CACHE]
try:
    import filelock  # noqa: F401  (JAX's cache locks with it once a size limit is set)

    _LOCKED = {"JAX_COMPILATION_CACHE_MAX_SIZE": str(256 * 2**30)}  # a bound never reached: the lock is the point
except ImportError:
    _LOCKED = {}
os.environ.update(
    {
        "JAX_ENABLE_COMPILATION_CACHE": "true",
        "JAX_COMPILATION_CACHE_DIR": CACHE_DIR,
        # cache every program, however quick to compile or small: the many small ones add up
        "JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS": "0",
        "JAX_PERSISTENT_CACHE_MIN_ENTRY_SIZE_BYTES": "-1",
        "DUBINS_JAX_CACHE_DIR": CACHE_DIR,
        **_LOCKED,
    }
)
# One CPU device everywhere (the API's default) unless the caller chose a count: without
# it the CLI would ask for one device per core in its subprocesses, and those programs,
# compiled for another device count under other XLA_FLAGS, would share nothing with this
# process's.  The tests about devices set the count themselves.
# Most of the suite's time is XLA compiling small programs that then run for milliseconds, so
# the tests (and the subprocesses they start, which inherit XLA_FLAGS) compile cheaply:
#  - LLVM's cheap pipeline (O0): 30% less CPU for tests/test_rollout.py;
#  - XLA's older CPU emitters (`--xla_cpu_use_fusion_emitters=false`), a third of the compile
#    time of each rollout program and a third of the suite's CPU.  Two programs built
#    differently can round differently in this mode where the default one does not: the
#    z-space rollout's control cost came out one ulp from the keyed rollout's.  The tests that
#    compare such programs bit for bit are marked `fusion_emitters` and run (in a subprocess of
#    their own) with XLA's default emitters, as users run;
#  - LLVM's module compiled whole (`--xla_cpu_parallel_codegen_split_count=1`, not split into
#    up to 32 parts compiled in parallel): 28% less CPU per rollout program (0.26 s against
#    0.36 s for mclf), since each part builds its own LLVM target machine, and the two test
#    workers keep both cores busy anyway.  It changes how the module is partitioned, not what
#    a test sees: every test passes with and without it.
# These two flags are used only on the jaxlib versions they were measured on (an XLA that no
# longer knows a flag aborts).
# Results are still compared only between programs compiled alike (no test compares against a
# timing or against a bitwise value from a differently compiled run); set
# DUBINS_JAX_TEST_FULL_OPT=1 to test with XLA's default pipeline and emitters throughout.
_FULL_OPT = bool(os.environ.get("DUBINS_JAX_TEST_FULL_OPT"))
_FUSION_EMITTERS_ENV = "DUBINS_JAX_TEST_FUSION_EMITTERS"  # set: this process keeps XLA's default emitters
_OLD_EMITTERS = "--xla_cpu_use_fusion_emitters=false"


def _measured_jaxlib():
    """Whether this jaxlib is one the older emitters' and the split count's flags were
    measured on (0.10.x)."""
    from importlib.metadata import PackageNotFoundError, version

    try:
        return version("jaxlib").split(".")[:2] == ["0", "10"]
    except PackageNotFoundError:
        return False


def _add_flag(flag):
    if flag.split("=")[0] not in os.environ.get("XLA_FLAGS", ""):
        os.environ["XLA_FLAGS"] = (os.environ.get("XLA_FLAGS", "") + " " + flag).strip()


if not _FULL_OPT:
    for flag in ("--xla_backend_optimization_level=0", "--xla_llvm_disable_expensive_passes=true"):
        _add_flag(flag)
_MEASURED = not _FULL_OPT and _measured_jaxlib()
OLD_EMITTERS = _MEASURED and not os.environ.get(_FUSION_EMITTERS_ENV)
if OLD_EMITTERS:
    _add_flag(_OLD_EMITTERS)
if _MEASURED:
    _add_flag("--xla_cpu_parallel_codegen_split_count=1")
_add_flag("--xla_force_host_platform_device_count=1")

import numpy as np  # noqa: E402
import pytest  # noqa: E402

# jax reads the environment above when it is first imported, by a test module.  This file does
# not import it: the process that starts the xdist workers runs no test, and importing jax
# there (2-3 s) would delay the workers' start.  In case a plugin imported jax before this
# file: the same settings, for this process.
if "jax" in sys.modules:
    import jax

    jax.config.update("jax_enable_compilation_cache", True)
    jax.config.update("jax_compilation_cache_dir", CACHE_DIR)
    jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.0)
    jax.config.update("jax_persistent_cache_min_entry_size_bytes", -1)
    if _LOCKED:
        jax.config.update("jax_compilation_cache_max_size", int(_LOCKED["JAX_COMPILATION_CACHE_MAX_SIZE"]))


# The test files whose tests take longest (a minute or more each, most of it compiling for
# device counts or processes of their own), started first so that neither worker is left with
# one at the end.  A scheduling hint only: a name that no longer matches changes the order,
# nothing else.
# test_study.py comes second: its study with every disturbance on compiles the programs that
# test_device_invariance.py's last test then finds in the run's cache.
_LONG_FIRST = (
    "test_device_invariance.py",
    "test_study.py",
    "test_disturbances.py",
    "test_rollout.py",
    "test_cli_machinery.py",
    "test_cli_bench.py",
    "test_cli_sweep_cells.py",
    "test_cli_reproduce.py",
    "test_controllers.py",
    "test_docs.py",
    "test_doctests.py",
    "test_compile_cache.py",
    "test_cli_plan.py",
)


def pytest_collection_modifyitems(config, items):
    """The longest files first.  pyproject.toml's addopts send each file whole to one xdist
    worker (`--dist loadfile`), so that a module-scoped fixture (a study, a `reproduce` run)
    is made once, not once per worker, in the order of collection (`--no-loadscope-reorder`,
    not the largest count of tests first)."""

    def rank(item):
        name = item.nodeid.split("::")[0].split("/")[-1]
        return _LONG_FIRST.index(name) if name in _LONG_FIRST else len(_LONG_FIRST)

    items.sort(key=rank)  # stable: the order within a rank is the collection's


def pytest_runtest_setup(item):
    _no_eviction_scan()


def _no_eviction_scan():
    """With a size limit, JAX's cache (and the package's, its subclass) looks for entries to
    evict before every write: it lists the whole folder and reads every entry's access time,
    under the lock that every other process of the run waits on, so each write costs in
    proportion to the entries already written (the run writes thousands).  The limit set above
    is never reached, so that search never evicts anything: in the test processes it is
    skipped, from the first test that finds jax imported on.  The lock, its point, is kept.
    The command-line subprocesses, which do not read this file, still search."""
    if not _LOCKED or "jax" not in sys.modules:
        return
    try:
        from jax._src.lru_cache import LRUCache
    except ImportError:  # a JAX laid out otherwise: it keeps its search
        return
    search = getattr(LRUCache, "_evict_if_needed", None)
    if search is None or getattr(search, "skipped", False):
        return
    bound = int(_LOCKED["JAX_COMPILATION_CACHE_MAX_SIZE"])

    def evict_if_needed(self, *, additional_size=0):
        if getattr(self, "max_size", None) != bound:  # a cache with a limit of its own: searched
            search(self, additional_size=additional_size)

    evict_if_needed.skipped = True
    LRUCache._evict_if_needed = evict_if_needed


@pytest.hookimpl(tryfirst=True)
def pytest_pyfunc_call(pyfuncitem):
    """A test marked `fusion_emitters` runs in a pytest subprocess with XLA's default emitters
    when this process compiles with the older ones (see the flags above); it shares this run's
    compilation cache, whose keys tell the two kinds of program apart."""
    if not (OLD_EMITTERS and pyfuncitem.get_closest_marker("fusion_emitters")):
        return None
    flags = " ".join(f for f in os.environ.get("XLA_FLAGS", "").split() if f != _OLD_EMITTERS)
    env = {**os.environ, "XLA_FLAGS": flags, _FUSION_EMITTERS_ENV: "1"}
    cmd = [
        sys.executable,
        "-m",
        "pytest",
        "-q",
        "-p",
        "no:xdist",
        "-p",
        "no:cacheprovider",
        "-o",
        "addopts=",
        pyfuncitem.nodeid,
    ]
    r = subprocess.run(cmd, cwd=str(pyfuncitem.config.rootpath), env=env, capture_output=True, text=True)
    if r.returncode != 0:
        pytest.fail(
            f"{pyfuncitem.nodeid} failed with XLA's default CPU emitters:\n{r.stdout[-8000:]}\n{r.stderr[-2000:]}",
            pytrace=False,
        )
    return True


# The trackers' window-search kernel (dubins_jax.window_search) is C++ that g++ builds once per
# cache folder, so once per test run: ~10 s of one core, which the first tracker of each worker
# (and of the four-device process) waited for, the other core idle behind the build's lock, at
# the start of the run.  Under xdist the first process, which runs no test, starts the build (and
# the kernel's check, whose programs go to the run's cache) in a process of its own as the run
# begins, while the workers import and collect; they find the library built, or wait on the same
# lock.  Its temporary files go to the run's folder; a run that ends first kills it (a killed
# build leaves nothing that looks complete).
_KERNEL_SCRIPT = "import numpy as np; from dubins_jax.window_search import kernel_status; kernel_status(np.float32)"
_kernel_build = None


def pytest_configure(config):
    global _kernel_build
    if not (_OWN_CACHE and getattr(config.option, "numprocesses", None)):
        return
    tmp = os.path.join(CACHE_DIR, "tmp")
    os.makedirs(tmp, exist_ok=True)
    _kernel_build = subprocess.Popen(
        [sys.executable, "-c", _KERNEL_SCRIPT],
        cwd=str(config.rootpath),
        env={**os.environ, "TMPDIR": tmp},
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
        start_new_session=True,  # its own process group, the compiler's processes with it
    )


def pytest_unconfigure(config):
    if _kernel_build is not None and _kernel_build.poll() is None:
        if hasattr(os, "killpg"):
            os.killpg(_kernel_build.pid, signal.SIGKILL)
        else:  # no process groups (Windows)
            _kernel_build.kill()
        _kernel_build.wait()
    if _OWN_CACHE:  # not a worker's: the first process removes it once the workers are done
        shutil.rmtree(CACHE_DIR, ignore_errors=True)


PAPER_X0 = (10.0, 1.0, np.pi - 0.2)
EXACT_TIME = 8.6895  # exact minimum time to join C from PAPER_X0 (r = R = 2, v = 1)


@pytest.fixture
def x64():
    """Run a test in float64."""
    import jax

    with jax.enable_x64(True):
        yield


@pytest.fixture
def paper_model():
    from dubins_jax import Orbit, Vehicle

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
    import jax

    h = dt / substeps

    def one(_, s):
        k1 = f(s, u)
        k2 = f(s + 0.5 * h * k1, u)
        k3 = f(s + 0.5 * h * k2, u)
        k4 = f(s + h * k3, u)
        return s + h / 6.0 * (k1 + 2 * k2 + 2 * k3 + k4)

    return jax.lax.fori_loop(0, substeps, one, s)


# Fixtures shared by several test files.  Their imports are inside them: this file imports
# neither jax nor the package (see above), and tests/helpers.py imports both.


@pytest.fixture
def quick_cfg(tmp_path):
    """`helpers.QUICK` as small.toml in the test's folder: the config of the refusal tests."""
    from helpers import QUICK

    p = tmp_path / "small.toml"
    p.write_text(QUICK)
    return p


@pytest.fixture
def cfg_file(tmp_path):
    """`helpers.SMALL` as small.toml in the test's folder: the study the command-line tests run."""
    from helpers import SMALL

    p = tmp_path / "small.toml"
    p.write_text(SMALL)
    return p


@pytest.fixture
def stand_in(monkeypatch):
    """Replace the planner and the exact solver: returns a setter for the plan's outcome."""
    from helpers import _Exact, fake_plan

    import dubins_jax.planning
    import dubins_jax.study

    state = {"time": 8.6895, "converged": True, "exact": 8.6895}

    def nominal_plan(cfg, dtype=None, n_steps=None):
        return fake_plan(cfg, state["time"], state["converged"])

    monkeypatch.setattr(dubins_jax.study, "nominal_plan", nominal_plan)
    monkeypatch.setattr(dubins_jax.planning, "exact_join", lambda x0, v, o: _Exact(state["exact"]))
    return state


@pytest.fixture(scope="session")
def plan_cfg():
    """The default config, its rollout parameters and its plan's reference (once per session)."""
    from dubins_jax.config import Config
    from dubins_jax.study import nominal_plan, sim_params

    cfg = Config()
    return cfg, sim_params(cfg), nominal_plan(cfg).reference()


@pytest.fixture
def project(tmp_path):
    """A folder with a user's controller module (`helpers.MODULE`) and a study config that
    imports it: (folder, config path)."""
    import textwrap

    from helpers import MODULE

    (tmp_path / "my_uc_module.py").write_text(MODULE)
    cfg = tmp_path / "study.toml"
    cfg.write_text(
        textwrap.dedent("""
        samples = 64
        horizon = 15.0
        controllers = ["clf", "my_uc_module:heading_p"]
        [planner]
        method = "exact"   # no controller here tracks the plan: the cheapest one to compile
        [gains.heading_p]
        k = 0.3
    """)
    )
    return tmp_path, cfg


@pytest.fixture
def tiny_config(tmp_path):
    """A three-second study of the vector field: the config of the rare-event commands."""
    path = tmp_path / "tiny.toml"
    path.write_text('horizon = 3.0\ncontrollers = ["vector_field"]\n')
    return path


@pytest.fixture(scope="module")
def synthetic_sweep_file(tmp_path_factory):
    """A sweep summary where the cheapest controller (clf) has the smallest values."""
    import json

    import h5py

    from dubins_jax.config import Config
    from dubins_jax.sweep import Grid, summary_table

    grid = Grid(keys=("vehicle.turn_radius", "tracker.lookahead"), values=((1.0, 2.0), (0, 5, 10)))
    scale = {"clf": 0.5, "mclf": 1.3, "mclf_paper": 5.0}
    summaries = []
    for i, _ in enumerate(grid.cells()):
        summaries.append(
            {c: {"captured_rate": 0.5 + 0.05 * i, "control_cost_median": s * (i + 1) / 6} for c, s in scale.items()}
        )
    path = tmp_path_factory.mktemp("sweep") / "s.h5"
    with h5py.File(path, "w") as fh:
        fh.attrs["config"] = Config().to_json()
        fh.attrs["grid"] = grid.to_json()
        for i in range(len(summaries)):
            cell = fh.create_group(f"cells/{i}")
            cell.attrs["config"] = json.dumps({"controllers": list(scale)})
            for c in scale:
                cell.create_dataset(f"{c}/final_error", data=np.zeros(4))
        fh.create_dataset("summary", data=summary_table(grid, summaries))
    return path, scale
