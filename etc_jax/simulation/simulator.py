"""The fixed-step simulator: one `lax.scan` over steps, triggers as masks, a batch at once.

Semantics (README, Modelling choices, "Fixed-step semantics"): one grid step is
`etc_jax.simulation.step.grid_step` with the exact `HardGate` (fire where the trigger
function is >= 0), shared with the smoothed simulator (`etc_jax.simulation.smooth`), and the
metrics of `SimulationResult` are the small objects of `etc_jax.simulation.metrics`, updated
after every step. On the grid t_k = k dt, k = 0..n-1 with n = round(T / dt).

The simulator knows only the Mechanism interface (`etc_jax.mechanisms.base`) and
the dynamics' `f(x, v)`; it imports no particular mechanism. `_simulate_one` is
written for one scenario; `_run_batch` runs it over a batch. How it runs (not
what it computes) is set by `ExecutionOptions` (`etc_jax.execution.options`).

Trade-offs taken:
- Metrics live in the scan carry, so memory is O(B N) plus the Laplacians; a
  trajectory is stored only when asked for, decimated by a nested scan.
- A diverged scenario keeps its last finite state (it "stops advancing").
  Scenarios never share arithmetic, so one blow-up cannot reach its neighbours in
  the batch.
- The batch axis is the last (minor) axis of every array inside the scan, not the
  first as `jax.vmap` would have it: with N = 6 agents the minor axis would
  otherwise be 6 long, and XLA:CPU vectorises along the minor axis.
  `etc_jax.execution._batch_last.vmap_last` evaluates the one-scenario program that way
  (and writes small matrix products and sums over agents out, so that they fuse).
- Leaves shared by the batch (one Laplacian for all scenarios, as in a sweep over
  initial states) are passed once, not once per scenario.
- A single scenario runs as a batch of one, so single and batched runs go through
  the same program. Batches are split over devices and chunks by
  `etc_jax.execution.sharding`, in shares of one size per workload, so neither changes
  any number.
"""

from __future__ import annotations

import dataclasses
import functools
import math
import warnings
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
from jax import lax

from ..problem import channel as _channel
from . import event_log as _event_log
from . import events as _events
from . import methods as _methods
from . import metrics as _metrics
from ..execution import sharding
from ..execution._batch_last import any_in_batch, per_scenario, vmap_last
from ..core._pytree import concrete, on_host
from ..core.checks import available_cores
from .event_modes import EVENTS, MAX_EVENTS_PER_STEP, Grid, Located, event_mode
from ..mechanisms.base import Mechanism
from ..execution.options import ExecutionOptions
from ..problem.scenario import Scenario
from .step import End, HardGate, grid_step, initial_carry, tracking_error
from .time_grid import MAX_STEPS, grid_steps  # noqa: F401 (MAX_STEPS: simulator.MAX_STEPS as before)

__all__ = [
    "simulate",
    "execution_plan",
    "step_function",
    "bind_batch",
    "grid_steps",
    "SimulationResult",
    "FinalState",
    "Trajectory",
    "ExecutionOptions",
    "METHODS",
    "EVENTS",
    "MAX_EVENTS_PER_STEP",
    "SETTLING_TOLERANCE",
    "DIVERGENCE_BOUND",
    "EventLogFull",
]

METHODS = _methods.NAMES
# Settling: e(t) <= tol for the rest of the horizon (docs/model.md).
SETTLING_TOLERANCE = 1e-2
# A scenario has diverged when a state is non-finite or e(t) exceeds this bound.
DIVERGENCE_BOUND = 1e6
class FinalState(NamedTuple):
    """The state at T: followers' `x`, `v`, the leader's, and the mechanism's own state."""

    x: Any
    v: Any
    leader_x: Any
    leader_v: Any
    mechanism: Any  # the mechanism's own state (e.g. AdaptiveState(w, c, d))


class Trajectory(NamedTuple):
    """Samples at t = 0, r dt, 2 r dt, ... and T (r = record_every).

    `broadcasts[j]` counts each agent's broadcasts at grid times in
    [time[j-1], time[j]) (0 for the first sample).
    """

    time: Any
    x: Any
    v: Any
    leader_x: Any
    leader_v: Any
    mechanism: Any
    error: Any
    broadcasts: Any


class SimulationResult(NamedTuple):
    """What `simulate` returns, per scenario (numpy arrays; a leading batch axis for a batch).

    Each field is described next to it; `triggers_total` is the broadcasts of all agents.
    """

    triggers: Any  # (N,) int32, broadcasts per agent including the one at t = 0
    settling_time: Any  # first grid time after which e <= tol to T; NaN if not settled
    settled: Any  # e(T) <= tol and not diverged
    final_error: Any  # e(T); inf when diverged
    max_error: Any  # max over the grid of e(t); inf when diverged
    diverged: Any  # a state became non-finite or e > DIVERGENCE_BOUND
    diverged_time: Any  # grid time of the step that diverged; NaN if none
    min_inter_event: Any  # smallest gap between two broadcasts of one agent; inf if none
    resolution_limited: Any  # (N,) broadcasts exactly one step after the previous one
    lost: Any  # (N,) int32, broadcasts lost by the channel (0 on the ideal channel)
    zeno_suspected: Any  # located events: the cap per step was reached in a step that did not diverge, and the
    # run did not diverge with cause "step" (False on the grid; docs/integration.md, "Zeno flags")
    event_overflow: Any  # int32, grid steps where the cap of located events was reached (0 on the grid)
    diverged_cause: Any  # "" (not diverged), "step" (the integrator's step did not resolve the dynamics) or
    # "state" (the solution grew past the bound with the step resolved); docs/integration.md
    unresolved_steps: Any  # int32, grid steps where method="dopri5" forced a sub-step that failed its tolerance
    control_energy: Any  # integral of sum_i u_i^2 dt
    gain: Any  # the constant coupling gain used (NaN when adaptive)
    final_state: FinalState
    extra: dict  # the mechanism's own final metrics (per agent)
    trajectory: Trajectory | None
    # `simulate(record_events=K)`: the run's events (`etc_jax.simulation.event_log.HostLog`:
    # times, agents, kinds, count, dropped); None without. docs/semantics/event-log.md.
    event_log: Any = None

    @property
    def triggers_total(self):
        """Broadcasts of all agents, including those at t = 0."""
        return self.triggers.sum(axis=-1)

    @property
    def events(self):
        """The event log as a long pandas DataFrame (`scenario`, `agent`, `time`,
        `kind`; `etc_jax.simulation.event_log.frame`); needs `simulate(..., record_events=K)`."""
        if self.event_log is None:
            raise ValueError("this result has no event log: pass record_events=K to simulate")
        return _event_log.frame(self.event_log)


def simulate(
    scenario: Scenario,
    mechanism: Mechanism,
    T: float = 30.0,
    dt: float = 1e-3,
    *,
    method: str = "rk4",
    rtol: float | None = None,
    atol: float | None = None,
    max_substeps: int | None = None,
    events: str | Grid | Located = "grid",
    max_events_per_step: int | None = None,
    record_every: int | None = None,
    record_events: int | None = None,
    tol: float = SETTLING_TOLERANCE,
    divergence_bound: float = DIVERGENCE_BOUND,
    max_batch: int | None = None,
    devices=None,
    options: ExecutionOptions | None = None,
    channel: _channel.Channel | None = None,
    key=None,
) -> SimulationResult:
    """Simulate `mechanism` on `scenario` (or on a batch) over [0, T] with step dt.
    The result's fields are numpy arrays on the host.

    A batched scenario, or mechanism parameters with one value per scenario, run as
    one compiled call; every result field then gains a leading batch axis. Calling
    again with other values of the same shapes does not recompile, nor does
    another T or dt (except with `record_every`, whose samples have a length, and
    with a delaying channel, whose buffer has one slot per step of delay).

    Execution (the results do not depend on it, bit for bit): each device computes
    its part of a call as a share of a fixed number of scenarios, which depends on
    the workload alone (what one scenario needs, and the budgets
    `etc_jax.execution.sharding.chunk_per_device`, `cache_per_device` and `memory_budget`,
    read from the environment); the last share is completed with dead scenarios.
    The shares are split over `devices` (default: every local JAX device) and run
    in calls of at most `max_batch` scenarios, in whole shares (at least one share:
    a smaller `max_batch` saves nothing). `execution_plan` says how a call will run;
    docs/execution.md.
    `options` (`ExecutionOptions`, default: the fastest measured) sets how the
    program is built, never what it computes beyond rounding.

    `channel` (`etc_jax.Channel`, default None: the ideal channel): delays,
    dropouts, quantisation and measurement noise (README, "Imperfect channels").
    `key` (a `jax.random.key`, or one per scenario): required when the channel
    draws random numbers (dropout or noise > 0), otherwise ignored; scenario r of
    a batch draws from `fold_in(key, r)` (a single scenario is r = 0).

    `events`: `Grid()` or "grid" (default) checks triggers at grid times t_k = k dt
    only; `Located(max_per_step=32)` or "located" finds each trigger's instant in
    continuous time, with at most `max_per_step` located events per grid step and
    scenario (docs/semantics/located-events.md). `max_events_per_step` is the older
    spelling of `Located(max_per_step=...)`, for the names only.

    `method`: "rk4" (default) or "euler", one fixed step per grid step (between
    located events, one step per interval); or "dopri5", Dormand-Prince 5(4) with
    error control in sub-steps inside each grid step, to relative and absolute
    tolerances `rtol` and `atol` (defaults `etc_jax.simulation.methods.DEFAULT_RTOL`, 1e-6,
    and `DEFAULT_ATOL`, 1e-8), at most `max_substeps` attempts per grid step
    (default `DEFAULT_MAX_SUBSTEPS`, 256): past it the rest of the step is one
    sub-step without error control, counted in `unresolved_steps`. rtol, atol and
    max_substeps are for "dopri5" only (an error with a fixed step).
    docs/integration.md.

    `record_events` (a positive int K, default None: no log): keep each
    scenario's first K events (broadcasts; with a channel also losses and
    deliveries) in `SimulationResult.event_log`, as a table in
    `SimulationResult.events`; events past K are counted in `event_log.dropped`
    and warned about (`EventLogFull`). docs/semantics/event-log.md.
    """
    if not isinstance(scenario, Scenario):
        raise ValueError(f"scenario must be a Scenario, got {type(scenario).__name__}")
    if not isinstance(mechanism, Mechanism):
        raise ValueError(f"mechanism must be a Mechanism, got {type(mechanism).__name__}")
    n_steps = grid_steps(T, dt)
    # A switching scenario's dwell is a multiple of dt in both modes (switches at grid times).
    scenario.check_step(dt)
    mechanism.check_scenario(scenario)
    method = _check_method(method, rtol, atol, max_substeps, scenario.dtype)
    mode = event_mode(events, max_events_per_step)
    events = mode.name
    max_events_per_step = mode.max_per_step if isinstance(mode, Located) else MAX_EVENTS_PER_STEP
    if events == "grid":
        # Located events need no grid alignment (e.g. a period that is not a multiple of dt).
        mechanism.check_step(dt)
    if events == "located" and channel is not None:
        raise ValueError("channel= is not supported with events='located'; use events='grid'")
    if record_every is not None:
        if isinstance(record_every, bool) or not isinstance(record_every, (int, np.integer)):
            raise ValueError(f"record_every must be None or a positive int, got {record_every!r}")
        if record_every < 1:
            raise ValueError(f"record_every must be a positive int, got {record_every}")
        record_every = int(record_every)
    record_events = _event_log.check_capacity(record_events)
    for name, value in (("tol", tol), ("divergence_bound", divergence_bound)):
        if not (np.isfinite(value) and value > 0):
            raise ValueError(f"{name} must be positive and finite, got {value}")
    if options is None:
        options = ExecutionOptions()
    elif not isinstance(options, ExecutionOptions):
        raise ValueError(f"options must be an etc_jax.ExecutionOptions, got {type(options).__name__}")
    if devices is None:
        _hint_host_devices()

    if channel is not None and not isinstance(channel, _channel.Channel):
        raise ValueError(f"channel must be an etc_jax.Channel or None, got {type(channel).__name__}")
    batch, size, scenario, shared_sc, mechanism_and_links, plan = _batch_inputs(
        scenario, mechanism, channel, key, dt, n_steps)
    constants = (*(np.asarray(c, scenario.dtype) for c in (dt, tol, divergence_bound)),
                 np.asarray(n_steps, np.int32))
    structural = record_every is not None or options.scan_unroll != 1
    static = dict(static_steps=n_steps if structural else None, method=method, record_every=record_every,
                  options=options, plan=plan,
                  located=None if events == "grid" else max_events_per_step, record_events=record_events)
    nbytes, working = _scenario_bytes(scenario, shared_sc, mechanism_and_links, plan, n_steps, record_every)
    log_bytes = _event_log.bytes_per_scenario(record_events, scenario.n_agents, scenario.dtype)
    nbytes, working = nbytes + log_bytes, working + log_bytes
    result, _ = sharding.run_batched(
        functools.partial(_run_batch, **static),
        (scenario, shared_sc), mechanism_and_links, constants, size,
        devices=devices, max_batch=max_batch, bytes_per_scenario=nbytes,
        working_bytes_per_scenario=working, prepare=_bind_chunk,
    )
    if batch is None:
        result = jax.tree_util.tree_map(lambda a: a[0], result)
    if record_events is not None:
        result = result._replace(event_log=_host_log(result.event_log, dt, scenario.n_agents, record_events))
    return result._replace(diverged_cause=_cause_names(result.diverged_cause))


class EventLogFull(UserWarning):
    """Some scenario had more events than `simulate(record_events=K)` keeps."""


def _host_log(records, dt, n_agents, capacity):
    """The log's `Records` as a `HostLog`, with a warning when some scenario's is full."""
    log = _event_log.to_host(records, float(dt), n_agents)
    full = np.atleast_1d(log.dropped) > 0
    if full.any():
        warnings.warn(f"record_events={capacity}: the event log of {int(full.sum())} scenario(s) is full; "
                      f"{int(np.sum(log.dropped))} later events were not kept (event_log.dropped)",
                      EventLogFull, stacklevel=3)
    return log


def execution_plan(scenario: Scenario, mechanism: Mechanism, T: float = 30.0, dt: float = 1e-3, *,
                   record_every: int | None = None, max_batch: int | None = None, devices=None,
                   channel: _channel.Channel | None = None, key=None,
                   record_events: int | None = None) -> sharding.BatchPlan:
    """How `simulate` with these arguments runs its batch, without running it: the
    share of scenarios each device computes per call (one program shape per
    workload: docs/execution.md), the devices per call and the calls
    (`etc_jax.execution.sharding.BatchPlan`). A diagnostic; the results never depend on it."""
    if not isinstance(scenario, Scenario):
        raise ValueError(f"scenario must be a Scenario, got {type(scenario).__name__}")
    if not isinstance(mechanism, Mechanism):
        raise ValueError(f"mechanism must be a Mechanism, got {type(mechanism).__name__}")
    if record_every is not None and (isinstance(record_every, bool) or not isinstance(record_every, (int, np.integer))
                                     or record_every < 1):
        raise ValueError(f"record_every must be None or a positive int, got {record_every!r}")
    n_steps = grid_steps(T, dt)
    _, size, scenario, shared_sc, mechanism_and_links, plan = _batch_inputs(
        scenario, mechanism, channel, key, dt, n_steps)
    nbytes, working = _scenario_bytes(scenario, shared_sc, mechanism_and_links, plan, n_steps, record_every)
    log_bytes = _event_log.bytes_per_scenario(_event_log.check_capacity(record_events), scenario.n_agents,
                                              scenario.dtype)
    nbytes, working = nbytes + log_bytes, working + log_bytes
    return sharding.plan_batch(size, sharding.share_size(nbytes, working), len(sharding.batch_devices(devices)),
                               max_batch, nbytes)


def _batch_inputs(scenario, mechanism, channel, key, dt, n_steps):
    """(batch or None, its size, the scenario with a leading batch axis on its
    batched leaves, which leaves are shared, (the prepared mechanism, the channel's
    links), the channel's plan) of a `simulate` call."""
    batch = _common_batch(scenario.batch_size, mechanism.batch_size())
    if channel is not None:
        batch = _common_batch(batch, channel.batch_size(), "the channel parameters")
    size = 1 if batch is None else batch
    plan, links = _channel.prepare(channel, key, dt, n_steps, size, scenario.dtype)
    mechanism = mechanism.prepared(scenario.n_agents, scenario.dtype, size)
    # The scenario's leaves are indexed and compared below: on the host (`on_host`).
    scenario = on_host(scenario)
    if batch is None:
        # One scenario runs as a batch of one.
        shared_sc = jax.tree_util.tree_map(lambda a: False, scenario)
        scenario = jax.tree_util.tree_map(lambda a: a[None], scenario)
    elif scenario.batch_size is None:
        # A mechanism grid over one scenario: the scenario stays shared.
        shared_sc = jax.tree_util.tree_map(lambda a: True, scenario)
    else:
        shared_sc = _shared_leaves(scenario)
        scenario = jax.tree_util.tree_map(lambda a, f: a[0] if f else a, scenario, shared_sc)
    mechanism_and_links = (mechanism, links)  # batched along axis 0, like the scenario
    return batch, size, scenario, shared_sc, mechanism_and_links, plan


def _scenario_bytes(scenario, shared_sc, mechanism_and_links, plan, n_steps, record_every):
    """(bytes of one scenario's state and recorded samples, bytes of its working
    set): what sets the workload's share (`sharding.share_size`)."""
    working = _working_bytes(scenario, shared_sc, mechanism_and_links, plan)
    return working + _recorded_bytes(scenario, n_steps, record_every), working


def _cause_names(code):
    """`diverged_cause` as strings ("", "step", "state") on the host; the code as it
    is while traced (e.g. under `jax.eval_shape`)."""
    if isinstance(code, (np.ndarray, np.integer)):
        return np.asarray(_metrics.CAUSES)[code]
    return code


def _check_method(method, rtol, atol, max_substeps, dtype):
    """The `etc_jax.simulation.methods` object of `simulate`'s method arguments, or a one-line
    ValueError naming the problem."""
    if not isinstance(method, str) or method not in METHODS:
        raise ValueError(f"method={method!r} is not an option; choose one of {METHODS}")
    given = [name for name, value in (("rtol", rtol), ("atol", atol), ("max_substeps", max_substeps))
             if value is not None]
    if method != "dopri5":
        if given:
            raise ValueError(f"{', '.join(given)} {'is' if len(given) == 1 else 'are'} for method='dopri5' "
                             f"(error control); method={method!r} has a fixed step")
        return _methods.get(method)
    for name, value in (("rtol", rtol), ("atol", atol)):
        if value is None:
            continue
        if isinstance(value, bool) or not isinstance(value, (int, float, np.floating, np.integer)):
            raise ValueError(f"{name} must be a number, got {value!r}")
        if not (math.isfinite(value) and value > 0):
            raise ValueError(f"{name} must be positive and finite, got {value}")
    eps = float(np.finfo(dtype).eps)
    if rtol is not None and rtol < 4 * eps:
        raise ValueError(f"rtol = {rtol} is below 4 machine epsilons of {np.dtype(dtype).name} ({4 * eps:.3g}), "
                         f"which no error estimate in that precision can meet")
    if max_substeps is not None and (isinstance(max_substeps, bool)
                                     or not isinstance(max_substeps, (int, np.integer)) or max_substeps < 1):
        raise ValueError(f"max_substeps must be a positive int, got {max_substeps!r}")
    return _methods.get(method, rtol, atol, max_substeps)


def _common_batch(a, b, what="the mechanism parameters"):
    if a is not None and b is not None and a != b:
        raise ValueError(f"the scenario batch has {a} scenarios but {what} have {b}")
    return a if a is not None else b


@functools.cache  # at most once per process, whatever the warning filters say
def _hint_host_devices():
    """A one-time hint (a warning, one line naming the call) when JAX runs on one
    CPU device on a multi-core machine and nobody chose the device count."""
    # Chosen: by use_host_devices(n) or jax_num_cpu_devices (the commands call
    # use_host_devices() first), by environment variables (e.g. a Dask worker's
    # share of the cores), or nothing to choose on one core.
    if jax.config.jax_num_cpu_devices != -1 or sharding.default_host_devices() is None:
        return
    devices = jax.local_devices()
    if len(devices) == 1 and devices[0].platform == "cpu":
        cores = available_cores()
        warnings.warn(
            f"etc_jax runs on one CPU device of {cores} cores: call etc_jax.use_host_devices() before "
            f"JAX's first computation to use them all", HostDevicesHint, stacklevel=3)


class HostDevicesHint(UserWarning):
    """JAX runs on one host device although the CPU has several cores."""


_error = tracking_error


def _run_steps(step, carry, length, unroll=1):
    """`length` steps (an int, or traced: then a while loop, and `unroll` must be 1);
    also the broadcasts per agent over them (their zeros batched from the start,
    as the carry: see `_simulate_one`).

    The loop stops early once every scenario of the batch it runs in (a device's
    share of a chunk) has diverged (`any_in_batch`; not with an unrolled scan): a
    diverged scenario's step is a no-op (its state frozen, no broadcast, every
    metric unchanged; only the carry's step counter moves, set to its end here),
    so the rest of the run would change nothing. It matters: in the Monte Carlo,
    62-68 % of the 25- and 50-agent scenario-steps came after their scenario's
    divergence. tests/test_batch.py checks diverged scenarios' results against the
    same scenarios beside one that never diverges (which keeps the loop running).
    """

    def body(state):
        carry, count = state
        carry, fire = step(carry)
        return carry, count + fire

    count = per_scenario(jnp.zeros(carry.ode.x.shape, jnp.int32), carry.ode.x)
    if unroll != 1:
        return lax.fori_loop(0, length, lambda _, state: body(state), (carry, count), unroll=unroll)
    end = carry.step + length

    def live(state):
        carry, _ = state
        return (carry.step < end) & any_in_batch(~carry.diverged)

    carry, count = lax.while_loop(live, body, (carry, count))
    return carry._replace(step=end), count


def _sample(carry, count, dt):
    y = carry.ode
    return Trajectory(
        time=carry.step * dt,
        x=y.x,
        v=y.v,
        leader_x=y.leader_x,
        leader_v=y.leader_v,
        mechanism=y.mechanism,
        error=_error(y.x, y.v, y.leader_x, y.leader_v),
        broadcasts=count,
    )


def _simulate_one(sc, mech, dt, tol, bound, n_steps, *, method, record_every, options=None, plan=None,
                  links=None, located=None, live=None, record_events=None):
    """One scenario of `n_steps` steps (an int, or traced where the program does
    not depend on it); `mech` is bound to it already (`Mechanism.bind`, `_bind_batch`);
    `plan`, `links`: its channel (`etc_jax.problem.channel.prepare`), or None; `located`:
    None on the grid, else the cap of located events per step (`etc_jax.simulation.events`);
    `live`: False for a dead scenario completing a share (`etc_jax.execution.sharding`),
    which starts diverged: its steps change nothing, it has no located events,
    and a share of dead ones stops at once (`_run_steps`); `record_events`: the
    capacity of an event log (`etc_jax.simulation.event_log.EventLog`), or None."""
    options = ExecutionOptions() if options is None else options
    method = _methods.get(method)
    gate = HardGate()
    metrics = _metrics.exact_metrics(tol, located=located is not None, method=method)
    if record_events is not None:
        metrics += (_event_log.EventLog(record_events, n_steps, located is not None),)
    link = None if plan is None else (plan, links)
    no_event = jnp.zeros(sc.x.shape, jnp.int32) - 1
    k0 = jnp.zeros((), jnp.int32)
    if located is None:
        carry = initial_carry(sc, mech, gate, metrics, dt, k0, no_event, link, method=method)
        step = functools.partial(grid_step, sc, mech, gate, metrics, dt, bound, method, options, link=link)
        run = functools.partial(_run_steps, step, unroll=options.scan_unroll)
    else:
        carry = _events.initial_carry(sc, mech, gate, metrics, dt, k0, no_event, method=method)
        if options.located_one_loop and not mech.continuous_hold:
            run = functools.partial(_events.located_run, sc, mech, gate, metrics, dt, bound, method, options,
                                    cap=located)
        else:
            step = functools.partial(_events.located_step, sc, mech, gate, metrics, dt, bound, method, options,
                                     cap=located)
            run = functools.partial(_run_steps, step, unroll=options.scan_unroll)
    if live is not None:
        carry = carry._replace(diverged=carry.diverged | ~live)
    # Every leaf of the carry per scenario but the step counter, which the batch
    # shares: the loops over steps would make them so, but only after batching
    # their body once more (`_batch_last.per_scenario`). A located step's body
    # traces the queue's Python each time (about a third of a located program's
    # tracing); `vmap_last`'s loop rules evaluate a grid step's body once per round
    # too (0.3 s of tracing instead of 0.55 s, 0.3 s instead of 0.9 s with
    # `record_every`; N = 6, B = 64). The numbers are the same bit for bit (every
    # mechanism, a channel, located runs, float32 and float64).
    carry = per_scenario(carry._replace(step=None), sc.x)._replace(step=carry.step)
    trajectory = None
    if record_every is None:
        carry, _ = run(carry, n_steps)
    else:
        blocks, rest = divmod(n_steps, record_every)
        samples = [jax.tree_util.tree_map(lambda a: a[None], _sample(carry, no_event * 0, dt))]

        def block(carry, _):
            carry, count = run(carry, record_every)
            return carry, _sample(carry, count, dt)

        if blocks:
            carry, ys = lax.scan(block, carry, None, length=blocks)
            samples.append(ys)
        if rest:
            carry, count = run(carry, rest)
            samples.append(jax.tree_util.tree_map(lambda a: a[None], _sample(carry, count, dt)))
        trajectory = jax.tree_util.tree_map(lambda *a: jnp.concatenate(a), *samples)
    return _result(sc, mech, metrics, carry, dt, n_steps, trajectory)


def _result(sc, mech, metrics, carry, dt, n_steps, trajectory) -> SimulationResult:
    y = carry.ode
    end = End(sc, mech, y, carry.diverged, dt, n_steps, held=carry.held)
    fields = {}
    for m, state in zip(metrics, carry.metrics):
        fields.update(m.finalize(state, end))
    # A run whose state blew up within a step it did not resolve crossed its
    # triggers again and again in that blow-up: not a Zeno suspect
    # (docs/integration.md, "Zeno flags"; `event_overflow` keeps the raw count).
    fields["zeno_suspected"] = fields["zeno_suspected"] & (fields["diverged_cause"] != _metrics.CAUSE_STEP)
    lost = jnp.zeros(y.x.shape, jnp.int32) if carry.channel is None else carry.channel.lost
    return SimulationResult(
        **fields,
        lost=lost,
        final_state=FinalState(y.x, y.v, y.leader_x, y.leader_v, y.mechanism),
        extra=mech.final_metrics(sc, y.mechanism),
        trajectory=trajectory,
    )


_STATIC = ("static_steps", "method", "record_every", "options", "devices", "plan", "located", "record_events")


@functools.partial(jax.jit, static_argnames=_STATIC)
def _run_batch(sc_batched, sc_shared, mech, live, constants, *, static_steps, method, record_every,
               options, devices, plan=None, located=None, record_events=None):
    """The batch on `devices`: leaves of `sc_batched` and `mech` (the mechanism and
    the channel's links) have the batch axis first, as `live` (False: a dead
    scenario, `etc_jax.execution.sharding.run_batched`); `sc_shared` holds the scenario
    leaves shared by the whole batch; `constants`: dt, tol, the divergence bound
    and the number of steps.

    The number of steps is traced, so that one program serves every T and dt of
    the same shapes (a sweep over dt or T, or tests of several horizons, compile
    once). `static_steps` repeats it where the program's structure depends on it
    (recorded samples, an unrolled scan), else it is None. The step is the same
    either way: a while loop over a traced count runs the body a scan would.
    """
    one = functools.partial(_simulate_one, method=method, record_every=record_every,
                            options=options, plan=plan, located=located, record_events=record_events)

    def local(sc_b, mech, live, sc_s, constants):
        size = live.shape[0]
        *values, n_steps = constants
        n_steps = n_steps if static_steps is None else static_steps

        def scenario(sc_b, mech_links, live, written_out=False):
            mech, links = mech_links
            sc = sharding.merge(sc_b, sc_s)
            if written_out and not sc.is_edge_list and sc.n_agents <= options.unroll_contraction:
                sc = dataclasses.replace(sc, dense_product="sums")
            return one(sc, mech, *values, n_steps, links=links, live=live)

        if not options.batch_last or (located is not None and not options.located_batch_last):
            # The batch-last evaluator writes its small products out itself; under
            # jax.vmap the scenario does (`ExecutionOptions.vmap_written_out`).
            return jax.vmap(functools.partial(scenario, written_out=options.vmap_written_out))(sc_b, mech, live)
        last = jax.tree_util.tree_map(lambda a: jnp.moveaxis(a, 0, -1), (sc_b, mech, live))
        out = vmap_last(scenario, size, vector_math=options.vector_math,
                        unroll_contraction=options.unroll_contraction,
                        product_loop=options.product_loop,
                        strict=options.strict_batch_last)(*last)
        return jax.tree_util.tree_map(lambda a: jnp.moveaxis(a, -1, 0), out)

    return sharding.shard_batch(local, devices, 3, 2)(sc_batched, mech, live, sc_shared, constants)


def _bind_chunk(sc_batched, sc_shared, mechanism_and_links):
    """A chunk's (mechanism, links) with its mechanism bound (`_bind_batch`)."""
    mechanism, links = mechanism_and_links
    return _bind_batch(sc_batched, sc_shared, mechanism), links


@jax.jit
def _bind_batch(sc_batched, sc_shared, mech):
    """`mech.bind(sc)` for every scenario of a chunk (batch axis first), as its own
    computation on one device, before the chunk is split over devices.

    Trade-off taken: binding inside the per-device program would save a dispatch,
    but bind may call LAPACK (the constant-threshold rule's spectral gain is an
    eigvalsh), and jaxlib's batched LAPACK kernels split their batch over XLA:CPU's
    intra-op thread pool and block until it is done: with two host devices on two
    cores, both pool threads could each block in such a kernel waiting for the
    other (a deadlock seen in about 1 benchmark run in 15, found with gdb). Bound
    here, no per-device program calls LAPACK.
    """
    return jax.vmap(lambda sc_b, m: m.bind(sharding.merge(sc_b, sc_shared)))(sc_batched, mech)


def _shared_leaves(sc: Scenario):
    """Which leaves of a batched scenario hold one value for the whole batch.

    Only the graph (Laplacian, pinning) and the dynamics parameters are looked at:
    a shared Laplacian is then one matrix times the batch of held values instead
    of one matrix per scenario. Values under an outer trace count as batched.
    """
    def same(a):
        a = concrete(a)
        return a is not None and bool(np.all(a == a[:1]))

    def shared(path, a):
        return path[0].name in ("laplacian", "pinning", "dynamics", "switching") and same(a)

    return jax.tree_util.tree_map_with_path(shared, sc)


def _working_bytes(sc: Scenario, shared, mech, plan=None) -> int:
    """A generous estimate of the memory one scenario of a batch needs on its device
    for its inputs and its step (`_recorded_bytes` adds recorded samples)."""
    n = sc.n_agents
    item = jnp.dtype(sc.dtype).itemsize
    per_leaf = lambda a: int(np.prod(jnp.shape(a)[1:])) * jnp.dtype(a.dtype).itemsize  # noqa: E731
    inputs = sum(per_leaf(a) for a, f in zip(jax.tree_util.tree_leaves(sc),
                                            jax.tree_util.tree_leaves(shared)) if not f)
    inputs += sum(per_leaf(a) for a in jax.tree_util.tree_leaves(mech))
    # The Laplacian and a transposed copy (large N; an edge list: its gathered
    # neighbour values), and the step's temporaries.
    graphs = 1 if sc.switching is None else 1 + sc.switching.n_graphs  # the K graphs and the active one
    work = (2 * graphs * sc.laplacian_entries + TEMPORARIES_PER_AGENT * n) * item
    if plan is not None:
        # The channel's ring buffer (at most position and velocity per slot).
        work += 2 * plan.slots * n * item
    return int(inputs + work)


def _recorded_bytes(sc: Scenario, n_steps: int, record_every: int | None) -> int:
    """The memory of one scenario's recorded samples (none without `record_every`)."""
    if record_every is None:
        return 0
    n_samples = n_steps // record_every + 2
    return n_samples * (_RECORDED_PER_AGENT * sc.n_agents + 4) * jnp.dtype(sc.dtype).itemsize


# The estimate's constants: arrays of N values per scenario alive at once in a step,
# and values per agent in a recorded sample (x, v, broadcasts, mechanism states).
# At N = 256 with one Laplacian per scenario it gives ~0.9 MB per scenario, more
# than the ~0.6 MB the benchmark's peak memory shows (results/perf/scaling.csv).
TEMPORARIES_PER_AGENT = 128  # also the sweep's estimate of a chunk (`sweep.plan.chunk_bytes_per_scenario`)
_RECORDED_PER_AGENT = 8


def step_function(scenario: Scenario, mechanism: Mechanism, dt, tol=SETTLING_TOLERANCE, bound=DIVERGENCE_BOUND, *,
                  method: str = "rk4", options: ExecutionOptions | None = None):
    """One grid step of one scenario as `simulate` takes it on the grid (events =
    "grid", the ideal channel): ``(step, carry)`` with ``step(carry)`` the step
    t_k -> t_{k+1} (`etc_jax.simulation.step.grid_step`: the new carry and the gate's weights
    at t_k) and ``carry`` the carry at t_0. For looking at the step itself (its
    jaxpr, its operation count: ``jax.make_jaxpr(lambda c: step(c))(carry)``),
    not for running a scenario (`simulate` does, in one compiled loop).

    `scenario` has no batch axis; `mechanism` is prepared for it and bound to it
    here (`Mechanism.prepared`, `Mechanism.bind`). `dt`, `tol` (settling) and
    `bound` (divergence) are used as given: pass arrays of the scenario's dtype for
    the step `simulate` compiles."""
    if not isinstance(scenario, Scenario) or scenario.batch_size is not None:
        raise ValueError("scenario must be one Scenario without a batch axis")
    if not isinstance(mechanism, Mechanism):
        raise ValueError(f"mechanism must be a Mechanism, got {type(mechanism).__name__}")
    options = ExecutionOptions() if options is None else options
    method = _methods.get(method)
    mech = mechanism.prepared(scenario.n_agents, scenario.dtype, None).bind(scenario)
    gate = HardGate()
    metrics = _metrics.exact_metrics(tol, method=method)
    no_event = jnp.zeros(scenario.x.shape, jnp.int32) - 1
    carry = initial_carry(scenario, mech, gate, metrics, dt, jnp.zeros((), jnp.int32), no_event, method=method)
    return functools.partial(grid_step, scenario, mech, gate, metrics, dt, bound, method, options), carry


def bind_batch(scenario: Scenario, mechanism: Mechanism) -> Mechanism:
    """`mechanism` bound to every scenario of the batch (`Mechanism.bind`: e.g. the
    spectral gain of the constant-threshold rule), computed as `simulate` computes
    it before it runs a chunk, with the batch axis first. A diagnostic: timing it
    gives the binding's share of a `simulate` call."""
    if not isinstance(scenario, Scenario):
        raise ValueError(f"scenario must be a Scenario, got {type(scenario).__name__}")
    if not isinstance(mechanism, Mechanism):
        raise ValueError(f"mechanism must be a Mechanism, got {type(mechanism).__name__}")
    _, _, scenario, shared, (prepared, _), _ = _batch_inputs(scenario, mechanism, None, None, 1.0, 1)
    batched, shared = sharding.split(scenario, shared)
    return _bind_batch(batched, shared, prepared)
