"""How a batch is executed: split over devices, run in chunks. Results never depend on it.

Scenarios never share arithmetic, so the batch axis is embarrassingly parallel:

- **Devices.** The batch is split evenly over a 1-D `jax.sharding.Mesh` of devices
  (axis name `"batch"`) with `jax.shard_map`: each device runs the same program
  on its slice, with no communication at all. The batch is padded to a multiple of
  the device count with copies of its first scenario, and the padding is stripped.
  Default: every local device (`jax.local_devices()`).
- **Chunks.** A batch larger than `max_batch` runs as a Python loop of calls of
  `max_batch` scenarios (the last one padded, so one compilation serves all). The
  default is the smaller of what fits `MEMORY_BUDGET` and `CHUNK_PER_DEVICE` per
  device, a size whose state stays in the CPU caches across the steps.

On CPU, XLA runs one computation's loop on one core (only some large kernels are
split over threads), so a 2-core machine needs two host devices to use both
cores: see `host_device_flag`.

Several hosts: call `jax.distributed.initialize()` in each process and let each
process simulate its own part of the Monte Carlo batch on its local devices (the
default), e.g. with seeds offset by `jax.process_index()`; since scenarios are
independent, nothing has to cross hosts until the result tables are gathered
(`jax.experimental.multihost_utils.process_allgather`, or files).
"""

from __future__ import annotations

import math
import os
from typing import Any, Callable, Sequence

import jax
import jax.numpy as jnp
import numpy as np
from jax.sharding import Mesh, PartitionSpec

__all__ = [
    "MEMORY_BUDGET",
    "CHUNK_PER_DEVICE",
    "MAX_HOST_DEVICES",
    "batch_devices",
    "chunk_size",
    "run_batched",
    "host_device_flag",
]

# Bytes one call may use for the state of its batch (chunks beyond it). Override
# with the environment variable ETC_JAX_MEMORY_BUDGET (bytes).
MEMORY_BUDGET = int(os.environ.get("ETC_JAX_MEMORY_BUDGET", 2 * 2**30))
# Scenarios per device and call, at most: larger batches run in chunks of this
# size, so that a chunk's state stays in the CPU's caches from step to step
# (benchmarks/perf.py measures throughput against the chunk size).
CHUNK_PER_DEVICE = int(os.environ.get("ETC_JAX_CHUNK_PER_DEVICE", 4096))
# The most host (CPU) devices etc_jax asks XLA for by default.
MAX_HOST_DEVICES = 8
_AXIS = "batch"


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


def chunk_size(batch: int, n_devices: int, bytes_per_scenario: int, max_batch: int | None = None) -> int:
    """Scenarios per call: a multiple of the device count, at most the padded batch."""
    if max_batch is not None:
        if isinstance(max_batch, bool) or not isinstance(max_batch, (int, np.integer)) or max_batch < 1:
            raise ValueError(f"max_batch must be a positive int, got {max_batch!r}")
        limit = int(max_batch)
    else:
        by_memory = MEMORY_BUDGET // max(1, bytes_per_scenario)
        limit = max(1, min(by_memory, CHUNK_PER_DEVICE * n_devices))
    padded = math.ceil(batch / n_devices) * n_devices
    per_device = max(1, min(limit, padded) // n_devices)
    return per_device * n_devices


def run_batched(fn: Callable, scenario_and_shared, mechanism, constants, batch: int, *,
                devices=None, max_batch=None, bytes_per_scenario: int = 0):
    """Run `fn(sc_batched, sc_shared, mechanism, constants, devices=...)` over a batch.

    `scenario_and_shared` is (scenario, shared) with `shared` a matching pytree of
    bools (True: one value for every scenario, passed unbatched). Every leaf of
    `mechanism` and the batched leaves of the scenario have the batch axis first.
    """
    scenario, shared = scenario_and_shared
    devs = batch_devices(devices)
    devs = devs[: max(1, min(len(devs), batch))]
    chunk = chunk_size(batch, len(devs), bytes_per_scenario, max_batch)
    if chunk % len(devs):
        # An explicit max_batch smaller than the device count, or not a multiple of it.
        devs = devs[: math.gcd(chunk, len(devs))]
    sc_batched, sc_shared = _split(scenario, shared)
    n_chunks = math.ceil(batch / chunk)
    outs = []
    for i in range(n_chunks):
        part = lambda a: _padded(a[i * chunk:(i + 1) * chunk], chunk)  # noqa: E731
        outs.append(fn(jax.tree_util.tree_map(part, sc_batched), sc_shared,
                       jax.tree_util.tree_map(part, mechanism), constants, devices=devs))
    if n_chunks == 1:
        out = outs[0]
    else:
        out = jax.tree_util.tree_map(lambda *a: jnp.concatenate(a), *outs)
    if n_chunks * chunk != batch:
        out = jax.tree_util.tree_map(lambda a: a[:batch], out)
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
    """Inverse of `_split`: one pytree from two with complementary `None` leaves."""
    is_none = lambda x: x is None  # noqa: E731
    a, tree = jax.tree_util.tree_flatten(batched, is_leaf=is_none)
    b, _ = jax.tree_util.tree_flatten(shared, is_leaf=is_none)
    return jax.tree_util.tree_unflatten(tree, [y if x is None else x for x, y in zip(a, b)])


def _split(tree, shared):
    leaves, treedef = jax.tree_util.tree_flatten(tree)
    flags = treedef.flatten_up_to(shared)
    batched = treedef.unflatten([None if f else a for a, f in zip(leaves, flags)])
    common = treedef.unflatten([a if f else None for a, f in zip(leaves, flags)])
    return batched, common


def _padded(a, size):
    n = a.shape[0]
    if n == size:
        return a
    fill = jnp.broadcast_to(a[:1], (size - n,) + a.shape[1:])
    return jnp.concatenate([a, fill])


def host_device_flag(environ=os.environ) -> str | None:
    """The XLA flag etc_jax adds so that a multi-core CPU runs one host device per
    core, or None to leave XLA alone.

    None when XLA_FLAGS already sets the host device count, when JAX will not run
    on the CPU (JAX_PLATFORMS names another platform), or when ETC_JAX_HOST_DEVICES
    is "0" or "off". ETC_JAX_HOST_DEVICES=n asks for n devices; unset, the count is
    the number of cores this process may use, at most MAX_HOST_DEVICES, and 1 core
    needs no flag.
    """
    if "xla_force_host_platform_device_count" in environ.get("XLA_FLAGS", ""):
        return None
    platforms = environ.get("JAX_PLATFORMS", "")
    if platforms and "cpu" not in platforms.split(","):
        return None
    setting = environ.get("ETC_JAX_HOST_DEVICES", "").strip().lower()
    if setting in ("0", "off", "false", "no"):
        return None
    if setting:
        count = int(setting)
    else:
        try:
            cores = len(os.sched_getaffinity(0))
        except AttributeError:  # not on Linux
            cores = os.cpu_count() or 1
        count = min(cores, MAX_HOST_DEVICES)
    if count <= 1:
        return None
    return f"--xla_force_host_platform_device_count={count}"
