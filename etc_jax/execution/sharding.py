"""How a batch is executed: split over devices, run in chunks. Results never depend on it.

Scenarios never share arithmetic, so the batch axis is embarrassingly parallel:

- **One program shape per workload.** Every device runs its part of a call as a
  *share* of `P` scenarios, and `P` (`share_size`) depends only on what one
  scenario needs (its state and working set in bytes: the number of agents, the
  dtype, the mechanism, recorded samples) and on the budgets below, never on the
  batch size, `max_batch` or the device count. So every program that computes a
  scenario is the same program, however the batch is cut: XLA:CPU's code for one
  array size can round differently from its code for another (fused
  multiply-adds contracted differently, reductions ordered by the array's size),
  which made results move with the chunk size before.
- **Shares in order.** Share k of a batch is scenarios kP to (k + 1)P - 1; the
  last one is completed with *dead* scenarios (copies of the batch's first
  scenario marked diverged from the start: they change nothing, and a share of
  them stops at once). A call runs one share on each of its devices
  (`BatchPlan`), so a share holds the same scenarios in every call, on every
  device: the located events' work queue, which looks at the other scenarios of
  its share, sees the same share too.
- **Devices.** The shares of a call are split over a 1-D `jax.sharding.Mesh` of
  devices (axis name `"batch"`) with `jax.shard_map`, with no communication at
  all. Default: every local device (`jax.local_devices()`), as many as there are
  shares.
- **Calls.** A batch of more shares than devices runs as a Python loop of calls
  (the last one completed with dead shares, so one compilation serves all).
  `max_batch` caps the scenarios per call, in whole shares (at least one).

The budgets are read from the environment when they are asked for (`memory_budget`,
`chunk_per_device`, `cache_per_device`), so a process can change them between calls.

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
(`jax.experimental.multihost_utils.process_allgather`, or files). docs/execution.md
says more.
"""

from __future__ import annotations

import math
import os
from typing import Callable, Mapping, NamedTuple, Sequence

import jax
import numpy as np
from jax.sharding import Mesh, PartitionSpec

from ..core._pytree import array_module, on_host
from ..core.checks import available_cores

__all__ = [
    "BatchPlan",
    "DEFAULT_MEMORY_BUDGET",
    "DEFAULT_CHUNK_PER_DEVICE",
    "DEFAULT_CACHE_PER_DEVICE",
    "LANES",
    "MAX_HOST_DEVICES",
    "memory_budget",
    "chunk_per_device",
    "cache_per_device",
    "execution_settings",
    "batch_devices",
    "share_size",
    "plan_batch",
    "run_batched",
    "default_host_devices",
    "use_host_devices",
    "LOOP_KERNEL_BYTES",
    "use_loop_kernels",
    "loop_kernel_bytes",
    "loop_kernels_enabled",
]

# Bytes one call may use for the state of its batch, by default (the environment
# variable ETC_JAX_MEMORY_BUDGET overrides it): a call holds fewer shares, and a
# share fewer scenarios, where more would not fit.
DEFAULT_MEMORY_BUDGET = 2 * 2**30
# The largest share, by default (ETC_JAX_CHUNK_PER_DEVICE overrides it): the
# scenarios one device runs in one call, so that a share's state stays in the
# CPU's caches from step to step. Measured on a 2-core Xeon (benchmarks/perf.py,
# N = 6, before loop kernels and before shares had one size): throughput peaked
# from about 512 to 2048 scenarios per device and fell by ~20-45% at 8192. 512
# is the share the sweeps ran at N = 6 and 12 (calls of 1024 scenarios on two
# devices), so their tables keep their numbers, and a larger share would leave
# most of such a call's lanes dead. A call of one scenario computes a whole share.
DEFAULT_CHUNK_PER_DEVICE = 512
# Bytes of a share's working set (the step's arrays), at most, by default
# (ETC_JAX_CACHE_PER_DEVICE overrides it): larger networks run in smaller shares,
# so that a step's arrays stay in the cache shared by the cores (here 32 MiB of L3
# for 2 cores), and so that a share whose scenarios have all diverged stops early
# (`simulator._run_steps`) without waiting for a larger one. Measured on the Monte
# Carlo (the same tables byte for byte): at 16 MiB, 256 scenarios per device
# instead of 512 had run 1.17-1.34x faster at N = 50; with the early stop, 8 MiB
# (128 per device at N = 50, 256 at N = 25) was ahead of 16 MiB over the whole
# config in both pairs of runs taken close together (7:47 against 8:23, 9:05-9:17
# against 9:24; README, Sweeps), where it had saved nothing before the early stop.
# An earlier measurement found 16 per device 1.2-1.4x faster than 128 at N = 4096
# (edge lists) and no size better at 16384.
DEFAULT_CACHE_PER_DEVICE = 8 * 2**20
# The smallest share, and shares are powers of two: XLA:CPU computes a loop's last
# element in scalar code when the length is one past a multiple of the vector
# width, and that code can round differently (measured: 1 ulp in float64 at 5 or 9
# scenarios); with whole vectors only, every scenario of a share gets the same
# instructions. A power of two also divides a sweep's calls of 1024 scenarios.
LANES = 16
# The most host (CPU) devices etc_jax asks XLA for by default.
MAX_HOST_DEVICES = 8
_AXIS = "batch"
# What `use_loop_kernels` sets: XLA:CPU compiles a while loop as one kernel when
# its body accesses fewer bytes per iteration than this (jaxlib's default is 1024).
# The threshold is process-wide but XLA applies it loop by loop, so it chooses per
# program from the workload: found by compiling at thresholds in between (the
# loops XLA makes one kernel, read from its optimised HLO), the step loop of the
# target workload (N = 6, shares of 512, float32) accesses about 2 MB per
# iteration, where loop kernels ran 1.5-2.2 times as fast (README, "Devices"),
# and that of a ring of 4096 agents as an edge list (shares of 16) about 50-60 MB,
# whose step is dominated by its kernels' work, which XLA:CPU can spread over the
# cores, not by their dispatch. At 16 MB every program of the shipped sweeps (grid
# and located, N = 6 to 50, float32 and float64, at their shares) has the same
# loops as one kernel as at the 1e9 used before, so their numbers stay; the step
# loop of a large network keeps its kernels. `python -m benchmarks.perf --only
# sparse` measures edge lists at this default, with every loop one kernel and
# without.
LOOP_KERNEL_BYTES = 16_000_000
# What ETC_JAX_HOST_DEVICES and ETC_JAX_LOOP_KERNELS take for "off".
_OFF = ("0", "off", "false", "no")


def _environment(environ):
    return os.environ if environ is None else environ


def _positive_setting(environ, name: str, default: int) -> int:
    text = _environment(environ).get(name, "").strip()
    if not text:
        return default
    try:
        value = int(text)
    except ValueError:
        value = 0
    if value < 1:
        raise ValueError(f"{name} must be a positive number, got {text!r}")
    return value


def memory_budget(environ: Mapping | None = None) -> int:
    """Bytes one call may use for its batch's state: ETC_JAX_MEMORY_BUDGET, else
    `DEFAULT_MEMORY_BUDGET` (read now, from `environ` or the process's environment)."""
    return _positive_setting(environ, "ETC_JAX_MEMORY_BUDGET", DEFAULT_MEMORY_BUDGET)


def chunk_per_device(environ: Mapping | None = None) -> int:
    """The largest share (scenarios per device and call): ETC_JAX_CHUNK_PER_DEVICE,
    else `DEFAULT_CHUNK_PER_DEVICE`."""
    return _positive_setting(environ, "ETC_JAX_CHUNK_PER_DEVICE", DEFAULT_CHUNK_PER_DEVICE)


def cache_per_device(environ: Mapping | None = None) -> int:
    """Bytes of a share's working set, at most: ETC_JAX_CACHE_PER_DEVICE, else
    `DEFAULT_CACHE_PER_DEVICE`."""
    return _positive_setting(environ, "ETC_JAX_CACHE_PER_DEVICE", DEFAULT_CACHE_PER_DEVICE)


def execution_settings(environ: Mapping | None = None) -> dict:
    """The process's settings that choose how a workload is compiled, and so its
    rounding: the three budgets (they set the share) and the threshold below
    which loops are compiled as one kernel (`loop_kernel_bytes`, None: XLA's
    default; `use_loop_kernels`). Two processes with the same
    settings compute every scenario bit for bit alike; a sweep's config hash
    includes them and a Dask worker with other settings is refused."""
    return {"loop_kernels": loop_kernel_bytes(_environment(environ)),
            "memory_budget": memory_budget(environ), "chunk_per_device": chunk_per_device(environ),
            "cache_per_device": cache_per_device(environ)}


class BatchPlan(NamedTuple):
    """How `run_batched` runs a batch: `calls` calls, each of one share of `share`
    scenarios on each of `devices` devices (the last call completed with dead
    scenarios)."""

    batch: int  # the scenarios asked for
    share: int  # scenarios per device and call: the per-device program's batch
    devices: int  # devices per call
    calls: int

    @property
    def chunk(self) -> int:
        """Scenarios per call, dead ones included."""
        return self.share * self.devices

    @property
    def padded(self) -> int:
        """Scenarios computed, dead ones included."""
        return self.chunk * self.calls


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


def share_size(bytes_per_scenario: int, working_bytes_per_scenario: int | None = None,
               environ: Mapping | None = None) -> int:
    """The share `P` of a workload: the largest power of two (at least LANES) that
    is at most `chunk_per_device()`, fits `memory_budget()` with `bytes_per_scenario`
    each and (given the bytes of a scenario's working set) `cache_per_device()`.
    It depends on nothing else, so that one program computes every scenario of the
    workload whatever the batch, its chunks and the devices."""
    environ = _environment(environ)
    limit = min(chunk_per_device(environ), memory_budget(environ) // max(1, bytes_per_scenario))
    if working_bytes_per_scenario is not None:
        limit = min(limit, cache_per_device(environ) // max(1, working_bytes_per_scenario))
    return max(LANES, 1 << (limit.bit_length() - 1) if limit >= 1 else 0)


def plan_batch(batch: int, share: int, n_devices: int, max_batch: int | None = None,
               bytes_per_scenario: int = 0, environ: Mapping | None = None) -> BatchPlan:
    """The calls of a batch of `batch` scenarios in shares of `share`: as many
    devices per call as there are shares, at most `n_devices`, as many as fit
    `memory_budget()` (`bytes_per_scenario` each) and at most `max_batch // share`
    (`max_batch`: the most scenarios per call, in whole shares, at least one)."""
    if max_batch is not None and (isinstance(max_batch, bool) or not isinstance(max_batch, (int, np.integer))
                                  or max_batch < 1):
        raise ValueError(f"max_batch must be a positive int, got {max_batch!r}")
    shares = math.ceil(batch / share)
    per_call = min(n_devices, shares)
    if bytes_per_scenario > 0:
        per_call = min(per_call, max(1, memory_budget(environ) // (share * bytes_per_scenario)))
    if max_batch is not None:
        per_call = min(per_call, max(1, int(max_batch) // share))
    return BatchPlan(batch=batch, share=share, devices=per_call, calls=math.ceil(shares / per_call))


def run_batched(fn: Callable, scenario_and_shared, mechanism, constants, batch: int, *,
                devices=None, max_batch=None, bytes_per_scenario: int = 0,
                working_bytes_per_scenario: int | None = None, prepare: Callable | None = None):
    """Run `fn(sc_batched, sc_shared, mechanism, live, constants, devices=...)` over
    a batch, in the calls of `plan_batch`; returns (the joined outputs, the plan).

    `scenario_and_shared` is (scenario, shared) with `shared` a matching pytree of
    bools (True: one value for every scenario, passed unbatched). Every leaf of
    `mechanism` and the batched leaves of the scenario have the batch axis first.
    `live` is a bool per scenario of the call: False for the dead ones that
    complete the last share (copies of the batch's first scenario), which `fn`
    must leave out of every other scenario's arithmetic.
    `prepare(sc_batched, sc_shared, mechanism)`, if given, makes each call's
    `mechanism` argument from its (completed) chunk, on one device, before the
    chunk is split over the devices; calls have one size, so it compiles once too.
    """
    scenario, shared = scenario_and_shared
    devs = batch_devices(devices)
    plan = plan_batch(batch, share_size(bytes_per_scenario, working_bytes_per_scenario), len(devs),
                      max_batch, bytes_per_scenario)
    devs = devs[:plan.devices]
    chunk = plan.chunk
    sc_batched, sc_shared = split(scenario, shared)
    whole = plan.calls == 1 and plan.padded == batch  # one call, no dead scenarios
    # Chunks are cut and completed on the host, and results are joined there (see
    # `on_host`): jax.numpy would compile a slice, pad or concatenate per leaf shape.
    inputs = (sc_batched, mechanism) if whole else on_host((sc_batched, mechanism))
    outs = []
    for i in range(plan.calls):
        start = i * chunk
        if whole:
            args = inputs
        else:
            args = jax.tree_util.tree_map(lambda a: _rows(a, start, chunk), inputs)
        live = np.arange(start, start + chunk) < batch
        per_scenario = args[1] if prepare is None else prepare(args[0], sc_shared, args[1])
        # Every call is dispatched before any result is waited for.
        outs.append(fn(args[0], sc_shared, per_scenario, live, constants, devices=devs))
    # Results come back to the host as numpy arrays. A result spread over several
    # devices is gathered shard by shard, with no collective between the devices:
    # joining chunks still spread over them would compile to an all-to-all, whose
    # rendezvous XLA:CPU aborts the process on (after 40 s) when a loaded machine
    # keeps one device's thread away (seen at N = 16384 on 2 busy cores).
    outs = on_host(outs)
    out = outs[0] if plan.calls == 1 else jax.tree_util.tree_map(lambda *a: _concatenate(a), *outs)
    if plan.padded != batch:
        out = jax.tree_util.tree_map(lambda a: a[:batch], out)
    return out, plan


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


def _rows(a, start, size):
    """Rows `start` to `start + size` of `a` along axis 0, completed past its end
    with copies of its first row: the same rows whatever the cut."""
    part = a[start:start + size]
    n = part.shape[0]
    if n == size:
        return part
    xp = array_module(a)
    return xp.concatenate([part, xp.broadcast_to(a[:1], (size - n,) + a.shape[1:])])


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
        cores = available_cores()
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
    """Ask XLA:CPU to compile each small while loop of a program as one kernel; call
    it before JAX's first computation.

        import etc_jax
        etc_jax.use_loop_kernels()

    XLA:CPU (since jaxlib 0.7) runs a program as a sequence of kernels, each
    dispatched on its own, and a while loop (the scan over grid steps) as its body's
    kernels once per iteration, unless the body accesses fewer than
    `xla_cpu_small_while_loop_byte_threshold` bytes (1024 by default): then the loop
    is compiled as one kernel. A step of a batch of thousands of scenarios
    accesses more, so every step paid its dispatches. This sets the threshold to
    `LOOP_KERNEL_BYTES` (`--xla_backend_extra_options=...` appended to XLA_FLAGS):
    the step loops of small networks become one kernel, those of large networks
    (whose dispatches are a small part of a step, and whose kernels XLA:CPU can
    spread over the cores) keep theirs, and so do loops whose bodies scatter, sort
    or call a library. XLA decides loop by loop, so the choice follows the workload of each
    program, never the batch or its cut (docs/execution.md). Measured (README,
    "Devices"): grid runs 1.5-2.2 times as fast, the same numbers bit for bit in
    every comparison but the dynamic ETM of the Monte Carlo sweep, whose rounding
    moved (so: equal up to rounding); located runs 1.0-1.3 times, and their rounding
    differs (most likely XLA's own sin and exp under `jax.vmap`, which the other
    code generator computes differently), which event sequences amplify; a sweep's
    config hash therefore includes the threshold (`execution_settings`).

    ETC_JAX_LOOP_KERNELS takes on (the default), off, or a threshold in bytes (e.g.
    1000000000: every loop that can be one kernel); anything else is a
    ValueError. Leaves XLA_FLAGS alone when it sets xla_backend_extra_options
    already (the user's choice) or the variable is off. Returns True when it
    changed XLA_FLAGS. Raises RuntimeError when it would change them after JAX's
    backends have started (XLA reads XLA_FLAGS once, then). Other backends ignore it.
    """
    flags = environ.get("XLA_FLAGS", "")
    setting = environ.get("ETC_JAX_LOOP_KERNELS", "").strip().lower()
    threshold = LOOP_KERNEL_BYTES
    if setting not in _OFF + ("", "1", "on", "true", "yes"):
        if not setting.isdigit():
            raise ValueError(f"ETC_JAX_LOOP_KERNELS must be on, off or a number of bytes, "
                             f"got {environ['ETC_JAX_LOOP_KERNELS']!r}")
        threshold = int(setting)
    if "xla_backend_extra_options" in flags or setting in _OFF:
        return False
    if _backends_started():
        raise RuntimeError(
            "etc_jax.use_loop_kernels() must run before JAX's first computation: XLA has read "
            "XLA_FLAGS already. Call it right after the imports, or set ETC_JAX_LOOP_KERNELS=off.")
    environ["XLA_FLAGS"] = f"{flags} --xla_backend_extra_options={_LOOP_OPTION}={threshold}".strip()
    return True


def loop_kernel_bytes(environ=os.environ) -> int | None:
    """The small-loop threshold XLA_FLAGS sets (`use_loop_kernels`, or the user's own
    value), or None where it sets none (XLA's default of 1024 bytes)."""
    for flag in environ.get("XLA_FLAGS", "").split():
        if flag.startswith("--xla_backend_extra_options="):
            for option in flag.split("=", 1)[1].split(","):
                name, _, value = option.partition("=")
                if name.strip() == _LOOP_OPTION:
                    try:
                        return int(value)
                    except ValueError:
                        return None
    return None


def loop_kernels_enabled(environ=os.environ) -> bool:
    """Whether XLA_FLAGS sets XLA:CPU's small-loop threshold (`loop_kernel_bytes`):
    located runs, and some grid runs, then round differently (README, "Devices"),
    so a sweep's chunks are keyed by it (`execution_settings`)."""
    return loop_kernel_bytes(environ) is not None


def _backends_started() -> bool:
    from jax._src import xla_bridge  # no public way to ask (jax 0.10)

    return xla_bridge.backends_are_initialized()


def _has_cpu() -> bool:
    try:
        jax.devices("cpu")
        return True
    except RuntimeError:
        return False
