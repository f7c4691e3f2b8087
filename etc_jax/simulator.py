"""The fixed-step simulator: one `lax.scan` over steps, triggers as masks, a batch at once.

Semantics (docs/model.md). On the grid t_k = k dt,
k = 0..n-1 with n = round(T / dt), at each t_k:

1. every agent's trigger function is evaluated from the state at t_k and its held
   values; at k = 0 every agent broadcasts (and that broadcast counts);
2. where it fires, held values <- current values, the count and the inter-event
   statistics are updated;
3. all continuous states (followers, leader, the mechanism's own, and the control
   energy integral) advance to t_{k+1} by one RK4 (or Euler) step, the held values
   constant during the step;
4. the metrics are updated at t_{k+1}.

The simulator knows only the Mechanism interface (`etc_jax.mechanisms.base`) and
the dynamics' `f(x, v)`; it imports no particular mechanism. `_simulate_one` is
written for one scenario; `_run_batch` runs it over a batch.

Trade-offs taken:
- Branch-free steps: `jnp.where` masks for triggers and for freezing a diverged
  scenario. Under a batch a `lax.cond` would run both branches anyway.
- Metrics live in the scan carry, so memory is O(B N) plus the Laplacians; a
  trajectory is stored only when asked for, decimated by a nested scan.
- A diverged scenario keeps its last finite state (it "stops advancing"): the step
  is still computed, then discarded by a mask. Scenarios never share arithmetic,
  so one blow-up cannot reach its neighbours in the batch.
- The batch axis is the last (minor) axis of every array inside the scan, not the
  first as `jax.vmap` would have it: with N = 6 agents the minor axis would
  otherwise be 6 long, and XLA:CPU vectorises along the minor axis.
  `etc_jax._batch_last.vmap_last` evaluates the one-scenario program that way
  (and writes small matrix products and sums over agents out, so that they fuse).
- Leaves shared by the batch (one Laplacian for all scenarios, as in a sweep over
  initial states) are passed once, not once per scenario.
- A single scenario runs as a batch of one, so single and batched runs go through
  the same program. Batches are split over devices and chunks by
  `etc_jax.sharding`; scenarios never interact, so neither changes any number.
"""

from __future__ import annotations

import functools
import math
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
from jax import lax

from . import sharding
from ._batch_last import vmap_last
from .mechanisms.base import Mechanism, Snapshot
from .scenario import Scenario

__all__ = [
    "simulate",
    "grid_steps",
    "SimulationResult",
    "FinalState",
    "Trajectory",
    "METHODS",
    "SETTLING_TOLERANCE",
    "DIVERGENCE_BOUND",
]

METHODS = ("rk4", "euler")
# Settling: e(t) <= tol for the rest of the horizon (docs/model.md).
SETTLING_TOLERANCE = 1e-2
# A scenario has diverged when a state is non-finite or e(t) exceeds this bound.
DIVERGENCE_BOUND = 1e6
_NO_GAP = np.iinfo(np.int32).max

# Performance switches (README, "Performance"). None changes the semantics; each is
# read at every call and is part of the compilation key, so the benchmark can
# measure what each one is worth.
# Batch axis last inside the scan (`etc_jax._batch_last.vmap_last`); False: jax.vmap.
BATCH_LAST = True
# sin/cos from elementwise arithmetic, which vectorises, instead of libm calls
# (`etc_jax._batch_last.vector_sin`; only with BATCH_LAST): ~1 ulp apart from libm.
VECTOR_MATH = True
# RK4's four stages as a loop of four iterations (`_rk4_loop`), for at most
# STAGE_LOOP_MAX_AGENTS agents. Measured crossover on a 2-core Xeon: the loop wins
# at N = 6 and loses from N = 8 on, where the Laplacian product, evaluated once per
# step in straight-line code (XLA merges the four identical products), dominates.
STAGE_LOOP = True
STAGE_LOOP_MAX_AGENTS = 6
# The trigger of step k evaluated at the end of step k-1 (`_trigger`).
TRIGGER_AHEAD = True
# `unroll` of the scan over steps.
SCAN_UNROLL = 1


class FinalState(NamedTuple):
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
    triggers: Any  # (N,) int32, broadcasts per agent including the one at t = 0
    settling_time: Any  # first grid time after which e <= tol to T; NaN if not settled
    settled: Any  # e(T) <= tol and not diverged
    final_error: Any  # e(T); inf when diverged
    max_error: Any  # max over the grid of e(t); inf when diverged
    diverged: Any  # a state became non-finite or e > DIVERGENCE_BOUND
    diverged_time: Any  # grid time of the step that diverged; NaN if none
    min_inter_event: Any  # smallest gap between two broadcasts of one agent; inf if none
    resolution_limited: Any  # (N,) broadcasts exactly one step after the previous one
    control_energy: Any  # integral of sum_i u_i^2 dt
    gain: Any  # the constant coupling gain used (NaN when adaptive)
    final_state: FinalState
    extra: dict  # the mechanism's own final metrics (per agent)
    trajectory: Trajectory | None

    @property
    def triggers_total(self):
        return self.triggers.sum(axis=-1)


class _Ode(NamedTuple):
    """Everything that evolves continuously between grid times."""

    x: Any
    v: Any
    leader_x: Any
    leader_v: Any
    mechanism: Any
    energy: Any


class _Carry(NamedTuple):
    step: Any
    ode: _Ode
    held: Any
    triggers: Any
    last_event: Any  # step of each agent's last broadcast, -1 before the first
    min_gap: Any  # smallest gap in steps over agents, _NO_GAP if none yet
    resolution_limited: Any
    max_error: Any
    last_unsettled: Any  # last grid index with e > tol, -1 if none
    diverged: Any
    diverged_step: Any
    fires: Any  # (N,) trigger_function >= 0 at this step's grid time (see _trigger)


def simulate(
    scenario: Scenario,
    mechanism: Mechanism,
    T: float = 30.0,
    dt: float = 1e-3,
    *,
    method: str = "rk4",
    record_every: int | None = None,
    tol: float = SETTLING_TOLERANCE,
    divergence_bound: float = DIVERGENCE_BOUND,
    max_batch: int | None = None,
    devices=None,
) -> SimulationResult:
    """Simulate `mechanism` on `scenario` (or on a batch) over [0, T] with step dt.

    A batched scenario, or mechanism parameters with one value per scenario, run as
    one compiled call; every result field then gains a leading batch axis. Calling
    again with other values of the same shapes does not recompile.

    Execution (the results do not depend on it): the batch is split over `devices`
    (default: every local JAX device, see `etc_jax.sharding`) and run in chunks of
    at most `max_batch` scenarios (default: what fits the memory budget
    `sharding.MEMORY_BUDGET` and the cache-friendly `sharding.CHUNK_PER_DEVICE`).
    """
    if not isinstance(scenario, Scenario):
        raise ValueError(f"scenario must be a Scenario, got {type(scenario).__name__}")
    if not isinstance(mechanism, Mechanism):
        raise ValueError(f"mechanism must be a Mechanism, got {type(mechanism).__name__}")
    n_steps = grid_steps(T, dt)
    mechanism.check_step(dt)
    if method not in METHODS:
        raise ValueError(f"method={method!r} is not an option; choose one of {METHODS}")
    if record_every is not None:
        if isinstance(record_every, bool) or not isinstance(record_every, (int, np.integer)):
            raise ValueError(f"record_every must be None or a positive int, got {record_every!r}")
        if record_every < 1:
            raise ValueError(f"record_every must be a positive int, got {record_every}")
        record_every = int(record_every)
    for name, value in (("tol", tol), ("divergence_bound", divergence_bound)):
        if not (np.isfinite(value) and value > 0):
            raise ValueError(f"{name} must be positive and finite, got {value}")

    batch = _common_batch(scenario.batch_size, mechanism.batch_size())
    size = 1 if batch is None else batch
    mechanism = mechanism.prepared(scenario.n_agents, scenario.dtype, size)
    if batch is None:
        # One scenario runs as a batch of one.
        shared_sc = jax.tree_util.tree_map(lambda a: False, scenario)
        scenario = jax.tree_util.tree_map(lambda a: jnp.asarray(a)[None], scenario)
    elif scenario.batch_size is None:
        # A mechanism grid over one scenario: the scenario stays shared.
        shared_sc = jax.tree_util.tree_map(lambda a: True, scenario)
    else:
        shared_sc = _shared_leaves(scenario)
        scenario = jax.tree_util.tree_map(lambda a, f: a[0] if f else a, scenario, shared_sc)
    mechanism = _bind_batch(*sharding.split(scenario, shared_sc), mechanism)
    constants = tuple(jnp.asarray(c, scenario.dtype) for c in (dt, tol, divergence_bound))
    static = dict(n_steps=n_steps, method=method, record_every=record_every,
                  options=_options())
    result = sharding.run_batched(
        functools.partial(_run_batch, **static),
        (scenario, shared_sc), mechanism, constants, size,
        devices=devices, max_batch=max_batch,
        bytes_per_scenario=_bytes_per_scenario(scenario, shared_sc, mechanism, n_steps, record_every),
    )
    if batch is None:
        result = jax.tree_util.tree_map(lambda a: a[0], result)
    return result


def grid_steps(T, dt) -> int:
    """The number of steps n = round(T / dt) (at least 1) of the grid t_k = k dt;
    a clear error if T or dt is not a positive finite number or dt > T."""
    for name, value in (("T", T), ("dt", dt)):
        if isinstance(value, bool) or not isinstance(value, (int, float, np.floating, np.integer)):
            raise ValueError(f"{name} must be a number, got {value!r}")
        if not (math.isfinite(value) and value > 0):
            raise ValueError(f"{name} must be positive and finite, got {value}")
    if dt > T:
        raise ValueError(f"dt = {dt} is larger than T = {T}")
    return max(1, int(round(T / dt)))


def _common_batch(a, b):
    if a is not None and b is not None and a != b:
        raise ValueError(f"the scenario batch has {a} scenarios but the mechanism parameters have {b}")
    return a if a is not None else b


def _error(x, v, leader_x, leader_v):
    """Tracking error e = sqrt(sum_i (x_i - x_0)^2 + (v_i - v_0)^2)."""
    return jnp.sqrt(jnp.sum((x - leader_x) ** 2 + (v - leader_v) ** 2))


def _rhs(sc, mech, dt, t, y: _Ode, held) -> _Ode:
    s = Snapshot(t, y.x, y.v, y.leader_x, y.leader_v, held, y.mechanism, dt)
    u, mech_rate = mech.derivatives(sc, s)
    f = sc.dynamics.f
    return _Ode(
        x=y.v,
        v=f(y.x, y.v) + u,
        leader_x=y.leader_v,
        leader_v=f(y.leader_x, y.leader_v),
        mechanism=mech_rate,
        energy=jnp.sum(u**2),
    )


def _axpy(y, a, k):
    return jax.tree_util.tree_map(lambda yi, ki: yi + a * ki, y, k)


def _integrate(sc, mech, method, t, y, dt, held):
    rhs = functools.partial(_rhs, sc, mech, dt)
    if STAGE_LOOP and method == "rk4" and sc.n_agents <= STAGE_LOOP_MAX_AGENTS:
        return _rk4_loop(rhs, t, y, dt, held)
    k1 = rhs(t, y, held)
    if method == "euler":
        return _axpy(y, dt, k1)
    half = dt / 2
    k2 = rhs(t + half, _axpy(y, half, k1), held)
    k3 = rhs(t + half, _axpy(y, half, k2), held)
    k4 = rhs(t + dt, _axpy(y, dt, k3), held)
    return jax.tree_util.tree_map(
        lambda yi, a, b, c, d: yi + dt / 6 * (a + 2 * b + 2 * c + d), y, k1, k2, k3, k4
    )


def _rk4_loop(rhs, t, y, dt, held):
    """Classic RK4 with its four stages as a loop of four iterations.

    Same arithmetic as the straight-line form: stage inputs y + (c dt) k with
    c dt in {dt/2, dt/2, dt} exactly, and the weighted sum accumulated left to
    right, ((k1 + 2 k2) + 2 k3) + k4.
    """
    dtype = jnp.result_type(dt)
    c = jnp.asarray([0.0, 0.5, 0.5, 1.0], dtype)
    w = jnp.asarray([1.0, 2.0, 2.0, 1.0], dtype)

    def stage(state, cw):
        k_prev, acc = state
        ci, wi = cw
        h = ci * dt
        # Stage 1: y + 0 * 0 = y and 0 + 1 * k1 = k1 exactly.
        k = rhs(t + h, _axpy(y, h, k_prev), held)
        acc = jax.tree_util.tree_map(lambda s_, kk: s_ + wi * kk, acc, k)
        return (k, acc), None

    zeros = jax.tree_util.tree_map(jnp.zeros_like, y)
    (_, acc), _ = lax.scan(stage, (zeros, zeros), (c, w))
    return jax.tree_util.tree_map(lambda yi, a: yi + dt / 6 * a, y, acc)


def _step(sc, mech, dt, tol, bound, method, carry: _Carry):
    """One grid step t_k -> t_{k+1}; returns the new carry and who broadcast at t_k."""
    k, y = carry.step, carry.ode
    t = k * dt
    if TRIGGER_AHEAD:
        fire = carry.fires
    else:
        fire = _trigger(sc, mech, dt, k, y, carry.held, carry.last_event)
    if mech.initial_broadcast:
        fire = fire | (k == 0)
    fire = fire & ~carry.diverged

    held = jax.tree_util.tree_map(
        lambda new, old: jnp.where(fire, new, old), mech.broadcast(y.x, y.v), carry.held
    )
    had_previous = carry.last_event >= 0
    gap = k - carry.last_event
    refire = fire & had_previous
    resolution_limited = carry.resolution_limited + (refire & (gap == 1))
    min_gap = jnp.minimum(carry.min_gap, jnp.min(jnp.where(refire, gap, _NO_GAP)))

    y_next = _integrate(sc, mech, method, t, y, dt, held)
    e_next = _error(y_next.x, y_next.v, y_next.leader_x, y_next.leader_v)
    finite = jnp.all(jnp.stack([jnp.all(jnp.isfinite(a)) for a in jax.tree_util.tree_leaves(y_next)]))
    # `~(e <= bound)` is also true for a NaN error.
    blew_up = ~carry.diverged & (~finite | ~(e_next <= bound))
    diverged = carry.diverged | blew_up
    y_next = jax.tree_util.tree_map(lambda new, old: jnp.where(diverged, old, new), y_next, y)

    last_event = jnp.where(fire, k, carry.last_event)
    if TRIGGER_AHEAD:
        fires = _trigger(sc, mech, dt, k + 1, y_next, held, last_event)
    else:
        fires = carry.fires
    new = _Carry(
        step=k + 1,
        ode=y_next,
        held=held,
        triggers=carry.triggers + fire,
        last_event=last_event,
        min_gap=min_gap,
        resolution_limited=resolution_limited,
        max_error=jnp.where(diverged, carry.max_error, jnp.maximum(carry.max_error, e_next)),
        last_unsettled=jnp.where(~diverged & (e_next > tol), k + 1, carry.last_unsettled),
        diverged=diverged,
        diverged_step=jnp.where(blew_up, k, carry.diverged_step),
        fires=fires,
    )
    return new, fire


def _trigger(sc, mech, dt, k, y: _Ode, held, last_event):
    """Who fires at t_k = k dt: trigger_function >= 0 (before the t = 0 and
    divergence masks), from the state at t_k and the values held since t_{k-1}.

    Trade-off taken: step k-1 already has everything this needs, so it evaluates
    the trigger of step k and passes it on in the carry (TRIGGER_AHEAD). The values
    are the same; what changes is that the decision crosses the loop boundary as one
    stored array. Evaluated inside step k instead, XLA:CPU fuses the whole trigger
    function into each of the five updates that use it (held values, counts, last
    event, gaps, resolution limit), computing it five times; the price is one unused
    evaluation at t_n.
    """
    s = Snapshot(k * dt, y.x, y.v, y.leader_x, y.leader_v, held, y.mechanism, dt)
    return mech.trigger_function(sc, s, (k - last_event) * dt) >= 0


def _initial_carry(sc, mech, tol, dt) -> _Carry:
    n = sc.n_agents
    zeros = jnp.zeros((n,), jnp.int32)
    y = _Ode(sc.x, sc.v, sc.leader_x, sc.leader_v, mech.init(sc), jnp.zeros((), sc.dtype))
    e0 = _error(sc.x, sc.v, sc.leader_x, sc.leader_v)
    held = mech.broadcast(sc.x, sc.v)
    k0 = jnp.zeros((), jnp.int32)
    return _Carry(
        step=k0,
        ode=y,
        held=held,
        triggers=zeros,
        last_event=zeros - 1,
        min_gap=jnp.asarray(_NO_GAP, jnp.int32),
        resolution_limited=zeros,
        max_error=e0,
        last_unsettled=jnp.where(e0 > tol, 0, -1).astype(jnp.int32),
        diverged=jnp.zeros((), bool),
        diverged_step=jnp.asarray(-1, jnp.int32),
        fires=_trigger(sc, mech, dt, k0, y, held, zeros - 1),
    )


def _run_steps(step, carry, length):
    """`length` steps; also the broadcasts per agent over them."""

    def body(state, _):
        carry, count = state
        carry, fire = step(carry)
        return (carry, count + fire), None

    count = jnp.zeros_like(carry.triggers)
    (carry, count), _ = lax.scan(body, (carry, count), None, length=length, unroll=SCAN_UNROLL)
    return carry, count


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


def _simulate_one(sc, mech, dt, tol, bound, *, n_steps, method, record_every):
    """One scenario; `mech` is bound to it already (`Mechanism.bind`, `_bind_batch`)."""
    step = functools.partial(_step, sc, mech, dt, tol, bound, method)
    carry = _initial_carry(sc, mech, tol, dt)
    trajectory = None
    if record_every is None:
        carry, _ = _run_steps(step, carry, n_steps)
    else:
        blocks, rest = divmod(n_steps, record_every)
        samples = [jax.tree_util.tree_map(lambda a: a[None], _sample(carry, carry.triggers * 0, dt))]

        def block(carry, _):
            carry, count = _run_steps(step, carry, record_every)
            return carry, _sample(carry, count, dt)

        if blocks:
            carry, ys = lax.scan(block, carry, None, length=blocks)
            samples.append(ys)
        if rest:
            carry, count = _run_steps(step, carry, rest)
            samples.append(jax.tree_util.tree_map(lambda a: a[None], _sample(carry, count, dt)))
        trajectory = jax.tree_util.tree_map(lambda *a: jnp.concatenate(a), *samples)
    return _result(sc, mech, carry, dt, n_steps, trajectory)


def _result(sc, mech, carry: _Carry, dt, n_steps, trajectory) -> SimulationResult:
    y = carry.ode
    diverged = carry.diverged
    e_final = _error(y.x, y.v, y.leader_x, y.leader_v)
    settled = ~diverged & (carry.last_unsettled < n_steps)
    inf = jnp.asarray(jnp.inf, sc.dtype)
    nan = jnp.asarray(jnp.nan, sc.dtype)
    return SimulationResult(
        triggers=carry.triggers,
        settling_time=jnp.where(settled, (carry.last_unsettled + 1) * dt, nan),
        settled=settled,
        final_error=jnp.where(diverged, inf, e_final),
        max_error=jnp.where(diverged, inf, carry.max_error),
        diverged=diverged,
        diverged_time=jnp.where(diverged, carry.diverged_step * dt, nan),
        min_inter_event=jnp.where(carry.min_gap == _NO_GAP, inf, carry.min_gap * dt),
        resolution_limited=carry.resolution_limited,
        control_energy=y.energy,
        gain=jnp.asarray(mech.coupling_gain(sc), sc.dtype),
        final_state=FinalState(y.x, y.v, y.leader_x, y.leader_v, y.mechanism),
        extra=mech.final_metrics(sc, y.mechanism),
        trajectory=trajectory,
    )


_STATIC = ("n_steps", "method", "record_every", "options", "devices")


class _Options(NamedTuple):
    batch_last: bool
    vector_math: bool
    stage_loop: bool
    stage_loop_max_agents: int
    trigger_ahead: bool
    scan_unroll: int
    unroll_contraction: int


def _options() -> _Options:
    """The performance switches as they are now, as part of the compilation key."""
    from . import _batch_last
    return _Options(BATCH_LAST, VECTOR_MATH, STAGE_LOOP, STAGE_LOOP_MAX_AGENTS, TRIGGER_AHEAD, SCAN_UNROLL,
                    _batch_last.UNROLL_CONTRACTION)


@functools.partial(jax.jit, static_argnames=_STATIC)
def _run_batch(sc_batched, sc_shared, mech, constants, *, n_steps, method, record_every,
               options, devices):
    """The batch on `devices`: leaves of `sc_batched` and `mech` have the batch axis
    first; `sc_shared` holds the scenario leaves shared by the whole batch."""
    one = functools.partial(_simulate_one, n_steps=n_steps, method=method, record_every=record_every)

    def local(sc_b, mech, sc_s, constants):
        leaves = jax.tree_util.tree_leaves((sc_b, mech))
        size = leaves[0].shape[0]

        def scenario(sc_b, mech):
            return one(sharding.merge(sc_b, sc_s), mech, *constants)

        if not options.batch_last:
            return jax.vmap(scenario)(sc_b, mech)
        last = jax.tree_util.tree_map(lambda a: jnp.moveaxis(a, 0, -1), (sc_b, mech))
        out = vmap_last(scenario, size, vector_math=options.vector_math)(*last)
        return jax.tree_util.tree_map(lambda a: jnp.moveaxis(a, -1, 0), out)

    return sharding.shard_batch(local, devices, 2, 2)(sc_batched, mech, sc_shared, constants)


@jax.jit
def _bind_batch(sc_batched, sc_shared, mech):
    """`mech.bind(sc)` for every scenario (batch axis first), as its own computation
    on one device, before the batch is split over devices.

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
        try:
            return bool(jnp.all(a == a[:1]))
        except jax.errors.ConcretizationTypeError:
            return False

    def shared(path, a):
        return path[0].name in ("laplacian", "pinning", "dynamics") and same(a)

    return jax.tree_util.tree_map_with_path(shared, sc)


def _bytes_per_scenario(sc: Scenario, shared, mech, n_steps: int, record_every: int | None) -> int:
    """A generous estimate of the memory one scenario of a batch needs on its device."""
    n = sc.n_agents
    item = jnp.dtype(sc.dtype).itemsize
    per_leaf = lambda a: int(np.prod(jnp.shape(a)[1:])) * jnp.dtype(a.dtype).itemsize  # noqa: E731
    inputs = sum(per_leaf(a) for a, f in zip(jax.tree_util.tree_leaves(sc),
                                            jax.tree_util.tree_leaves(shared)) if not f)
    inputs += sum(per_leaf(a) for a in jax.tree_util.tree_leaves(mech))
    # The Laplacian and a transposed copy (large N), and the step's temporaries.
    work = (2 * n * n + _TEMPORARIES_PER_AGENT * n) * item
    samples = 0
    if record_every is not None:
        n_samples = n_steps // record_every + 2
        samples = n_samples * (_RECORDED_PER_AGENT * n + 4) * item
    return int(inputs + work + samples)


# The estimate's constants: arrays of N values per scenario alive at once in a step,
# and values per agent in a recorded sample (x, v, broadcasts, mechanism states).
# At N = 256 with one Laplacian per scenario it gives ~0.9 MB per scenario, more
# than the ~0.6 MB the benchmark's peak memory shows (results/perf/scaling.csv).
_TEMPORARIES_PER_AGENT = 128
_RECORDED_PER_AGENT = 8
