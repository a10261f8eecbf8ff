"""Spreading the sample axis over every JAX device (and every host under jax.distributed).

A chunk of samples (S, ...) is laid out with a `NamedSharding` over a one-axis mesh of
all devices, so the jitted, vmapped rollout runs on every device at once; XLA does
the partitioning, we write no scheduler.  Under `jax.distributed` each process builds
the same global chunk (the draws depend only on the sample index) and contributes its
addressable shards; the results are gathered back to every process.

On a CPU, `XLA_FLAGS=--xla_force_host_platform_device_count=N` gives N host devices.
"""

from __future__ import annotations

import contextlib
import math
import os
import socket
import threading
import time
from types import MappingProxyType
from typing import NamedTuple

import jax
import numpy as np
from jax.experimental import multihost_utils
from jax.sharding import Mesh, NamedSharding, PartitionSpec

AXIS = "samples"


def use_all_cores(n=None) -> int:
    """Give JAX one CPU device per core (or `n`): the command line's device layout, from Python.

    The command line asks for one host device per core, so that each chunk of samples is spread
    over every core (`shard_samples`); `import dubins_jax` leaves JAX's default, one CPU device.
    A device count already set in XLA_FLAGS (`--xla_force_host_platform_device_count`) is kept,
    as the command line keeps it.  Call it right after the imports: JAX fixes its devices when
    its backend starts, at the first computation.

    Args:
        n: the number of CPU devices (default `os.cpu_count()`).

    Returns:
        the number of devices JAX has (`jax.device_count()`).

    Raises:
        RuntimeError: JAX's backend has already started (a computation ran before this call).

    Example:
        >>> import dubins_jax
        >>> dubins_jax.use_all_cores()  # doctest: +SKIP
        16
    """
    if "xla_force_host_platform_device_count" not in os.environ.get("XLA_FLAGS", ""):
        count = int(n or os.cpu_count() or 1)
        if count < 1:
            raise ValueError(f"n = {n!r}: must be a positive number of devices")
        try:
            jax.config.update("jax_num_cpu_devices", count)
        except RuntimeError:
            raise RuntimeError(
                "use_all_cores: JAX has already started its devices (a computation ran "
                "before this call); call it right after importing dubins_jax"
            ) from None
    return jax.device_count()


class CoordinatorError(RuntimeError):
    """`jax.distributed` could not start: `kind` is "in_use" (process 0 cannot listen on the
    coordinator's port), "timeout" (the coordinator and the other processes did not all come
    within the timeout; JAX's own wait is still blocked in a thread, so the process must
    leave) or "failed" (JAX raised).  `str(err)` is one line."""

    def __init__(self, kind: str, message: str) -> None:
        super().__init__(message)
        self.kind = kind


def _port_in_use(coordinator: str) -> str | None:
    """Why process 0 cannot listen on the coordinator's port (as JAX does, on every address,
    [::]:PORT), or None.  JAX's RPC server crashes the process (SIGSEGV) or raises a long
    traceback on a port in use, so this asks first."""
    port = int(coordinator.rpartition(":")[2])
    for family, address in ((socket.AF_INET6, ("::", port)), (socket.AF_INET, ("0.0.0.0", port))):
        try:
            probe = socket.socket(family, socket.SOCK_STREAM)
        except OSError:
            continue  # no IPv6 here: try IPv4
        with probe:
            probe.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)  # as the RPC server does
            if family == socket.AF_INET6:
                with contextlib.suppress(OSError):
                    probe.setsockopt(socket.IPPROTO_IPV6, socket.IPV6_V6ONLY, 0)
            try:
                probe.bind(address)
            except OSError as err:
                return err.strerror or str(err)
            return None
    return None


def initialize_distributed(processes=None, *, timeout: float = 300.0, on_wait=None) -> bool:
    """Start `jax.distributed` when asked to; returns whether it initialised.

    Args:
        processes: (coordinator "HOST:PORT", process count N, this process's id I) from
            `--coordinator/--num-processes/--process-id` (or DUBINS_JAX_COORDINATOR,
            DUBINS_JAX_NUM_PROCESSES, DUBINS_JAX_PROCESS_ID), already checked; or None.
            The CPU collectives are set to gloo, so that CPU-only processes can gather.
            Without it, DUBINS_JAX_DISTRIBUTED=1 leaves everything to JAX's own variables
            or a cluster JAX detects by itself (e.g. SLURM).
        timeout: seconds to wait for the coordinator and the other processes.
        on_wait: called once, with no argument, when the wait has lasted a second.

    Raises:
        CoordinatorError: the port is in use (process 0), the wait timed out, or JAX raised.

    JAX waits in C++, where no Python signal handler runs, and aborts the process when its own
    timeout expires; so it waits here in a thread, with the calling (main) thread polling it:
    a SIGTERM or Ctrl-C is handled at once, and this timeout comes before JAX's.
    """
    if processes is not None:
        coordinator, n, i = processes
        if n == 1:
            return False
        if i == 0 and (why := _port_in_use(coordinator)) is not None:
            raise CoordinatorError("in_use", f"cannot listen on {coordinator} ({why})")
        jax.config.update("jax_cpu_collectives_implementation", "gloo")
        _wait_for(
            lambda: jax.distributed.initialize(
                coordinator_address=coordinator,
                num_processes=n,
                process_id=i,
                initialization_timeout=int(math.ceil(timeout)) + 60,  # ours first
            ),
            timeout,
            on_wait,
            f"gave up after {timeout:g} s waiting for the coordinator and the other processes ({n} in all)",
        )
        return True
    if os.environ.get("DUBINS_JAX_DISTRIBUTED", "") not in ("1", "true", "yes"):
        return False
    jax.distributed.initialize()
    return True


def _wait_for(start, timeout: float, on_wait, late: str) -> None:
    """Run `start()` in a thread and wait for it, polling, for at most `timeout` seconds."""
    failed: list[BaseException] = []

    def run():
        try:
            start()
        except BaseException as err:  # handed to the waiting thread
            failed.append(err)

    thread = threading.Thread(target=run, name="jax.distributed.initialize", daemon=True)
    t0 = time.monotonic()
    thread.start()
    told = on_wait is None
    while thread.is_alive():
        thread.join(0.1)  # short waits: the main thread's signal handlers run between them
        waited = time.monotonic() - t0
        if not told and waited >= 1.0 and thread.is_alive():
            told = True
            on_wait()
        if waited >= timeout and thread.is_alive():
            raise CoordinatorError("timeout", late)
    if failed:
        err = failed[0]
        text = str(err).strip().splitlines()
        if any("Failed to start RPC server" in line or "Failed to add port" in line for line in text):
            raise CoordinatorError("in_use", "cannot listen on the coordinator's address (is the port in use?)")
        raise CoordinatorError(
            "failed", f"jax.distributed did not start ({type(err).__name__}: {text[0] if text else ''})"
        )


def is_writer() -> bool:
    """Only process 0 writes files."""
    return jax.process_index() == 0


class RolloutSettings(NamedTuple):
    """How rollouts are cut up and compiled for one kind of device (speed only: no result
    depends on any of it; the tile, chunk and device invariance tests are bitwise).

    Attributes:
        tile: samples per device per tile of `closed_loop.rollout_batch` (its loop runs over
            the tiles of a device's shard one after the other).
        reference_tile: the same for a controller that uses a reference: the trackers skip
            their nearest-point search once every sample of a tile is close, which smaller
            tiles reach sooner.
        chunk: samples per batch of a study (`study.DEFAULT_CHUNK` on a CPU).
        compiler_options: XLA options of the jitted rollouts (`jax.jit(compiler_options=...)`).
    """

    tile: int
    reference_tile: int
    chunk: int
    compiler_options: tuple = ()


# A CPU: tiles of 16,384 samples (measured against 2,048-32,768 with `bench`: fewer, longer
# fusions per step beat a carry that fits L2 once the loop runs 512-bit vectors; the mclf, whose
# search a tile skips once all its samples are close, ran 20% slower at 16,384 than at 4,096,
# so a controller with a reference keeps 4,096), and LLVM told to
# prefer 512-bit vectors where the CPU has them (XLA's default, 256, halved the CLF's rate on an
# AVX-512 machine; on a CPU without AVX-512 the preference is capped by the ISA).  The same
# operations in another vector width: the rollouts are bitwise the same.
# A GPU: one tile holds a device's whole shard (a tile's samples are the threads in flight; the
# loop over tiles would only serialise them), and studies hand it batches of 2^20 samples.
SETTINGS = MappingProxyType(
    {
        "cpu": RolloutSettings(16384, 4096, 16384, compiler_options=(("xla_cpu_prefer_vector_width", 512),)),
        "gpu": RolloutSettings(tile=2**20, reference_tile=2**20, chunk=2**20),
        "tpu": RolloutSettings(tile=2**20, reference_tile=2**20, chunk=2**20),
    }
)
"""Platform ("cpu", "gpu", "tpu") → its `RolloutSettings`."""


def platform() -> str:
    """The platform of JAX's default devices, as `SETTINGS` names it ("cuda" and "rocm" are "gpu")."""
    name = jax.devices()[0].platform
    return "gpu" if name in ("cuda", "rocm", "gpu") else name


def rollout_settings(name: str | None = None) -> RolloutSettings:
    """The `RolloutSettings` of platform `name` (default: the default devices'); an unknown
    platform gets the GPU's."""
    return SETTINGS.get(name or platform(), SETTINGS["gpu"])


def _sharding():
    mesh = Mesh(np.asarray(jax.devices()), (AXIS,))
    return NamedSharding(mesh, PartitionSpec(AXIS))


def round_chunk(chunk: int) -> int:
    """The chunk size rounded up to a multiple of the device count."""
    n = jax.device_count()
    return -(-chunk // n) * n


def shard_samples(x):
    """Lay a global (S, ...) array out over all devices along the sample axis."""
    if jax.device_count() == 1:
        return x
    x = np.asarray(x)
    sharding = _sharding()
    return jax.make_array_from_callback(x.shape, sharding, lambda idx: x[idx])


def from_writer(x) -> np.ndarray:
    """Process 0's value of a small array, on every process (every host must agree on the
    work to do, e.g. which sweep cells are finished, or the collectives would not match)."""
    if jax.process_count() > 1:
        return np.asarray(multihost_utils.broadcast_one_to_all(np.asarray(x)))
    return np.asarray(x)


def gather(x) -> np.ndarray:
    """A (possibly sharded, possibly multi-host) array as a NumPy array on this process."""
    if jax.process_count() > 1:
        return np.asarray(multihost_utils.process_allgather(x, tiled=True))
    return np.asarray(x)
