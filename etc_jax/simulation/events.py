"""Located events: the grid step with every trigger's instant found in continuous time.

Semantics (README, "Located events"). The grid t_k = k dt stays the largest
integration step and the grid of the metrics; inside one grid step:

1. At the current instant tau (t_k at first) every agent whose trigger function
   E_i is >= 0 fires (`step.fire`: held values := current values); at k = 0
   every agent fires (`Mechanism.initial_broadcast`). A broadcast changes what
   the others' triggers see, so E is evaluated again at the same instant and the
   agents now at or above zero fire too (the *cascade*), until no new agent
   does. An agent fires at most once per instant (firing again would change
   nothing), so an instant has at most N cascade rounds.
2. From tau, one RK4 step to t_{k+1} with the held values constant
   (`step.stages`) gives the state at t_{k+1} and, through RK4's continuous
   extension (`dense_output`, no further right-hand side evaluation), the state
   anywhere in between. The earliest time in (tau, t_{k+1}] where some agent's
   E_i >= 0 along that extension is located (samples, `_search`, then Illinois,
   `_refine`), the state there is one RK4 step of length h from tau
   (`step.stages`: order 4 between events), and the root is polished by one
   Newton step on that state (`_polish`; the extension is of order 3, and an event time
   from it alone would be off by up to ~1e-7 of the trigger's time scale). The
   scenario advances there and goes back to 1. Without a root it advances to
   t_{k+1} and the step is done; E at t_{k+1} is carried as the next step's
   trigger (`StepCarry.ahead`), so nothing is evaluated twice.
   With an error-controlled method (`etc_jax.simulation.methods.Dopri5`, docs/integration.md)
   the search is controlled sub-steps from tau toward t_{k+1} (`_search_substeps`),
   the triggers sampled on each accepted sub-step's dense output; the first
   sub-step with a crossing bracketed ends it, the root is refined along that
   sub-step's dense output and the state there is one step without control
   from the sub-step's start (`_advance_substep`), then the same polish.
3. Zeno cap: at most `cap` located instants per grid step and scenario (the
   instant t_k and cascade rounds do not count). When one more root is found,
   the rest of the step falls back to the grid rule (one step to t_{k+1} with the
   held values constant; triggers are next checked at t_{k+1}, as on the grid)
   and `StepInfo.overflow` is set (`metrics.EventCap`: `event_overflow`,
   `zeno_suspected`). The loop is bounded, so a run never hangs.
4. The divergence freeze of the grid step (`step.freeze`) applies at t_{k+1}.

Time since the last broadcast is a true time: the carry keeps each agent's last
broadcast as its grid step (`StepCarry.last_event`, an int) and its offset into
that step (`StepCarry.event_offset`, seconds), so that `since` = (k - k_i) dt +
(h - h_i) stays accurate in float32 late in a run.

`Mechanism.continuous_hold` rules (`Continuous`) are continuous communication:
no events are located, the held values follow the state (`step.integrate(...,
follow=True)`, the plain ODE) and the count is one broadcast per agent and grid
step, as on the grid.

Branch-free: the loops are `lax.while_loop`s whose condition is "this scenario
still has work"; under a batch (`jax.vmap` or `etc_jax.execution._batch_last`) they run
while some scenario of the batch has work, each scenario's updates masked. By
default a run is a scan over grid steps (`located_step`). Every scenario's step
starts with its cascade at t_k and its search (`_begin`: 1 and the first half of
2 above), which ends a step without events; a scenario with a crossing
bracketed keeps the search (the stages of its RK4 step and the bracket) in its
loop state, and each located instant (`_instant`) goes to the root (`_advance`:
root iterations, the RK4 step to the root, the polish), fires its cascade and
searches the rest of the step (`_begin` again). So a step with r located
instants costs one search plus r instants. In a batch larger than
`ExecutionOptions.located_queue` the loop over those instants is a work queue
of a few scenarios at a time (`_instants`), so that a batch pays the instants
only of the scenarios that have them. `ExecutionOptions(located_one_loop=True)`
runs one loop over located instants for the whole run instead (`located_run`;
a batch then costs what its busiest scenario costs over the whole run).

Cost per located instant: two RK4 steps (the one to the root and the search of
the rest of the step) and one right-hand side more (the polish), and trigger
evaluations along the extension (cheap beside them). Root iterations never
integrate: the first version of this module took an RK4 step for each of the
4 samples and each root iteration. The loops' states are small on purpose
(packed arrays, only the fields a loop changes): at the queue's few scenarios
XLA:CPU's cost is mostly per operation, and every leaf of a loop's state costs
a select and often a copy per iteration. A batch runs under `jax.vmap` by
default (`ExecutionOptions.located_batch_last`).
"""

from __future__ import annotations

import functools
import math
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
from jax import lax
from jax.custom_batching import custom_vmap

from . import event_log as _event_log
from . import methods as _methods
from ..execution._batch_last import per_scenario
from .step import (StepCarry, StepInfo, fire, freeze, initial_carry as _grid_initial_carry, integrate,
                   integrate_substeps, rhs, stage_loop as _stage_loop, stages, trigger_values)

__all__ = ["located_step", "located_run", "initial_carry", "time_tolerance", "LOCATE_SAMPLES",
           "MAX_ROOT_ITERATIONS", "TIME_TOLERANCE"]

# Samples of the remaining step at which the triggers are evaluated before a root
# is bracketed. A bracket on max_i E_i over the whole remaining interval would
# miss a crossing where E_i goes above zero and back (or two agents' excursions
# cancel in the sign test) between its ends; with samples at h_rem j / M the
# earliest sample with some E_i >= 0 bounds the search, and the bracket is the
# interval before it. What is left: an excursion of E_i above zero that starts
# and ends between two samples (shorter than h_rem / M <= dt / M) is not seen,
# as with any event locator that samples its step.
LOCATE_SAMPLES = 4
# Root finding: Illinois (regula falsi with the retained end's value halved),
# bisection where the secant point leaves the bracket, to a bracket width of
# `time_tolerance(dtype) * dt`, at most this many iterations.
MAX_ROOT_ITERATIONS = 64
# The time tolerance relative to dt in float64; float32 gets 4 machine epsilons
# (~5e-7 dt), the resolution of an offset into a step of length dt.
TIME_TOLERANCE = 1e-10
# The Newton step that polishes a root against the integrated state is taken only
# when it moves the root by at most this fraction of the remaining step (a root
# at a tangential crossing, where the slope is near zero, keeps the root found).
POLISH_LIMIT = 1e-3
# The work queue of `_instants`: while more than this share of a batch still has
# work in a step, an iteration takes the whole batch (masked) instead of a queue.
WHOLE_BATCH_SHARE = 0.5


def time_tolerance(dtype) -> float:
    """The root finder's bracket width relative to dt, for `dtype`."""
    return max(TIME_TOLERANCE, 4 * float(jnp.finfo(dtype).eps))


class _Bracket(NamedTuple):
    """The root finder's bracket of offsets from the current instant: max_i E_i
    is glo < 0 at lo and ghi >= 0 at hi, where E is e_hi."""

    lo: Any
    glo: Any
    hi: Any
    ghi: Any
    e_hi: Any  # (N,) E at hi
    side: Any  # +1: hi moved last, -1: lo moved last, 0: neither yet
    iteration: Any


class _Search(NamedTuple):
    """The search of the rest of the step from the current instant (`_search`;
    `_search_substeps` with an error-controlled method)."""

    ks: Any  # the stages of its RK4 step, for the continuous extension (a sub-step's dense data)
    y_end: Any  # y at t_{k+1} (error control: at the end of the sub-step with the crossing)
    e_end: Any  # (N,) E at t_{k+1} (error control: at the end of that sub-step)
    found: Any  # () some sample has some E_i >= 0: `bracket` holds the earliest crossing
    bracket: _Bracket
    # Error control only (None with a fixed step): the sub-step that holds the
    # bracket, as offsets from the current instant, and the search's bookkeeping.
    start: Any = None  # its start
    stop: Any = None  # its end
    y_start: Any = None  # y at its start
    h_next: Any = None  # the controller's proposal after it
    attempts: Any = None  # () int32 sub-step attempts of this search
    unresolved: Any = None  # () a forced sub-step failed its tolerance


class _Instant(NamedTuple):
    """The located loop's state: one scenario at the current instant t_k + h.

    Between iterations a scenario is either done with the step or at an instant
    whose cascade and search are done (`_begin`) with a crossing bracketed in
    `search`, which the next iteration (`_instant`) goes to."""

    h: Any  # offset of the current instant into the step (seconds)
    y: Any  # state at the current instant
    held: Any
    last_event: Any  # (N,) grid step of each agent's last broadcast
    offset: Any  # (N,) its offset into that step
    values: Any  # (N,) E at the current instant
    force: Any  # () the initial broadcast is still due (k = 0)
    fired_here: Any  # (N,) fired at the current instant
    located: Any  # () located instants so far in this step
    events: Any  # (N,) broadcasts in this step
    min_gap: Any  # () smallest gap between two broadcasts of one agent in this step
    short_gaps: Any  # (N,) broadcasts less than dt after the previous one
    done: Any  # () reached t_{k+1}
    overflow: Any  # () the cap was reached in this step
    iteration: Any  # () searches in this step (a bound against any hang)
    search: Any  # (`_Search`) the search from the current instant (zeros before the first)
    # Error control only (None with a fixed step):
    substeps: Any = None  # () int32 sub-step attempts in this step (bounded by `Dopri5.max_substeps`)
    unresolved: Any = None  # () a forced sub-step of this step failed its tolerance
    h_next: Any = None  # () the controller's proposal for the next sub-step
    # With an event log (`etc_jax.simulation.event_log`; None without): the step's instants so far.
    records: Any = None


def _since(k, h, last_event, offset, dt):
    return (k - last_event) * dt + (h - offset)


def _where(mask, new, old):
    return jax.tree_util.tree_map(lambda a, b: jnp.where(mask, a, b), new, old)


def _where_instant(mask, new: _Instant, old: _Instant) -> _Instant:
    """`_where` on the loop state but its search, which is taken from `new`: the
    search is read only while a scenario has work, and a mask on its stages (most
    of the state) cost every masked iteration of a whole batch."""
    return _where(mask, new._replace(search=None), old._replace(search=None))._replace(search=new.search)


def dense_output(y0, h, ks, theta):
    """The state at t0 + theta h along the step of `stages` (0 <= theta <= 1).

    RK4's continuous extension of order 3 (weights b_j(theta), which are the RK4
    weights at theta = 1; e.g. Hairer, Norsett, Wanner, Solving ODEs I, II.6):
    no further right-hand side evaluation, an error O(h^4) inside the step. Euler:
    the Euler step of length theta h.
    """
    method = _methods.Euler() if len(ks) == 1 else _methods.RK4()
    return method.dense(y0, h, ks, theta)


def _extension(sc, mech, dt, k, h0, y0, held, last_event, offset, ks):
    """E along the continuous extension of the step from y0 at t_k + h0 to
    t_{k+1} whose stages are `ks`, as a function of the offset h from t_k + h0."""
    t0 = k * dt + h0
    since0 = _since(k, h0, last_event, offset, dt)
    h_rem = dt - h0

    def trig(h):
        y = dense_output(y0, h_rem, ks, h / h_rem)
        return trigger_values(sc, mech, dt, t0 + h, since0 + h, y, held, located=True)

    return trig


def _sub_extension(sc, mech, method, dt, k, h0, held, last_event, offset, search: _Search):
    """E along the dense output of the sub-step of `search` (error control), as a
    function of the offset h from the current instant t_k + h0."""
    t0 = k * dt + h0
    since0 = _since(k, h0, last_event, offset, dt)
    length = search.stop - search.start

    def trig(h):
        y = method.dense(search.y_start, length, search.ks, (h - search.start) / length)
        return trigger_values(sc, mech, dt, t0 + h, since0 + h, y, held, located=True)

    return trig


def _earliest(hs, es):
    """From samples at offsets `hs` with E values `es` (the first: the interval's
    start): (some E_i >= 0 at a sample after the first, the bracket of the earliest
    such sample: the sample before it and it). Written as masks from the last back."""
    gs = [jnp.max(e) for e in es]
    found = jnp.zeros((), bool)
    lo, glo, hi, ghi, e_hi = hs[0], gs[0], hs[-1], gs[-1], es[-1]
    for j in range(len(hs) - 1, 0, -1):
        hit = gs[j] >= 0
        found = found | hit
        lo, glo = jnp.where(hit, hs[j - 1], lo), jnp.where(hit, gs[j - 1], glo)
        hi, ghi = jnp.where(hit, hs[j], hi), jnp.where(hit, gs[j], ghi)
        e_hi = jnp.where(hit, es[j], e_hi)
    zero = jnp.zeros((), jnp.int32)
    return found, _Bracket(lo, glo, hi, ghi, e_hi, zero, zero)


def _search(sc, mech, method, dt, k, h0, y0, held, last_event, offset, values, stage_loop=False) -> _Search:
    """The search's RK4 step from t_k + h0 to t_{k+1} (`values`: E at t_k + h0)
    and the triggers at its samples (LOCATE_SAMPLES): the earliest sample with
    some E_i >= 0 bounds the bracket, the sample before it opens it.

    `stage_loop`: the step's stages as a loop (`step.stages(loop=True)`), as the
    grid's step runs them (`ExecutionOptions.stage_loop`). Measured side by side
    (N = 6, B = 4096, float32; README, "Located events beside the grid"): located
    runs 1.1-1.2 times as fast as with straight-line stages and compiled faster;
    the same counts, the states equal up to rounding. Our reading, not traced: in
    straight-line form XLA:CPU fuses each consumer of the stages (the samples, the
    state at t_{k+1}) with the whole chain of stages, as it does in the grid step."""
    h_rem = dt - h0
    ks, y_end = stages(sc, mech, method, k * dt + h0, y0, h_rem, held, dt=dt, loop=stage_loop)
    trig = _extension(sc, mech, dt, k, h0, y0, held, last_event, offset, ks)
    # The last sample is the step's end, evaluated from the end state as the next
    # step's instant t_{k+1} sees it.
    e_end = trigger_values(sc, mech, dt, (k + 1) * dt, _since(k + 1, 0.0, last_event, offset, dt), y_end, held,
                           located=True)
    hs, es = [jnp.zeros_like(h_rem)], [values]
    for j in range(1, LOCATE_SAMPLES):
        h = h_rem * (j / LOCATE_SAMPLES)
        hs.append(h)
        es.append(trig(h))
    hs.append(h_rem)
    es.append(e_end)
    # The earliest sample with some E_i >= 0.
    found, bracket = _earliest(hs, es)
    return _Search(ks=ks, y_end=y_end, e_end=e_end, found=found & (h_rem > 0), bracket=bracket)


class _SubSearch(NamedTuple):
    """The loop state of `_search_substeps`."""

    tau: Any  # offset of the next sub-step's start from the current instant
    y: Any  # y there
    k1: Any  # f there (FSAL)
    h: Any  # the proposed sub-step
    e: Any  # (N,) E there
    attempts: Any
    unresolved: Any
    found: Any
    bracket: _Bracket
    start: Any  # the last sub-step taken: its start, end, y at its start and its dense data
    stop: Any
    y_start: Any
    data: Any


def _search_substeps(sc, mech, method, dt, k, h0, y0, held, last_event, offset, values, h_next, used,
                     active) -> _Search:
    """The search of the rest of the step from t_k + h0 with an error-controlled
    `method`: controlled sub-steps toward t_{k+1} (at most `method.max_substeps`
    attempts in the grid step, `used` of them taken already; the last forced to
    t_{k+1}), and after each accepted one the triggers at LOCATE_SAMPLES points of
    its dense output (`values`: E at t_k + h0). The first sub-step with a crossing
    bracketed ends the search; without one it ends at t_{k+1}. Nothing is searched
    where `active` is False (a scenario done with the step)."""
    h_rem = dt - h0
    t0 = k * dt + h0
    since0 = _since(k, h0, last_event, offset, dt)
    since_end = _since(k + 1, 0.0, last_event, offset, dt)
    def f(s, z):
        return rhs(sc, mech, dt, s, z, held)

    budget = method.max_substeps - used

    def trig(h, y, at_end=False):
        # The end of the step is evaluated as the next step's instant t_{k+1} sees it.
        t = jnp.where(at_end, (k + 1) * dt, t0 + h)
        since = jnp.where(at_end, since_end, since0 + h)
        return trigger_values(sc, mech, dt, t, since, y, held, located=True)

    def work(s):
        return ~s.found & (s.tau < h_rem)

    def body(s):
        forced = s.attempts >= budget - 1
        length, last, y1, accept, h_new, failed, data = _methods.attempt(method, f, t0 + s.tau, s.y, s.k1, s.h,
                                                                         h_rem - s.tau, forced)
        stop = jnp.where(last, h_rem, s.tau + length)
        hs, es = [s.tau], [s.e]
        for j in range(1, LOCATE_SAMPLES):
            theta = j / LOCATE_SAMPLES
            hs.append(s.tau + length * theta)
            es.append(trig(hs[-1], method.dense(s.y, length, data, theta)))
        e_stop = trig(stop, y1, at_end=last)
        hs.append(stop)
        es.append(e_stop)
        found, bracket = _earliest(hs, es)
        # The sub-step's data is kept whether or not it was accepted: it is read only
        # where a crossing was found, which needs an accepted sub-step.
        return _SubSearch(tau=jnp.where(accept, stop, s.tau), y=_where(accept, y1, s.y),
                          k1=_where(accept, method.first_stage(data), s.k1), h=h_new,
                          e=jnp.where(accept, e_stop, s.e), attempts=s.attempts + 1,
                          unresolved=s.unresolved | failed, found=found & accept, bracket=bracket,
                          start=s.tau, stop=stop, y_start=s.y, data=data)

    dtype = jnp.result_type(h_rem)
    k1 = f(t0, y0)
    h = jnp.where(jnp.isfinite(h_next) & (h_next > 0), h_next, h_rem).astype(dtype)
    zero = jnp.zeros((), dtype)
    _, bracket = _earliest([zero, zero], [values, values])
    data = jax.eval_shape(lambda: method.step(f, t0, y0, h_rem, k1)[2])
    start = _SubSearch(tau=jnp.where(active, zero, h_rem), y=y0, k1=k1, h=h, e=values,
                       attempts=jnp.zeros((), jnp.int32), unresolved=jnp.zeros((), bool),
                       found=jnp.zeros((), bool), bracket=bracket, start=zero, stop=zero, y_start=y0,
                       data=jax.tree_util.tree_map(lambda a: jnp.zeros(a.shape, a.dtype), data))
    end = lax.while_loop(work, body, start)
    return _Search(ks=end.data, y_end=end.y, e_end=end.e, found=end.found & (h_rem > 0), bracket=end.bracket,
                   start=end.start, stop=end.stop, y_start=end.y_start, h_next=end.h, attempts=end.attempts,
                   unresolved=end.unresolved)


def _refine(trig, found, bracket: _Bracket, tol_h) -> _Bracket:
    """Illinois on the bracket of `_search` along the extension `trig`, to a
    width of `tol_h` (or an exact root at hi).

    The root is the final bracket's upper end `hi` (some E_i >= 0 there along the
    extension), within `tol_h` of the crossing, and `e_hi` is E there as
    evaluated here, so that the agents found are the ones that fire (evaluated
    again from the integrated state, a trigger at zero could come out just below
    it, and the instant would pass with nobody firing)."""

    # The loop carries the bracket as one array (side and iteration, small
    # integers, exact as floats): under a batch every leaf of a while loop's state
    # costs a select and often a copy per iteration, and at the queue's few
    # scenarios those operations, not the arithmetic, were most of the root
    # finder's time (7 leaves: 12 of its 16 operations per iteration at N = 6).
    # One leaf batched from the start also spares `jax.vmap`'s while-loop rule
    # a second pass over the body (tracing time).
    dtype = jnp.result_type(bracket.lo)

    def pack(b):
        scalars = [b.lo, b.glo, b.hi, b.ghi, b.side.astype(dtype), b.iteration.astype(dtype)]
        return jnp.concatenate([jnp.stack(scalars), b.e_hi.astype(dtype)])

    def unpack(f):
        return _Bracket(f[0], f[1], f[2], f[3], f[6:], f[4].astype(jnp.int32), f[5].astype(jnp.int32))

    def work(b):
        # An exact root at hi (a linear trigger such as `Periodic`'s) ends the search.
        return found & (b.hi - b.lo > tol_h) & (b.ghi != 0) & (b.iteration < MAX_ROOT_ITERATIONS)

    def body(c):
        b = unpack(c)
        width = b.hi - b.lo
        secant = b.hi - b.ghi * width / (b.ghi - b.glo)
        ok = (b.glo < 0) & jnp.isfinite(secant) & (secant > b.lo) & (secant < b.hi)
        x = jnp.where(ok, secant, b.lo + width / 2)
        ex = trig(x)
        gx = jnp.max(ex)
        up = gx >= 0  # the crossing is at or before x
        # Illinois: an end kept twice in a row has its value halved.
        glo = jnp.where(up, jnp.where(b.side == 1, b.glo / 2, b.glo), gx)
        ghi = jnp.where(up, gx, jnp.where(b.side == -1, b.ghi / 2, b.ghi))
        new = _Bracket(lo=jnp.where(up, b.lo, x), glo=glo, hi=jnp.where(up, x, b.hi), ghi=ghi,
                       e_hi=jnp.where(up, ex, b.e_hi),
                       side=jnp.where(up, 1, -1).astype(jnp.int32),
                       iteration=b.iteration + 1)
        return pack(new)

    b = unpack(lax.while_loop(lambda c: work(unpack(c)), body, pack(bracket)))
    return b._replace(e_hi=b.e_hi.astype(bracket.e_hi.dtype))


def _fire(mech, gate, mask, k, h, y, dt, slack, state: _Instant):
    """Broadcast where `mask` at the current instant, with the gap bookkeeping."""
    since = _since(k, h, state.last_event, state.offset, dt)
    refire = mask & (state.last_event >= 0)
    inf = jnp.asarray(jnp.inf, since.dtype)
    min_gap = jnp.minimum(state.min_gap, jnp.min(jnp.where(refire, since, inf)))
    short = state.short_gaps + (refire & (since < dt * (1 - slack))).astype(jnp.int32)
    held, last_event = fire(mech, gate, mask, k, y, state.held, state.last_event)
    offset = jnp.where(mask, h, state.offset)
    records = None if state.records is None else _event_log.log_instant(state.records, mask, h)
    return state._replace(held=held, last_event=last_event, offset=offset,
                          events=state.events + mask.astype(jnp.int32), min_gap=min_gap, short_gaps=short,
                          fired_here=state.fired_here | mask, records=records)


def initial_carry(sc, mech, gate, metrics, dt, k0, last_event, method="rk4") -> StepCarry:
    """`step.initial_carry` for located events (ideal channel only: `simulate`
    refuses a channel with them): `ahead` holds the trigger values E at t_0 (not
    the gate's weights) and each agent's event offset is 0."""
    carry = _grid_initial_carry(sc, mech, gate, metrics, dt, k0, last_event, method=method)
    offset = jnp.zeros(sc.x.shape, sc.dtype)
    values = trigger_values(sc.at_step(k0, dt), mech, dt, k0 * dt, _since(k0, 0.0, last_event, offset, dt), carry.ode,
                            carry.held, located=True)
    return carry._replace(ahead=values, event_offset=offset)


class _Setting(NamedTuple):
    """What every instant of a run shares (static but for the scenario)."""

    sc: Any  # the scenario of the current grid step (`Scenario.at_step`)
    mech: Any
    gate: Any
    method: Any  # an `etc_jax.simulation.methods` object
    dt: Any
    cap: int
    stage_loop: bool  # the search's RK4 stages as a loop (`_search`)


def _tolerances(dtype, dt):
    rel = time_tolerance(dtype)
    # Gaps within `slack` of dt are not counted as shorter than dt (the locator's
    # resolution, with room for rounding).
    return rel * dt, 16 * rel


def _step_start(sc, mech, method, dt, carry: StepCarry, log_size=None):
    """(the scenario of grid step k, the instant t_k of that step, before its
    cascade and search: `_begin`; its `search` holds zeros of the search's shapes,
    so that the loop state has one structure from the start). `log_size`: the
    records of the step's instants for an event log (`cap + 1`), or None."""
    k, y0 = carry.step, carry.ode
    ahead = carry.ahead
    if sc.switching is not None:
        # The graph active on [t_k, t_{k+1}) (a switching scenario; for a fixed graph
        # `at_step` is the scenario itself). A switch at t_k changes what the
        # triggers at t_k see, so E there is evaluated again with this step's graph
        # (`ahead` was evaluated at the end of the previous step, with its graph).
        sc = sc.at_step(k, dt)
        ahead = trigger_values(sc, mech, dt, k * dt, _since(k, 0.0, carry.last_event, carry.event_offset, dt),
                               y0, carry.held, located=True)
    dtype = sc.dtype
    zeros = jnp.zeros(sc.x.shape, jnp.int32)
    start = _Instant(
        h=jnp.zeros((), dtype), y=y0, held=carry.held, last_event=carry.last_event, offset=carry.event_offset,
        values=ahead, force=(k == 0) & mech.initial_broadcast, fired_here=jnp.zeros(sc.x.shape, bool),
        located=jnp.zeros((), jnp.int32), events=zeros, min_gap=jnp.asarray(jnp.inf, dtype),
        short_gaps=zeros, done=carry.diverged, overflow=jnp.zeros((), bool), iteration=jnp.zeros((), jnp.int32),
        search=None)
    if log_size is not None:
        start = start._replace(records=_event_log.empty_step_records(log_size, sc.n_agents, dtype))
    if method.adaptive:
        start = start._replace(substeps=jnp.zeros((), jnp.int32), unresolved=jnp.zeros((), bool),
                               h_next=carry.substep)
    shapes = jax.eval_shape(lambda s: _search_from(sc, mech, method, dt, k, s), start)
    return sc, start._replace(search=jax.tree_util.tree_map(lambda a: jnp.zeros(a.shape, a.dtype), shapes))


def _search_from(sc, mech, method, dt, k, s: _Instant, stage_loop=False) -> _Search:
    """The search of the rest of the step from the current instant of `s` (after
    its cascade): `_search`, or `_search_substeps` with error control."""
    if method.adaptive:
        return _search_substeps(sc, mech, method, dt, k, s.h, s.y, s.held, s.last_event, s.offset, s.values,
                                s.h_next, s.substeps, ~s.done)
    return _search(sc, mech, method, dt, k, s.h, s.y, s.held, s.last_event, s.offset, s.values,
                   stage_loop=stage_loop)


def _has_work(s: _Instant, cap):
    # A step has at most cap + 1 searches (the first, and one after each located
    # instant), so the bound cap + 2 is never what stops it.
    return ~s.done & (s.iteration < cap + 2)


def _trigger(setting: _Setting, k, h, y, s: _Instant):
    """E at t_k + h from the state y there, with the held values of `s`."""
    sc, mech, dt = setting.sc, setting.mech, setting.dt
    return trigger_values(sc, mech, dt, k * dt + h, _since(k, h, s.last_event, s.offset, dt), y, s.held,
                          located=True)


# What a cascade round changes: the loop over rounds carries only these (every
# leaf of a while loop's state costs a select and often a copy per iteration).
_CASCADE_FIELDS = ("held", "last_event", "offset", "values", "force", "fired_here", "events", "min_gap",
                   "short_gaps", "records")


def _cascade(setting: _Setting, k, s: _Instant) -> _Instant:
    """Fire at the current instant until no new agent's trigger holds (at most N
    rounds; each one trigger evaluation). A scenario done with the step has none."""
    mech, gate, dt, n = setting.mech, setting.gate, setting.dt, setting.sc.n_agents
    _, slack = _tolerances(setting.sc.dtype, dt)

    def state(c):
        return s._replace(**dict(zip(_CASCADE_FIELDS, c[0])))

    def due(c):
        s = state(c)
        return ~s.done & jnp.any(((s.values >= 0) | s.force) & ~s.fired_here) & (c[1] <= n)

    def round_(c):
        s = state(c)
        new = ((s.values >= 0) | s.force) & ~s.fired_here
        s = _fire(mech, gate, new, k, s.h, s.y, dt, slack, s)
        s = s._replace(force=jnp.zeros((), bool), values=_trigger(setting, k, s.h, s.y, s))
        return tuple(getattr(s, f) for f in _CASCADE_FIELDS), c[1] + 1

    c = lax.while_loop(due, round_, (tuple(getattr(s, f) for f in _CASCADE_FIELDS), jnp.zeros((), jnp.int32)))
    return state(c)._replace(fired_here=jnp.zeros_like(s.fired_here))


def _begin(setting: _Setting, k, s: _Instant) -> _Instant:
    """The current instant's cascade, then the search of the rest of the step from
    it (`_search`): a scenario with no crossing bracketed ends the step at
    t_{k+1}; the others keep the bracket for `_instant`. A scenario done with
    the step (diverged) comes back as it came but for `search` and `iteration`,
    which nothing reads once a scenario is done."""
    sc, mech, method, dt = setting.sc, setting.mech, setting.method, setting.dt
    c = _cascade(setting, k, s)
    search = _search_from(sc, mech, method, dt, k, c, stage_loop=setting.stage_loop)
    # Masks on the fields that differ only: a select per leaf of the whole state
    # (the search's stages included) was a large share of an instant's operations.
    # A scenario that came done is unchanged by the cascade (it has no rounds).
    ends = ~search.found & ~s.done
    c = c._replace(h=jnp.where(ends, jnp.asarray(dt, sc.dtype), c.h), y=_where(ends, search.y_end, c.y),
                   values=jnp.where(ends, search.e_end, c.values), done=c.done | ends,
                   iteration=c.iteration + 1, search=search)
    if method.adaptive:  # (a scenario that came done searched nothing)
        c = c._replace(substeps=c.substeps + search.attempts, unresolved=c.unresolved | search.unresolved,
                       h_next=jnp.where(s.done, c.h_next, search.h_next))
    return c


def _polish(setting: _Setting, k, s: _Instant, h_root, e_root):
    """The root found along the continuous extension, moved by one Newton step on
    the integrated state: (h, y there, E there with the crossing agents at >= 0).
    The extension's error, O(h^4) where RK4's is O(h^5), would otherwise shift
    every event by up to ~1e-7 of its time scale in float64 and, through the held
    values, the states after it."""
    sc, mech, method, dt = setting.sc, setting.mech, setting.method, setting.dt
    t0 = k * dt + s.h
    # Straight-line RK4 (`stages`), not `integrate`'s loop over stages: in the queue's
    # few scenarios the loop's copies of its state cost more than it saves.
    _, y_root = stages(sc, mech, method, t0, s.y, h_root, s.held, dt=dt)
    return _newton(setting, k, s, h_root, e_root, y_root)


def _polish_substep(setting: _Setting, k, s: _Instant, h_root, e_root):
    """`_polish` with error control: the state at the root is one step without
    control from the start of the sub-step that holds the root (of order 5
    between events, as the sub-step itself)."""
    sc, mech, method, dt = setting.sc, setting.mech, setting.method, setting.dt
    search = s.search
    t0 = k * dt + s.h
    f = lambda z_t, z: rhs(sc, mech, dt, z_t, z, s.held)  # noqa: E731
    # Its first stage is the sub-step's (FSAL: f at the sub-step's start).
    y_root, _, _ = method.step(f, t0 + search.start, search.y_start, h_root - search.start, search.ks.ks[0])
    return _newton(setting, k, s, h_root, e_root, y_root)


def _newton(setting: _Setting, k, s: _Instant, h_root, e_root, y_root):
    """The polish of `_polish`: one Newton step of the crossing trigger along the
    flow's tangent at the state `y_root` at the root found."""
    sc, mech, dt = setting.sc, setting.mech, setting.dt
    dtype = sc.dtype
    t0 = k * dt + s.h
    f_root = rhs(sc, mech, dt, t0 + h_root, y_root, s.held)

    def along(delta):  # E at h_root + delta along the flow's tangent
        y = jax.tree_util.tree_map(lambda a, b: a + delta * b, y_root, f_root)
        return _trigger(setting, k, s.h + h_root + delta, y, s)

    zero = jnp.zeros((), dtype)
    e_int, slope = jax.jvp(along, (zero,), (jnp.ones((), dtype),))
    crossing = e_root >= 0
    rising = crossing & (slope > 0)
    delta = jnp.min(jnp.where(rising, -e_int / jnp.where(rising, slope, 1.0), jnp.inf))
    h_rem = dt - s.h
    ok = jnp.isfinite(delta) & (jnp.abs(delta) <= POLISH_LIMIT * h_rem) & (h_root + delta > 0) \
        & (h_root + delta <= h_rem)
    delta = jnp.where(ok, delta, zero)
    # y at the polished root: one Euler step of length delta from y_root, an
    # error O(delta^2) (delta ~ 1e-7 of the time scale of E).
    y = jax.tree_util.tree_map(lambda a, b: a + delta * b, y_root, f_root)
    values = e_int + delta * slope
    return h_root + delta, y, jnp.where(crossing, jnp.maximum(values, 0.0), values)


def _advance(setting: _Setting, k, s: _Instant) -> _Instant:
    """From an instant with a crossing bracketed (`_begin`): the root (`_refine`),
    then one more RK4 step to it (the state between events stays of order 4) and
    its polish. At the cap the rest of the step is the grid's instead: the
    search's step to t_{k+1}, the step flagged."""
    sc, mech, dt, cap = setting.sc, setting.mech, setting.dt, setting.cap
    tol_h, _ = _tolerances(sc.dtype, dt)
    search = s.search
    trig = _extension(sc, mech, dt, k, s.h, s.y, s.held, s.last_event, s.offset, search.ks)
    b = _refine(trig, search.found, search.bracket, tol_h)
    h_root, y_root, values = _polish(setting, k, s, b.hi, b.e_hi)
    over = s.located >= cap
    return s._replace(h=jnp.where(over, jnp.asarray(dt, sc.dtype), s.h + h_root),
                      y=_where(over, search.y_end, y_root), values=jnp.where(over, search.e_end, values),
                      located=s.located + (~over).astype(jnp.int32), done=s.done | over,
                      overflow=s.overflow | over)


def _advance_substep(setting: _Setting, k, s: _Instant) -> _Instant:
    """`_advance` with error control: the root along the dense output of the
    sub-step that holds it, the state there from that sub-step's start
    (`_polish_substep`). At the cap the rest of the step is integrated without
    locating (controlled sub-steps from that sub-step's end to t_{k+1}, within
    the step's bound of sub-steps), the step flagged."""
    sc, mech, method, dt, cap = setting.sc, setting.mech, setting.method, setting.dt, setting.cap
    tol_h, _ = _tolerances(sc.dtype, dt)
    search = s.search
    trig = _sub_extension(sc, mech, method, dt, k, s.h, s.held, s.last_event, s.offset, search)
    b = _refine(trig, search.found, search.bracket, tol_h)
    h_root, y_root, values = _polish_substep(setting, k, s, b.hi, b.e_hi)
    over = s.located >= cap
    h_rem = dt - s.h
    rest = integrate_substeps(sc, mech, method, k * dt + s.h + search.stop, search.y_end, h_rem - search.stop,
                              s.held, search.h_next, method.max_substeps - s.substeps, over & ~s.done, dt=dt)
    e_rest = trigger_values(sc, mech, dt, (k + 1) * dt, _since(k + 1, 0.0, s.last_event, s.offset, dt), rest.y,
                            s.held, located=True)
    return s._replace(h=jnp.where(over, jnp.asarray(dt, sc.dtype), s.h + h_root),
                      y=_where(over, rest.y, y_root), values=jnp.where(over, e_rest, values),
                      located=s.located + (~over).astype(jnp.int32), done=s.done | over,
                      overflow=s.overflow | over, substeps=s.substeps + rest.attempts,
                      unresolved=s.unresolved | rest.unresolved, h_next=jnp.where(over, rest.h_next, s.h_next))


def _advance_from(setting: _Setting, k, s: _Instant) -> _Instant:
    """`_advance`, or `_advance_substep` with error control."""
    return (_advance_substep if setting.method.adaptive else _advance)(setting, k, s)


def _instant(setting: _Setting, k, s: _Instant) -> _Instant:
    """One located instant from a scenario with a crossing bracketed: go there
    (`_advance`), fire its cascade and search the rest of the step (`_begin`)."""
    return _begin(setting, k, _advance_from(setting, k, s))


def _step_end(metrics, bound, carry: StepCarry, state: _Instant):
    """The new carry after grid step k and each agent's broadcasts in it."""
    k, y0 = carry.step, carry.ode
    # A step stopped by the iteration bound (not reached) ends flagged.
    state = state._replace(overflow=state.overflow | (~state.done & ~carry.diverged))
    y_next, e_next, diverged, blew_up = freeze(state.y, y0, bound, carry.diverged)
    info = StepInfo(k=k, fire=state.events > 0, last_event=carry.last_event, ode=y_next, error=e_next,
                    diverged=diverged, blew_up=blew_up, overflow=state.overflow, events=state.events,
                    min_gap=state.min_gap, short_gaps=state.short_gaps, unresolved=state.unresolved,
                    records=state.records)
    metric_states = tuple(m.update(s, info) for m, s in zip(metrics, carry.metrics))
    # The event offsets are kept relative to each agent's own last step.
    new = carry._replace(step=k + 1, ode=y_next, held=state.held, last_event=state.last_event,
                         event_offset=state.offset, diverged=diverged, ahead=state.values,
                         metrics=metric_states, substep=state.h_next)
    return new, state.events


def located_step(sc, mech, gate, metrics, dt, bound, method, options, carry: StepCarry, *, cap: int):
    """One grid step t_k -> t_{k+1} with located events (module docstring); returns
    the new carry and each agent's broadcasts in the step ((N,) int32). Every
    scenario's step starts with its cascade at t_k and its search (`_begin`), which
    ends a step without events; with `options.located_queue` (the default) and a
    batch larger than it, the instants of the others run in a work queue
    (`_instants`); else a loop of `_instant` masked over the batch."""
    k, y0 = carry.step, carry.ode
    method = _methods.get(method)
    sc, start = _step_start(sc, mech, method, dt, carry, _log_size(metrics, cap))
    if mech.continuous_hold:
        # Continuous communication: the grid step with held values following the state.
        _, slack = _tolerances(sc.dtype, dt)
        mask = ((start.values >= 0) | start.force) & ~carry.diverged
        state = _fire(mech, gate, mask, k, start.h, y0, dt, slack, start)
        if method.adaptive:
            solved = integrate_substeps(sc, mech, method, k * dt, y0, dt, state.held, state.h_next,
                                        method.max_substeps, ~carry.diverged, dt=dt, follow=True)
            y_end = solved.y
            state = state._replace(unresolved=solved.unresolved, h_next=solved.h_next)
        else:
            y_end = integrate(sc, mech, method, k * dt, y0, dt, state.held, options, dt=dt, follow=True)
        state = state._replace(h=jnp.asarray(dt, sc.dtype), y=y_end)
        offset_end = _since(k + 1, 0.0, state.last_event, state.offset, dt)
        values = trigger_values(sc, mech, dt, (k + 1) * dt, offset_end, y_end, state.held, located=True)
        state = state._replace(values=values, done=jnp.ones((), bool))
        return _step_end(metrics, bound, carry, state)
    setting = _Setting(sc, mech, gate, method, dt, cap, _stage_loop(options, method, sc))
    if options.located_queue:
        state = _instants(setting, k, start, options.located_queue, options.located_small_queue)
    else:
        state = _step_instants(setting, k, start)
    return _step_end(metrics, bound, carry, state)


def _log_size(metrics, cap):
    """Records per step of an event log (the instant t_k and at most `cap` located
    ones), or None without a log."""
    return cap + 1 if _event_log.recording(metrics) else None


def _next_instant(setting: _Setting, k, s: _Instant) -> _Instant:
    """`_instant` where the scenario still has work in this step, else `s`."""
    return _where_instant(_has_work(s, setting.cap), _instant(setting, k, s), s)


def _step_instants(setting: _Setting, k, start: _Instant) -> _Instant:
    """The step's first search and the loop over its instants (under a batch,
    masked) as one loop, whose first iteration (no search yet: `iteration` 0)
    only searches: the program then holds one copy of `_begin` and `_advance`,
    not two of `_begin` (1.5x the compile time of a small located program, with
    the search outside the loop), at the price of `_advance` masked off for the
    whole batch in that first iteration."""
    def body(s):
        return _begin(setting, k, _where_instant(s.iteration > 0, _advance_from(setting, k, s), s))

    return lax.while_loop(lambda s: _has_work(s, setting.cap), body, start)


def _instants(setting: _Setting, k, s: _Instant, queue: int, small: int = 0) -> _Instant:
    """The step's first search and its located instants from its start `s`
    (`_step_instants`); under a batch larger than `queue`, the first search for
    the whole batch and the instants in a work queue of `queue` scenarios.

    A `lax.while_loop` whose condition is batched runs its body for the whole
    batch while some scenario has work, each scenario's update masked: a step costs
    the batch `B x` (the busiest scenario's instants) instants. Here (a
    `jax.custom_batching.custom_vmap` rule) each iteration gathers the first
    `queue` scenarios that still have work (`jnp.nonzero` with a fixed size),
    takes each of them one instant further (`_instant` under `jax.vmap`) and
    scatters them back, until no scenario has work: the step costs about
    max(busiest scenario's instants, instants of all scenarios / queue)
    iterations of `queue` scenarios. A step without events never enters (its
    first search, `_begin`, ended it), and a scenario with r located instants in
    the step enters for r iterations, since each instant ends with the search of
    the rest of the step. While more than `WHOLE_BATCH_SHARE` of the batch has work
    (at k = 0, or a batch that chatters), iterations take the whole batch as the
    plain loop does; once at most `small` scenarios have work (a chattering or Zeno
    scenario at the cap), a queue of `small` places. Per scenario the sequence of
    instants is the one of the plain loop (a scenario that waits for a place
    changes nothing), so no number depends on the batch, its order or the queue's
    sizes (but a queue of one place: `ExecutionOptions` refuses it). The
    trade-offs: a gather and a scatter per
    iteration of each scenario's setting and loop state (with its search's
    stages), packed into one array per dtype (`_Packing`); the loops inside an
    instant (root finding, cascade) run for the busiest of `queue` scenarios, so a
    smaller queue wastes less on scenarios out of step and a larger one has fewer
    iterations; and the instant is compiled three times (whole batch, `queue` and
    `small` places), 5-15 s more per located program than one loop, where the
    batch on a device is larger than `queue` (a smaller one runs the plain loop, as
    `located_queue=0`). README,
    "Located events beside the grid"."""
    sc, mech, dt = setting.sc, setting.mech, setting.dt

    def scenario_setting(sc, mech, dt):  # the setting with one scenario's (or place's) values
        return setting._replace(sc=sc, mech=mech, dt=dt)

    def lane(sc, mech, k, dt, s):
        return _next_instant(scenario_setting(sc, mech, dt), k, s)

    def begin(sc, mech, k, dt, s):
        return _begin(scenario_setting(sc, mech, dt), k, s)

    def has_work(s):
        return _has_work(s, setting.cap)

    def plain(sc, mech, k, dt, s):
        return _step_instants(scenario_setting(sc, mech, dt), k, s)

    @custom_vmap
    def finish(sc, mech, k, dt, s):
        return plain(sc, mech, k, dt, s)

    @finish.def_vmap
    def _queued(axis_size, in_batched, sc, mech, k, dt, s):
        b_sc, b_mech, b_k, b_dt, b_s = in_batched
        s = jax.tree_util.tree_map(lambda a, b: a if b else jnp.broadcast_to(a, (axis_size,) + jnp.shape(a)),
                                   s, b_s)
        axis = functools.partial(jax.tree_util.tree_map, lambda b: 0 if b else None)
        in_axes = (axis(b_sc), axis(b_mech), axis(b_k), axis(b_dt), 0)
        if axis_size <= queue:  # the queue would hold the whole batch: the plain loop
            s = jax.vmap(plain, in_axes=in_axes)(sc, mech, k, dt, s)
            return s, jax.tree_util.tree_map(lambda _: True, s)
        lanes = jax.vmap(lane, in_axes=in_axes)

        def whole(s):
            return lanes(sc, mech, k, dt, s)

        # Every scenario's first search, for the whole batch: a step without events
        # ends there and never enters the loops below.
        s = jax.vmap(begin, in_axes=in_axes)(sc, mech, k, dt, s)
        # While most of the batch has work (k = 0, a chattering or Zeno batch), an
        # iteration takes the whole batch, masked, with no gather or scatter; then
        # the queue. A scenario's work only ends within a step: the count only falls.
        s = lax.while_loop(lambda s: jnp.sum(has_work(s)) > axis_size * WHOLE_BATCH_SHARE, whole, s)

        # The queue moves each scenario's setting and loop state as one array per
        # dtype (`_Packing`): a gather and a scatter per leaf were most of an
        # iteration's XLA operations (~90 of ~150 at N = 6).
        flat, tree = jax.tree_util.tree_flatten((sc, mech, k, dt))
        flags = tree.flatten_up_to((b_sc, b_mech, b_k, b_dt))
        shared = [None if b else a for a, b in zip(flat, flags)]
        given = _Packing([a[0] for a, b in zip(flat, flags) if b])
        state = _Packing(jax.tree_util.tree_map(lambda a: a[0], s))
        given_packed = jax.vmap(given.pack)([a for a, b in zip(flat, flags) if b]) if given.dtypes else ()

        def instant(given_lane, state_lane):
            mine = iter(given.unpack(given_lane))
            sc, mech, k, dt = tree.unflatten([next(mine) if b else a for a, b in zip(shared, flags)])
            # Every place taken holds a scenario with work (or its result is dropped).
            out = _instant(scenario_setting(sc, mech, dt), k, state.unpack(state_lane))
            return state.pack(out)

        instants = jax.vmap(instant)

        def queue_of(places):
            def body(packed):
                s_packed, work = packed
                # The first `places` scenarios with work; unused places point past
                # the batch (gathered as its last scenario, their results dropped).
                idx = jnp.nonzero(work, size=places, fill_value=axis_size)[0]

                def take(a):
                    return jnp.take(a, idx, axis=0, mode="clip")

                out = instants(tuple(map(take, given_packed)), tuple(map(take, s_packed)))
                more = has_work(jax.vmap(state.unpack)(out))
                return (tuple(a.at[idx].set(o, mode="drop") for a, o in zip(s_packed, out)),
                        work.at[idx].set(more, mode="drop"))

            return body

        packed = (jax.vmap(state.pack)(s), has_work(s))
        if 0 < small < queue:
            # A few scenarios left (a chattering or Zeno one, up to the cap's
            # instants per step): a queue of `small` places, so that they do not
            # pay for `queue` places each iteration.
            packed = lax.while_loop(lambda c: jnp.sum(c[1]) > small, queue_of(queue), packed)
            packed = lax.while_loop(lambda c: jnp.any(c[1]), queue_of(small), packed)
        else:
            packed = lax.while_loop(lambda c: jnp.any(c[1]), queue_of(queue), packed)
        packed, _ = packed
        s = jax.vmap(state.unpack)(packed)
        return s, jax.tree_util.tree_map(lambda _: True, s)

    return finish(sc, mech, k, dt, s)


class _Packing:
    """One scenario's pytree as one flat array per dtype, and back (`pack`,
    `unpack`; the leaves in order, each raveled)."""

    def __init__(self, example):
        leaves, self.tree = jax.tree_util.tree_flatten(example)
        self.shapes = [jnp.shape(a) for a in leaves]
        self.dtypes = sorted({jnp.result_type(a).name for a in leaves})
        # (which array, offset in it) of each leaf
        self.places, filled = [], dict.fromkeys(self.dtypes, 0)
        for a, shape in zip(leaves, self.shapes):
            name = jnp.result_type(a).name
            size = int(math.prod(shape))
            self.places.append((self.dtypes.index(name), filled[name]))
            filled[name] += size

    def pack(self, tree):
        leaves = self.tree.flatten_up_to(tree)
        groups = [[] for _ in self.dtypes]
        for a, (which, _) in zip(leaves, self.places):
            groups[which].append(jnp.ravel(a))
        return tuple(jnp.concatenate(g) for g in groups)

    def unpack(self, arrays):
        leaves = [lax.slice_in_dim(arrays[which], offset, offset + int(math.prod(shape))).reshape(shape)
                  for (which, offset), shape in zip(self.places, self.shapes)]
        return self.tree.unflatten(leaves)


def located_run(sc, mech, gate, metrics, dt, bound, method, options, carry: StepCarry, length: int, *,
                cap: int):
    """`length` grid steps with located events, as `length` calls of
    `located_step`, and each agent's broadcasts over them.

    One loop over located instants instead of a loop over grid steps with a loop
    over instants inside: each iteration takes every scenario one instant further
    (to its next root, or from the end of its step to the next step's start), then
    searches on from there (`_begin`), so that under a batch the scenarios do not
    wait for each other at every grid step. A batch then costs what its busiest
    scenario costs over the whole run, max over scenarios of (steps + located
    instants) iterations, not the sum over steps of each step's busiest scenario.
    The price: every iteration also does a step's end (the divergence freeze and
    the metrics) and start, masked. Not for `Mechanism.continuous_hold` rules (one
    iteration per step: `located_step`).
    """
    method = _methods.get(method)
    k_end = carry.step + length
    count = per_scenario(jnp.zeros(carry.ode.x.shape, jnp.int32), carry.ode.x)  # see `simulator._simulate_one`

    def setting_at(k):
        sc_k = sc.at_step(k, dt) if sc.switching is not None else sc
        return _Setting(sc_k, mech, gate, method, dt, cap, _stage_loop(options, method, sc_k))

    log_size = _log_size(metrics, cap)
    _, start = _step_start(sc, mech, method, dt, carry, log_size)
    start = _begin(setting_at(carry.step), carry.step, start)

    def pending(state):
        # A diverged scenario's steps change nothing but its step counter (see
        # `simulator._run_steps`): it stops there, and its counter is set to the end.
        carry, _, _ = state
        return (carry.step < k_end) & ~carry.diverged

    def body(state):
        carry, s, count = state
        k = carry.step
        s = _where_instant(_has_work(s, cap), _advance_from(setting_at(k), k, s), s)
        # A scenario done with its step ends it and starts the next; either way the
        # search goes on from where it now is (one search per iteration).
        ended = ~_has_work(s, cap)
        new_carry, events = _step_end(metrics, bound, carry, s)
        _, s_next = _step_start(sc, mech, method, dt, new_carry, log_size)
        carry = _where(ended, new_carry, carry)
        s = _where_instant(ended, s_next._replace(search=s.search), s)
        s = _begin(setting_at(carry.step), carry.step, s)
        return carry, s, count + jnp.where(ended, events, 0)

    carry, _, count = lax.while_loop(pending, body, (carry, start, count))
    return carry._replace(step=k_end), count
