"""`tune`, `falsify` and `failure` under a file-size limit (`ulimit -f 20`): one line, exit 1,
no partial file, no lock, and no compilation-cache entry cut short."""

import os
import subprocess
import sys
import zlib

import pytest

# The limit is set by a tiny Python that then execs the command (kept across exec; a
# preexec_fn would make subprocess fork this multithreaded, JAX-importing process).
_EXEC_WITH_FILE_SIZE_LIMIT = (
    "import os, resource, sys; "
    "resource.setrlimit(resource.RLIMIT_FSIZE, (int(sys.argv[1]), resource.getrlimit(resource.RLIMIT_FSIZE)[1])); "
    "os.execv(sys.argv[2], sys.argv[2:])"
)


def run_limited(argv, cwd, limit=20 * 1024, cache=None):
    env = dict(os.environ)
    if cache is not None:
        env["DUBINS_JAX_CACHE_DIR"] = str(cache)
    return subprocess.run(
        [sys.executable, "-c", _EXEC_WITH_FILE_SIZE_LIMIT, str(limit), sys.executable, "-m", "dubins_jax", *argv],
        cwd=cwd,
        env=env,
        capture_output=True,
        text=True,
        timeout=600,
    )


def whole_entries(cache):
    """The cache's entries that decompress (JAX's entries are zlib streams here) and those that
    do not, partial files among them."""
    good, bad = [], [p.name for p in cache.iterdir() if ".partial-" in p.name]
    for p in cache.glob("*-cache"):
        try:
            zlib.decompress(p.read_bytes())
            good.append(p.name)
        except zlib.error:
            bad.append(p.name)
    return good, bad


COMMANDS = {
    "tune": ["tune", "c.toml", "--controller", "clf", "--params", "clf.a", "--budget", "256", "--batch", "128"],
    "falsify": ["falsify", "c.toml", "--spec", "t_reach>2.0", "--restarts", "2", "--steps", "5", "--screen", "50"],
    "failure": ["failure", "c.toml", "--spec", "t_reach>2.0"],
}


@pytest.mark.slow
@pytest.mark.parametrize("command", sorted(COMMANDS))
def test_a_file_size_limit_is_one_line_and_leaves_nothing(tmp_path, command):
    (tmp_path / "c.toml").write_text('samples = 256\nhorizon = 3.0\ncontrollers = ["vector_field"]\n')
    cache = tmp_path / "cache"
    r = run_limited([*COMMANDS[command], "--out", "o.h5", "--json"], tmp_path, cache=cache)
    err = r.stderr.strip().splitlines()
    assert r.returncode == 1, (r.returncode, r.stderr[-3000:])
    assert err[-1] == "dubins-jax: error: cannot write 'o.h5': File too large; the partial file was removed", err
    assert "Traceback" not in r.stderr and "UserWarning" not in r.stderr, r.stderr[-3000:]
    # the compilation cache's entries that did not fit were not written: one line says so
    assert sum("compilation cache cannot be written" in line for line in err) <= 1 and len(err) <= 2, err
    assert sorted(p.name for p in tmp_path.iterdir()) == ["c.toml", "cache"]
    good, bad = whole_entries(cache)
    assert good and not bad, bad
