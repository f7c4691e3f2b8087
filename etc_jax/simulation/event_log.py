"""The event log: each broadcast of a run (and, with a channel, each loss and
delivery) in a fixed buffer that rides in the carry, and its long table on the host.

`simulate(..., record_events=K)` adds the `EventLog` metric. Inside the compiled
run its state is `Records`: K *records*, each one step's (or one located
instant's) events of one kind as a bit mask over the agents (`agent_bits`), with
the grid step, the offset into it and the kind. A step writes its records at the
scenario's running index with one scatter (`append`); records past K are not
kept but still counted, as are their events. On the host (`to_host`) the records
become events, one per agent, in the order they were recorded, and the first K
events are kept (`HostLog`: `dropped` counts the rest, never silently).
docs/semantics/event-log.md.

Times: an event's time is its step k times dt plus its offset, computed on the
host in float64 (so a float32 run late in its horizon keeps the grid's times
exact). On the grid the offset is 0: a broadcast at the start of step k is at
t_k = k dt (the one at t = 0 included). Located events keep the located instant's
offset into its step. With a channel (grid only), each broadcast has a `lost`
entry (dropped by the channel, at the broadcast's time) or a `delivered` one at
t_{k+D}, the grid time its neighbours first use it (D the delay in steps; the
t = 0 broadcast is held by everybody from the start, delivered at 0); a
delivery at or after T, outside the run, has no entry.

Trade-offs taken:
- A record holds a step's events of one kind as bits, so a grid step writes one
  record (three with a channel) whatever the number of agents that fire, and a
  located step at most `cap + 1` (one per instant: the instant t_k and each located
  one; a cascade's rounds share their instant's record). The price: K records can
  hold more than K events, which the host trims to K.
- The write is a scatter at a per-scenario index (in the batch-last evaluator of
  grid runs, a loop over the updates that land: `etc_jax.execution._batch_last._scatter`).
  XLA:CPU does not compile a step loop whose body scatters or loops again as one
  kernel (`etc_jax.execution.sharding.use_loop_kernels`), and a located step flushes
  `cap + 1` records per scenario, so a run with the log is slower than one
  without; `python -m benchmarks.perf --only event_log` measures by how much. Without
  `record_events` nothing of this is in the program.
"""

from __future__ import annotations

import math
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
from jax import lax
from jax.custom_batching import custom_vmap

__all__ = ["KINDS", "BROADCAST", "LOST", "DELIVERED", "Records", "EventLog", "HostLog", "StepRecords",
           "check_capacity", "agent_bits", "append", "append_batched", "recording", "to_host", "frame", "bytes_per_scenario"]

KINDS = ("broadcast", "lost", "delivered")
BROADCAST, LOST, DELIVERED = 0, 1, 2
_BITS = 32  # agents per word of a record's mask (uint32)


def check_capacity(record_events):
    """`record_events` as an int (None stays None), or a one-line ValueError."""
    if record_events is None:
        return None
    if isinstance(record_events, bool) or not isinstance(record_events, (int, np.integer)) or record_events < 1:
        raise ValueError(f"record_events must be None or a positive int, got {record_events!r}")
    return int(record_events)


def words(n_agents: int) -> int:
    """uint32 words of a record's agent mask."""
    return -(-n_agents // _BITS)


def agent_bits(mask):
    """(N,) bool -> (W,) uint32: bit i % 32 of word i // 32 is set where agent i is."""
    n = mask.shape[-1]
    bits = jnp.left_shift(jnp.uint32(1), jnp.arange(min(n, _BITS), dtype=jnp.uint32))
    if n <= _BITS:
        return jnp.sum(jnp.where(mask, bits, jnp.uint32(0)), dtype=jnp.uint32)[None]
    pad = words(n) * _BITS - n
    m = jnp.concatenate([mask, jnp.zeros((pad,), bool)]).reshape(words(n), _BITS)
    return jnp.sum(jnp.where(m, bits, jnp.uint32(0)), axis=1, dtype=jnp.uint32)


class Records(NamedTuple):
    """The log inside a run: K records and the running counts."""

    step: Any  # (K,) int32 grid step of each record
    offset: Any  # (K,) float offset into that step (seconds; 0 on the grid)
    kind: Any  # (K,) int8 index into KINDS
    agents: Any  # (K, W) uint32 agent mask (`agent_bits`)
    count: Any  # () int32 records written, kept or not (kept: the first K)
    events: Any  # () int32 events of all records written


class StepRecords(NamedTuple):
    """One located step's records, in order (`etc_jax.simulation.events`): at most `cap + 1`."""

    offset: Any  # (M,) offset of each instant into the step
    agents: Any  # (M, W) uint32 who fired there
    events: Any  # (M,) int32 how many fired there
    logged: Any  # () int32 records used (the first `logged`)


def empty_step_records(size: int, n_agents: int, dtype) -> StepRecords:
    """M = `size` unused records of a located step."""
    return StepRecords(jnp.zeros((size,), dtype), jnp.zeros((size, words(n_agents)), jnp.uint32),
                       jnp.zeros((size,), jnp.int32), jnp.zeros((), jnp.int32))


def log_instant(records: StepRecords, mask, h) -> StepRecords:
    """`mask`'s broadcasts at offset h into the step: added to the last record when
    that is at the same instant (a cascade's later round), else a new record.
    Written with one-hot masks (elementwise over a batch)."""
    j = jnp.arange(records.offset.shape[0])
    fired = jnp.any(mask)
    last = records.logged - 1
    same = (records.logged > 0) & (jnp.sum(jnp.where(j == last, records.offset, 0)) == h)
    hot = (j == jnp.where(same, last, records.logged)) & fired
    bits = agent_bits(mask)
    return StepRecords(
        offset=jnp.where(hot, h, records.offset),
        agents=records.agents | jnp.where(hot[:, None], bits[None, :], jnp.uint32(0)),
        events=records.events + jnp.where(hot, jnp.sum(mask, dtype=jnp.int32), 0),
        logged=records.logged + (fired & ~same).astype(jnp.int32))


def append(records: Records, step, offset, kind, agents, events, valid) -> Records:
    """M records (leading axis M of every argument; `valid`: which to write) at the
    running index, in order; beyond K they are dropped but counted."""
    capacity = records.step.shape[0]
    valid = valid & (events > 0)
    position = records.count + jnp.cumsum(valid, dtype=jnp.int32) - 1
    index = jnp.where(valid & (position < capacity), position, capacity)  # out of bounds: dropped

    def put(buffer, values):
        return buffer.at[index].set(values.astype(buffer.dtype), mode="drop")

    return Records(step=put(records.step, step), offset=put(records.offset, offset),
                   kind=put(records.kind, kind), agents=put(records.agents, agents),
                   count=records.count + jnp.sum(valid, dtype=jnp.int32),
                   events=records.events + jnp.sum(jnp.where(valid, events, 0), dtype=jnp.int32))


def _flat_writes(buffer, index, values, size):
    """`buffer` (size, K, *rest) with rows `index` (size, M) of each scenario set to
    `values` (size, M, *rest) where in range: the updates that land written one by
    one (a dynamic_update_slice of one element each) on the buffer seen flat, in a
    loop of as many iterations (see `etc_jax.execution._batch_last._scatter`, the same
    under the batch-last evaluator)."""
    rows, rest = buffer.shape[1], math.prod(buffer.shape[2:])
    m = index.shape[1]
    index = jnp.where((index >= 0) & (index < rows), index, rows)
    scenario = jnp.arange(size, dtype=jnp.int32)[:, None, None]
    flat = ((scenario * rows + index[:, :, None]) * rest + jnp.arange(rest, dtype=jnp.int32)).reshape(-1)
    values = values.astype(buffer.dtype).reshape(size * m * rest)
    inside = (index < rows)[:, :, None].repeat(rest, axis=2).reshape(-1)
    order = jnp.argsort(jnp.where(inside, 0, 1).astype(jnp.int32), stable=True)

    def put(j, flat_buffer):
        k = order[j]
        return lax.dynamic_update_slice(flat_buffer, values[k][None], (flat[k],))

    return lax.fori_loop(0, jnp.sum(inside, dtype=jnp.int32), put, buffer.reshape(-1)).reshape(buffer.shape)


@custom_vmap
def append_batched(records: Records, step, offset, kind, agents, events, valid) -> Records:
    """`append` whose batched form (under `jax.vmap`, as located runs are) writes
    the records that land one by one (`_flat_writes`), not as a batched scatter,
    which XLA:CPU ran at a cost growing with the buffer's length."""
    return append(records, step, offset, kind, agents, events, valid)


@append_batched.def_vmap
def _append_batched_vmap(axis_size, in_batched, records, step, offset, kind, agents, events, valid):
    args = (records, step, offset, kind, agents, events, valid)
    records, step, offset, kind, agents, events, valid = jax.tree_util.tree_map(
        lambda a, b: a if b else jnp.broadcast_to(a, (axis_size,) + jnp.shape(a)), args, tuple(in_batched))
    capacity = records.step.shape[1]
    valid = valid & (events > 0)
    position = records.count[:, None] + jnp.cumsum(valid, axis=1, dtype=jnp.int32) - 1
    index = jnp.where(valid & (position < capacity), position, capacity)

    def put(buffer, values):
        return _flat_writes(buffer, index, values, axis_size)

    out = Records(step=put(records.step, step), offset=put(records.offset, offset),
                  kind=put(records.kind, kind), agents=put(records.agents, agents),
                  count=records.count + jnp.sum(valid, axis=1, dtype=jnp.int32),
                  events=records.events + jnp.sum(jnp.where(valid, events, 0), axis=1, dtype=jnp.int32))
    return out, jax.tree_util.tree_map(lambda _: True, out)


class EventLog(NamedTuple):
    """The `event_log` field of `SimulationResult` (`Records`, made a `HostLog` by
    `simulate`): up to `capacity` records of broadcasts, losses and deliveries.
    `n_steps`: the run's steps (a delivery at or after T gets no entry);
    `located`: events located in continuous time (`StepInfo.records`)."""

    capacity: int
    n_steps: Any
    located: bool = False

    def init(self, start):
        n, k = start.sc.n_agents, self.capacity
        zero = jnp.zeros((), jnp.int32)
        return Records(step=jnp.zeros((k,), jnp.int32), offset=jnp.zeros((k,), start.sc.dtype),
                       kind=jnp.zeros((k,), jnp.int8), agents=jnp.zeros((k, words(n)), jnp.uint32),
                       count=zero, events=zero)

    def update(self, records, info):
        if self.located:
            r = info.records
            m = r.offset.shape[0]
            return append_batched(records, jnp.broadcast_to(info.k, (m,)), r.offset,
                                  jnp.full((m,), BROADCAST, jnp.int8), r.agents, r.events, jnp.arange(m) < r.logged)
        fire = info.fire
        count = jnp.sum(fire, dtype=jnp.int32)
        zero = jnp.zeros((), records.offset.dtype)
        if info.lost is None:
            return append(records, info.k[None], zero[None], jnp.full((1,), BROADCAST, jnp.int8),
                          agent_bits(fire)[None], count[None], jnp.ones((1,), bool))
        lost = info.lost
        arrives = fire & ~lost
        delivery = jnp.where(info.k == 0, 0, info.k + info.delay_steps)
        steps = jnp.stack([info.k, info.k, delivery])
        return append(records, steps, jnp.zeros((3,), zero.dtype),
                      jnp.asarray([BROADCAST, LOST, DELIVERED], jnp.int8),
                      jnp.stack([agent_bits(fire), agent_bits(lost), agent_bits(arrives)]),
                      jnp.stack([count, jnp.sum(lost, dtype=jnp.int32), jnp.sum(arrives, dtype=jnp.int32)]),
                      jnp.stack([jnp.ones((), bool), jnp.ones((), bool), delivery < self.n_steps]))

    def finalize(self, records, end):
        return dict(event_log=records)


def recording(metrics) -> bool:
    """Whether `metrics` (a simulator's metric tuple) keep an event log."""
    return any(isinstance(m, EventLog) for m in metrics)


def bytes_per_scenario(capacity, n_agents: int, dtype) -> int:
    """The memory of one scenario's log (0 without one)."""
    if capacity is None:
        return 0
    return capacity * (4 + jnp.dtype(dtype).itemsize + 1 + 4 * words(n_agents))


class HostLog(NamedTuple):
    """A run's event log on the host (`SimulationResult.event_log`), per scenario
    (a leading batch axis for a batch): the first K events in the order recorded
    (by step; within a step a grid run's broadcasts, then losses, then deliveries,
    each by agent; a located run's instants in order). Entries past `count` are
    padding (time NaN, agent and kind -1). `frame` (or `SimulationResult.events`)
    gives the long table."""

    time: Any  # (..., K) float64 seconds
    agent: Any  # (..., K) int32
    kind: Any  # (..., K) int8 index into KINDS
    count: Any  # (...) int64 events kept
    dropped: Any  # (...) int64 events that happened after the buffer was full (0: the log is complete)

    @property
    def full(self):
        """Per scenario: some events were not kept (`dropped` > 0)."""
        return np.asarray(self.dropped) > 0


def to_host(records: Records, dt: float, n_agents: int) -> HostLog:
    """`Records` (numpy, any leading batch axes) -> `HostLog`: the records' events
    one per agent, the first K of each scenario kept."""
    step = np.asarray(records.step)
    lead, capacity = step.shape[:-1], step.shape[-1]
    flat = [np.asarray(a).reshape((-1,) + np.shape(a)[len(lead):]) for a in records]
    step, offset, kind, agents, count, events = flat
    b = step.shape[0]
    time = np.full((b, capacity), np.nan)
    agent = np.full((b, capacity), -1, np.int32)
    kinds = np.full((b, capacity), -1, np.int8)
    kept = np.zeros(b, np.int64)
    shifts = np.arange(_BITS, dtype=np.uint32)
    for s in range(b):
        used = int(min(count[s], capacity))
        if used == 0:  # no event at all (e.g. the open loop): nothing to expand
            continue
        bits = (agents[s, :used, :, None] >> shifts) & 1  # (records, W, 32)
        mask = bits.reshape(used, -1)[:, :n_agents].astype(bool)
        rec, who = np.nonzero(mask)  # record order, then agent
        rec, who = rec[:capacity], who[:capacity]
        n = len(rec)
        time[s, :n] = step[s, rec].astype(np.float64) * dt + offset[s, rec].astype(np.float64)
        agent[s, :n] = who
        kinds[s, :n] = kind[s, rec]
        kept[s] = n
    dropped = events.astype(np.int64) - kept
    shape = lambda a: a.reshape(lead + a.shape[1:])  # noqa: E731
    return HostLog(shape(time), shape(agent), shape(kinds), kept.reshape(lead), dropped.reshape(lead))


def frame(log: HostLog):
    """The long table of a `HostLog`: one row per event, columns `scenario`,
    `agent`, `time` (seconds), `kind` ("broadcast", "lost", "delivered"), sorted
    by scenario and time (events at one time in the order recorded)."""
    import pandas as pd

    time = np.asarray(log.time)
    if time.ndim == 1:
        log = HostLog(*(np.asarray(a)[None] for a in log))
        time = log.time
    count = np.asarray(log.count)
    keep = np.arange(time.shape[-1])[None, :] < count[:, None]
    scenario = np.broadcast_to(np.arange(time.shape[0])[:, None], time.shape)
    table = pd.DataFrame({
        "scenario": scenario[keep].astype(np.int64),
        "agent": np.asarray(log.agent)[keep].astype(np.int64),
        "time": time[keep],
        "kind": pd.Categorical.from_codes(np.asarray(log.kind)[keep].astype(np.int64), categories=list(KINDS)),
    })
    return table.sort_values(["scenario", "time"], kind="stable", ignore_index=True)
