"""How a batch is executed: split over devices, run in chunks. Results never depend on it.

Scenarios never share arithmetic, so the batch axis is embarrassingly parallel:

- **Devices.** The batch is split evenly over a 1-D `jax.sharding.Mesh` of devices
  (axis name `"batch"`) with `jax.shard_map`: each device runs the same program
  on its slice, with no communication at all. The batch is padded (with copies of
  its first scenario) to whole shares of `LANES` scenarios per device, and the
  padding is stripped. Default: every local device (`jax.local_devices()`), as
  many as there are shares of LANES scenarios.
- **Chunks.** A batch larger than `max_batch` runs as a Python loop of calls of
  `max_batch` scenarios (the last one padded, so one compilation serves all). The
  default is the smallest of what fits `MEMORY_BUDGET`, `CHUNK_PER_DEVICE` and
  `CACHE_PER_DEVICE` per device, a size whose state stays in the CPU caches across
  the steps.

On CPU, XLA runs one computation's loop on one core (only some large kernels are
split over threads), so a 2-core machine needs two host devices to use both
cores. Two host devices were measured to more than double the throughput on a
2-core Xeon (benchmarks/perf.py). The number of host devices is a process-wide
JAX setting, fixed at JAX's first computation, so importing etc_jax leaves it
alone (as libraries such as optax do); `use_host_devices()` is the one explicit
call that asks JAX for one host device per core, at most `MAX_HOST_DEVICES`,
unless the user has chosen (see `default_host_devices`). The command lines
(`python -m benchmarks.sweep`, `.paper`, `.tune`, `.perf`) make it at start, and
`simulate` warns once per process when a multi-core CPU runs on one device.

Several hosts: call `jax.distributed.initialize()` in each process and let each
process simulate its own part of the Monte Carlo batch on its local devices (the
default), e.g. with seeds offset by `jax.process_index()`; since scenarios are
independent, nothing has to cross hosts until the result tables are gathered
(`jax.experimental.multihost_utils.process_allgather`, or files).
"""

from __future__ import annotations

import math
import os
from typing import Callable, Sequence

import jax
import numpy as np
from jax.sharding import Mesh, PartitionSpec

from ._pytree import array_module, on_host

__all__ = [
    "LAST_PLAN",
    "MEMORY_BUDGET",
    "CHUNK_PER_DEVICE",
    "CACHE_PER_DEVICE",
    "MAX_HOST_DEVICES",
    "batch_devices",
    "chunk_size",
    "run_batched",
    "default_host_devices",
    "use_host_devices",
    "LOOP_KERNEL_BYTES",
    "use_loop_kernels",
    "loop_kernels_enabled",
]

# Bytes one call may use for the state of its batch (chunks beyond it). Override
# with the environment variable ETC_JAX_MEMORY_BUDGET (bytes).
MEMORY_BUDGET = int(os.environ.get("ETC_JAX_MEMORY_BUDGET", 2 * 2**30))
# Scenarios per device and call, at most: larger batches run in chunks of this
# size, so that a chunk's state stays in the CPU's caches from step to step.
# Measured on a 2-core Xeon (benchmarks/perf.py, N = 6): throughput peaks from
# about 512 to 2048 scenarios per device and falls by ~20-45% at 8192 per device;
# 65536 scenarios in one call run at about half the rate of 2048-scenario chunks.
CHUNK_PER_DEVICE = int(os.environ.get("ETC_JAX_CHUNK_PER_DEVICE", 2048))
# Bytes of a chunk's working set (the step's arrays) per device, at most: larger
# networks run in smaller chunks, so that a step's arrays stay in the cache shared
# by the cores (here 32 MiB of L3 for 2 cores), and so that a chunk whose scenarios
# have all diverged stops early (`simulator._run_steps`) without waiting for a
# larger share. Measured on the Monte Carlo (the same tables byte for byte): at
# 16 MiB, 256 scenarios per device instead of 512 had run 1.17-1.34x faster at
# N = 50; with the early stop, 8 MiB (128 per device at N = 50, 256 at N = 25)
# was ahead of 16 MiB over the whole config in both pairs of runs taken close
# together (7:47 against 8:23, 9:05-9:17 against 9:24; README, Sweeps), where it
# had saved nothing before the early stop. An earlier measurement found 16 per
# device 1.2-1.4x faster than 128 at N = 4096 (edge lists) and no size better at
# 16384. ETC_JAX_CACHE_PER_DEVICE overrides it.
CACHE_PER_DEVICE = int(os.environ.get("ETC_JAX_CACHE_PER_DEVICE", 8 * 2**20))
# Each device's share of a call is a whole number of LANES scenarios (the batch is
# padded). XLA:CPU computes a loop's last element in scalar code when the length
# is one past a multiple of the vector width, and that code can round differently
# (measured: 1 ulp in float64 at 5 or 9 scenarios); with whole vectors only, every
# scenario gets the same instructions whatever the batch, chunk or device count.
# A single scenario thus runs as 16: at that size a step costs its fixed overhead.
LANES = 16
# The most host (CPU) devices etc_jax asks XLA for by default.
MAX_HOST_DEVICES = 8
_AXIS = "batch"
# What `use_loop_kernels` sets: XLA:CPU compiles a while loop as one kernel when
# its body accesses fewer bytes than this (jaxlib's default is 1024).
LOOP_KERNEL_BYTES = 1_000_000_000
# What ETC_JAX_HOST_DEVICES and ETC_JAX_LOOP_KERNELS take for "off".
_OFF = ("0", "off", "false", "no")
# How the last batch ran (batch, devices, chunk, chunks): a diagnostic.
LAST_PLAN: dict = {}


def batch_devices(devices=None) -> tuple:
    """The devices a batch is split over: `devices` (an int n: the first n local
    devices; a sequence: those), or every local device of the default backend."""
    local = jax.local_devices()
    if devices is None:
        return tuple(local)
    if isinstance(devices, (int, np.integer)) and not isinstance(devices, bool):
        if not 1 <= devices <= len(local):
            raise ValueError(f"devices={devices}: there are {len(local)} local devices")
        return tuple(local[:devices])
    devices = tuple(devices)
    if not devices:
        raise ValueError("devices is empty")
    return devices


def chunk_size(batch: int, n_devices: int, bytes_per_scenario: int, max_batch: int | None = None,
               working_bytes_per_scenario: int | None = None) -> int:
    """Scenarios per call: `n_devices` shares of a multiple of LANES scenarios each,
    covering the batch or limited by `max_batch` (rounded down to whole shares, but
    at least one share) or by the memory budget, CHUNK_PER_DEVICE and (given the
    bytes of a scenario's working set) CACHE_PER_DEVICE; within the limit, the
    chunks of one batch are made about equal (the fewest chunks, the least padding)."""
    if max_batch is not None:
        if isinstance(max_batch, bool) or not isinstance(max_batch, (int, np.integer)) or max_batch < 1:
            raise ValueError(f"max_batch must be a positive int, got {max_batch!r}")
        limit = int(max_batch) // n_devices
    else:
        limit = min(MEMORY_BUDGET // max(1, bytes_per_scenario) // n_devices, CHUNK_PER_DEVICE)
        if working_bytes_per_scenario is not None:
            limit = min(limit, CACHE_PER_DEVICE // max(1, working_bytes_per_scenario))
    limit = max(LANES, limit // LANES * LANES)
    needed = math.ceil(math.ceil(batch / n_devices) / LANES) * LANES
    # As few chunks as the limit allows, all of about the same size: the limit
    # itself could leave the last chunk mostly padding (a batch of 256 in chunks
    # of 160 computes 320 scenarios; two chunks of 128 compute 256).
    chunks = math.ceil(needed / limit)
    return math.ceil(needed / chunks / LANES) * LANES * n_devices


def run_batched(fn: Callable, scenario_and_shared, mechanism, constants, batch: int, *,
                devices=None, max_batch=None, bytes_per_scenario: int = 0,
                working_bytes_per_scenario: int | None = None, prepare: Callable | None = None):
    """Run `fn(sc_batched, sc_shared, mechanism, constants, devices=...)` over a batch.

    `scenario_and_shared` is (scenario, shared) with `shared` a matching pytree of
    bools (True: one value for every scenario, passed unbatched). Every leaf of
    `mechanism` and the batched leaves of the scenario have the batch axis first.
    `prepare(sc_batched, sc_shared, mechanism)`, if given, makes each chunk's
    `mechanism` argument from its (padded) chunk, on one device, before the chunk
    is split over the devices; chunks have one size, so it compiles once too.
    """
    scenario, shared = scenario_and_shared
    devs = batch_devices(devices)
    devs = devs[: max(1, min(len(devs), math.ceil(batch / LANES)))]
    chunk = chunk_size(batch, len(devs), bytes_per_scenario, max_batch, working_bytes_per_scenario)
    sc_batched, sc_shared = split(scenario, shared)
    n_chunks = math.ceil(batch / chunk)
    whole = n_chunks == 1 and chunk == batch  # one call, no padding
    # Chunks are cut and padded on the host, and results are joined there (see
    # `on_host`): jax.numpy would compile a slice, pad or concatenate per leaf shape.
    inputs = (sc_batched, mechanism) if whole else on_host((sc_batched, mechanism))
    outs = []
    for i in range(n_chunks):
        if whole:
            args = inputs
        else:
            part = lambda a: _padded(a[i * chunk:(i + 1) * chunk], chunk)  # noqa: E731
            args = jax.tree_util.tree_map(part, inputs)
        per_scenario = args[1] if prepare is None else prepare(args[0], sc_shared, args[1])
        # Every chunk is dispatched before any result is waited for.
        outs.append(fn(args[0], sc_shared, per_scenario, constants, devices=devs))
    # Results come back to the host as numpy arrays. A result spread over several
    # devices is gathered shard by shard, with no collective between the devices:
    # joining chunks still spread over them would compile to an all-to-all, whose
    # rendezvous XLA:CPU aborts the process on (after 40 s) when a loaded machine
    # keeps one device's thread away (seen at N = 16384 on 2 busy cores).
    outs = on_host(outs)
    out = outs[0] if n_chunks == 1 else jax.tree_util.tree_map(lambda *a: _concatenate(a), *outs)
    if n_chunks * chunk != batch:
        out = jax.tree_util.tree_map(lambda a: a[:batch], out)
    LAST_PLAN.update(batch=batch, devices=len(devs), chunk=chunk, chunks=n_chunks)
    return out


def shard_batch(local: Callable, devices: Sequence, n_batched: int, n_shared: int):
    """`local` mapped over a mesh of `devices`: the first `n_batched` arguments are
    split along axis 0, the next `n_shared` replicated; outputs split along axis 0."""
    if len(devices) == 1:
        return local
    mesh = Mesh(np.array(devices), (_AXIS,))
    specs = (PartitionSpec(_AXIS),) * n_batched + (PartitionSpec(),) * n_shared
    return jax.shard_map(local, mesh=mesh, in_specs=specs, out_specs=PartitionSpec(_AXIS),
                         check_vma=False)


def merge(batched, shared):
    """Inverse of `split`: one pytree from two with complementary `None` leaves."""
    is_none = lambda x: x is None  # noqa: E731
    a, tree = jax.tree_util.tree_flatten(batched, is_leaf=is_none)
    b, _ = jax.tree_util.tree_flatten(shared, is_leaf=is_none)
    return jax.tree_util.tree_unflatten(tree, [y if x is None else x for x, y in zip(a, b)])


def split(tree, shared):
    """(batched, common): `tree` with its shared leaves, resp. the others, as None."""
    leaves, treedef = jax.tree_util.tree_flatten(tree)
    flags = treedef.flatten_up_to(shared)
    batched = treedef.unflatten([None if f else a for a, f in zip(leaves, flags)])
    common = treedef.unflatten([a if f else None for a, f in zip(leaves, flags)])
    return batched, common


def _padded(a, size):
    """`a` padded along axis 0 to `size` rows with copies of its first row."""
    n = a.shape[0]
    if n == size:
        return a
    xp = array_module(a)
    return xp.concatenate([a, xp.broadcast_to(a[:1], (size - n,) + a.shape[1:])])


def _concatenate(arrays):
    return array_module(*arrays).concatenate(arrays)


def default_host_devices(environ=os.environ) -> int | None:
    """How many host (CPU) devices `use_host_devices()` asks JAX for, or None to
    leave JAX's default (one).

    None when the user has chosen already (XLA_FLAGS sets
    --xla_force_host_platform_device_count, or JAX_NUM_CPU_DEVICES is set), when
    JAX will not run on the CPU (JAX_PLATFORMS names other platforms only), or when
    ETC_JAX_HOST_DEVICES is "0" or "off". ETC_JAX_HOST_DEVICES=n asks for n;
    unset, the count is the number of cores this process may use, at most
    MAX_HOST_DEVICES. One core needs no extra device.
    """
    if "xla_force_host_platform_device_count" in environ.get("XLA_FLAGS", ""):
        return None
    if environ.get("JAX_NUM_CPU_DEVICES"):
        return None
    platforms = environ.get("JAX_PLATFORMS", "")
    if platforms and "cpu" not in platforms.split(","):
        return None
    setting = environ.get("ETC_JAX_HOST_DEVICES", "").strip().lower()
    if setting in _OFF:
        return None
    if setting:
        try:
            count = int(setting)
        except ValueError:
            raise ValueError(f"ETC_JAX_HOST_DEVICES must be off or a number of devices, "
                             f"got {setting!r}") from None
    else:
        try:
            cores = len(os.sched_getaffinity(0))
        except AttributeError:  # not on Linux
            cores = os.cpu_count() or 1
        count = min(cores, MAX_HOST_DEVICES)
    return count if count > 1 else None


def use_host_devices(n: int | None = None) -> int | None:
    """Ask JAX for `n` host (CPU) devices; call it before JAX's first computation.

        import etc_jax
        etc_jax.use_host_devices()  # one host device per core, at most MAX_HOST_DEVICES

    n=None: `default_host_devices()`, which keeps the user's own choice
    (XLA_FLAGS=--xla_force_host_platform_device_count, JAX_NUM_CPU_DEVICES, a
    JAX_PLATFORMS without cpu, ETC_JAX_HOST_DEVICES=off or a count) and asks for
    nothing on one core. An int n >= 1 asks for exactly n. Returns the count set,
    or None when nothing was changed. Raises RuntimeError when called after JAX
    has run a computation (the device count is then fixed for the process) and
    the count would change; calling it twice with the same count is harmless.
    Results never depend on the device count, only the speed does.
    """
    if n is not None:
        if isinstance(n, bool) or not isinstance(n, (int, np.integer)) or n < 1:
            raise ValueError(f"use_host_devices: n must be None or a positive int, got {n!r}")
        count = int(n)
    else:
        count = default_host_devices()
        if count is None:
            return None
    current = jax.config.jax_num_cpu_devices
    if current == count or (n is None and current != -1):  # the same, or set by the user already
        return None
    try:
        jax.config.update("jax_num_cpu_devices", count)
    except RuntimeError:  # JAX's backends exist already
        have = len(jax.devices("cpu")) if _has_cpu() else 0
        if have == count:
            return None
        raise RuntimeError(
            f"etc_jax.use_host_devices({'' if n is None else n}) must run before JAX's first "
            f"computation: JAX is already running with {have} CPU device(s) and cannot switch to "
            f"{count}. Call it right after the imports, or set ETC_JAX_HOST_DEVICES=off to "
            f"keep one device.") from None
    return count


_LOOP_OPTION = "xla_cpu_small_while_loop_byte_threshold"


def use_loop_kernels(environ=os.environ) -> bool:
    """Ask XLA:CPU to compile each while loop of a program as one kernel; call it
    before JAX's first computation.

        import etc_jax
        etc_jax.use_loop_kernels()

    XLA:CPU (since jaxlib 0.7) runs a program as a sequence of kernels, each
    dispatched on its own, and a while loop (the scan over grid steps) as its body's
    kernels once per iteration, unless the body accesses fewer than
    `xla_cpu_small_while_loop_byte_threshold` bytes (1024 by default): then the loop
    is compiled as one kernel. A step of a batch of thousands of scenarios
    accesses more, so every step paid its dispatches. This sets the threshold to
    `LOOP_KERNEL_BYTES` (`--xla_backend_extra_options=...` appended to XLA_FLAGS):
    loops whose bodies scatter, sort or call a library keep their kernels. Measured
    (README, "Devices"): grid runs 1.5-2.2 times as fast, the same numbers bit for
    bit in every comparison but the dynamic ETM of the Monte Carlo sweep, whose
    rounding moved (so: equal up to rounding); located runs 1.0-1.3 times, and their
    rounding differs (most likely XLA's own sin and exp under `jax.vmap`, which the
    other code generator computes differently), which event sequences amplify; a
    sweep's config hash therefore includes the setting (`loop_kernels_enabled`).

    Leaves XLA_FLAGS alone when it sets xla_backend_extra_options already (the
    user's choice) or ETC_JAX_LOOP_KERNELS is off (it takes on or off; anything
    else is a ValueError). Returns True when it changed XLA_FLAGS. Raises
    RuntimeError when it would change them after JAX's backends have started (XLA
    reads XLA_FLAGS once, then). Other backends ignore it.
    """
    flags = environ.get("XLA_FLAGS", "")
    setting = environ.get("ETC_JAX_LOOP_KERNELS", "").strip().lower()
    if setting not in _OFF + ("", "1", "on", "true", "yes"):
        raise ValueError(f"ETC_JAX_LOOP_KERNELS must be on or off, got {environ['ETC_JAX_LOOP_KERNELS']!r}")
    if "xla_backend_extra_options" in flags or setting in _OFF:
        return False
    if _backends_started():
        raise RuntimeError(
            "etc_jax.use_loop_kernels() must run before JAX's first computation: XLA has read "
            "XLA_FLAGS already. Call it right after the imports, or set ETC_JAX_LOOP_KERNELS=off.")
    environ["XLA_FLAGS"] = f"{flags} --xla_backend_extra_options={_LOOP_OPTION}={LOOP_KERNEL_BYTES}".strip()
    return True


def loop_kernels_enabled(environ=os.environ) -> bool:
    """Whether XLA_FLAGS sets XLA:CPU's small-loop threshold (`use_loop_kernels`, or
    the user's own value): located runs, and some grid runs, then round differently
    (README, "Devices"), so a sweep's chunks are keyed by it."""
    return _LOOP_OPTION in environ.get("XLA_FLAGS", "")


def _backends_started() -> bool:
    from jax._src import xla_bridge  # no public way to ask (jax 0.10)

    return xla_bridge.backends_are_initialized()


def _has_cpu() -> bool:
    try:
        jax.devices("cpu")
        return True
    except RuntimeError:
        return False
