"""`use_all_cores`: the command line's device layout (one CPU device per core) from Python."""

import os
import subprocess
import sys

SCRIPT = """
import dubins_jax, jax
assert jax.config.jax_num_cpu_devices == -1  # importing the package leaves JAX's default alone
print(dubins_jax.use_all_cores({n}), jax.device_count())
try:
    dubins_jax.use_all_cores(1)
except RuntimeError as err:
    print("refused:", err)
"""


def run(n, xla_flags=""):
    env = {**os.environ, "XLA_FLAGS": xla_flags}
    r = subprocess.run([sys.executable, "-c", SCRIPT.format(n=n)], capture_output=True, text=True, env=env, timeout=300)
    assert r.returncode == 0, r.stderr
    return r.stdout.splitlines()


def test_use_all_cores_sets_the_device_count_before_jax_starts_and_refuses_after():
    first, second = run(3)
    assert first == "3 3"
    assert second.startswith("refused:") and "right after importing dubins_jax" in second


def test_a_count_in_xla_flags_is_kept_as_the_command_line_keeps_it():
    assert run(3, "--xla_force_host_platform_device_count=2") == ["2 2"]
