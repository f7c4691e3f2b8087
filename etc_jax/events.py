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
2. From tau, the earliest time in (tau, t_{k+1}] where some agent's E_i >= 0 is
   located (`locate`), the state at tau + h being one RK4 step of length h from
   tau (`step.integrate`, held values constant: order 4 between events); the
   scenario advances exactly there (to the bracket's upper end, where E_i >= 0
   holds: an event is never early) and goes back to 1. Without a root it
   advances to t_{k+1} and the step is done; E at t_{k+1} is carried as the next
   step's trigger (`StepCarry.ahead`), so nothing is evaluated twice.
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
still has work"; under a batch (`jax.vmap` or `etc_jax._batch_last`) they run
while some scenario of the batch has work, each scenario's updates masked, so a
batch costs what its busiest scenario costs in each step. The decision of each
iteration (the trigger values at the current instant) is computed at the end of
the previous one and carried in the loop state.
"""

from __future__ import annotations

from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
from jax import lax

from .step import (StepCarry, StepInfo, fire, freeze, initial_carry as _grid_initial_carry, integrate,
                   trigger_values)

__all__ = ["located_step", "initial_carry", "locate", "time_tolerance", "LOCATE_SAMPLES",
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


def time_tolerance(dtype) -> float:
    """The root finder's bracket width relative to dt, for `dtype`."""
    return max(TIME_TOLERANCE, 4 * float(jnp.finfo(dtype).eps))


class _Instant(NamedTuple):
    """The located loop's state: one scenario at the current instant t_k + h."""

    h: Any  # offset of the current instant into the step (seconds)
    y: Any  # state at the current instant
    held: Any
    last_event: Any  # (N,) grid step of each agent's last broadcast
    offset: Any  # (N,) its offset into that step
    values: Any  # (N,) E at the current instant (the decision of the next iteration)
    force: Any  # () the initial broadcast is still due (k = 0)
    fired_here: Any  # (N,) fired at the current instant
    located: Any  # () located instants so far in this step
    events: Any  # (N,) broadcasts in this step
    min_gap: Any  # () smallest gap between two broadcasts of one agent in this step
    short_gaps: Any  # (N,) broadcasts less than dt after the previous one
    done: Any  # () reached t_{k+1}
    overflow: Any  # () the cap was reached in this step
    iteration: Any  # () loop iterations (a bound against any hang)


def _since(k, h, last_event, offset, dt):
    return (k - last_event) * dt + (h - offset)


def _where(mask, new, old):
    return jax.tree_util.tree_map(lambda a, b: jnp.where(mask, a, b), new, old)


def locate(sc, mech, method, options, dt, k, h0, y0, held, last_event, offset, values, tol_h):
    """The earliest h in (0, dt - h0] where some E_i(t_k + h0 + h) >= 0, from y0 at
    t_k + h0 with `held` constant (`values`: E at h = 0).

    Returns (found, h_root, y at h0 + h_root, E there, y at the step's end).
    h_root is the upper end of the final bracket (some E_i >= 0 there), within
    `tol_h` of the crossing (or an exact root). E at h_root is returned as
    evaluated here, so that the agents found are the ones that fire: evaluated
    again at the new instant, from a time rounded differently, a trigger at
    zero could come out just below it (seen in float32), and the instant would
    pass with nobody firing.
    """
    t0 = k * dt + h0
    since0 = _since(k, h0, last_event, offset, dt)
    h_rem = dt - h0

    def state_at(h):
        return integrate(sc, mech, method, t0, y0, h, held, options, dt=dt)

    def trig(h, y):
        return trigger_values(sc, mech, dt, t0 + h, since0 + h, y, held, located=True)

    # The samples (see LOCATE_SAMPLES); the last is the step's end.
    hs, ys, es = [jnp.zeros_like(h_rem)], [y0], [values]
    for j in range(1, LOCATE_SAMPLES + 1):
        h = h_rem if j == LOCATE_SAMPLES else h_rem * (j / LOCATE_SAMPLES)
        y = state_at(h)
        hs.append(h)
        ys.append(y)
        es.append(trig(h, y))
    gs = [jnp.max(e) for e in es]
    y_end = ys[-1]
    # The earliest sample with some E_i >= 0 (written as masks from the last back).
    found = jnp.zeros((), bool)
    lo, glo, hi, ghi, y_hi, e_hi = hs[0], gs[0], hs[-1], gs[-1], y_end, es[-1]
    for j in range(LOCATE_SAMPLES, 0, -1):
        hit = gs[j] >= 0
        found = found | hit
        lo, glo = jnp.where(hit, hs[j - 1], lo), jnp.where(hit, gs[j - 1], glo)
        hi, ghi = jnp.where(hit, hs[j], hi), jnp.where(hit, gs[j], ghi)
        y_hi, e_hi = _where(hit, ys[j], y_hi), jnp.where(hit, es[j], e_hi)
    found = found & (h_rem > 0)

    class Bracket(NamedTuple):
        lo: Any
        glo: Any
        hi: Any
        ghi: Any
        y_hi: Any
        e_hi: Any  # (N,) E at hi
        side: Any  # +1: hi moved last, -1: lo moved last, 0: neither yet
        iteration: Any

    def work(b):
        # An exact root at hi (a linear trigger such as `Periodic`'s) ends the search.
        return found & (b.hi - b.lo > tol_h) & (b.ghi != 0) & (b.iteration < MAX_ROOT_ITERATIONS)

    def body(b):
        width = b.hi - b.lo
        secant = b.hi - b.ghi * width / (b.ghi - b.glo)
        ok = (b.glo < 0) & jnp.isfinite(secant) & (secant > b.lo) & (secant < b.hi)
        c = jnp.where(ok, secant, b.lo + width / 2)
        yc = state_at(c)
        ec = trig(c, yc)
        gc = jnp.max(ec)
        up = gc >= 0  # the crossing is at or before c
        # Illinois: an end kept twice in a row has its value halved.
        glo = jnp.where(up, jnp.where(b.side == 1, b.glo / 2, b.glo), gc)
        ghi = jnp.where(up, gc, jnp.where(b.side == -1, b.ghi / 2, b.ghi))
        new = Bracket(lo=jnp.where(up, b.lo, c), glo=glo, hi=jnp.where(up, c, b.hi), ghi=ghi,
                      y_hi=_where(up, yc, b.y_hi), e_hi=jnp.where(up, ec, b.e_hi), side=jnp.where(up, 1, -1).astype(jnp.int32),
                      iteration=b.iteration + 1)
        keep = work(b)
        return _where(keep, new, b)

    b = Bracket(lo, glo, hi, ghi, y_hi, e_hi, jnp.zeros((), jnp.int32), jnp.zeros((), jnp.int32))
    b = lax.while_loop(work, body, b)
    return found, b.hi, b.y_hi, b.e_hi, y_end


def _fire(mech, gate, mask, k, h, y, dt, slack, state: _Instant):
    """Broadcast where `mask` at the current instant, with the gap bookkeeping."""
    since = _since(k, h, state.last_event, state.offset, dt)
    refire = mask & (state.last_event >= 0)
    inf = jnp.asarray(jnp.inf, since.dtype)
    min_gap = jnp.minimum(state.min_gap, jnp.min(jnp.where(refire, since, inf)))
    short = state.short_gaps + (refire & (since < dt * (1 - slack))).astype(jnp.int32)
    held, last_event = fire(mech, gate, mask, k, y, state.held, state.last_event)
    offset = jnp.where(mask, h, state.offset)
    return state._replace(held=held, last_event=last_event, offset=offset,
                          events=state.events + mask.astype(jnp.int32), min_gap=min_gap, short_gaps=short,
                          fired_here=state.fired_here | mask)


def initial_carry(sc, mech, gate, metrics, dt, k0, last_event, link=None) -> StepCarry:
    """`step.initial_carry` for located events: `ahead` holds the trigger values
    E at t_0 (not the gate's weights) and each agent's event offset is 0."""
    if link is not None:
        raise ValueError("channel= is not supported with events='located'")
    carry = _grid_initial_carry(sc, mech, gate, metrics, dt, k0, last_event)
    offset = jnp.zeros(sc.x.shape, sc.dtype)
    values = trigger_values(sc.at_step(k0, dt), mech, dt, k0 * dt, _since(k0, 0.0, last_event, offset, dt), carry.ode,
                            carry.held, located=True)
    return carry._replace(ahead=values, event_offset=offset)


def located_step(sc, mech, gate, metrics, dt, bound, method, options, carry: StepCarry, *, cap: int):
    """One grid step t_k -> t_{k+1} with located events (module docstring); returns
    the new carry and each agent's broadcasts in the step ((N,) int32)."""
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
    rel = time_tolerance(dtype)
    tol_h = rel * dt
    # Gaps within this of dt are not counted as shorter than dt (the locator's
    # resolution, with room for rounding).
    slack = 16 * rel
    n = sc.n_agents
    zeros = jnp.zeros(sc.x.shape, jnp.int32)
    start = _Instant(
        h=jnp.zeros((), dtype), y=y0, held=carry.held, last_event=carry.last_event, offset=carry.event_offset,
        values=ahead, force=(k == 0) & mech.initial_broadcast, fired_here=jnp.zeros(sc.x.shape, bool),
        located=jnp.zeros((), jnp.int32), events=zeros, min_gap=jnp.asarray(jnp.inf, dtype),
        short_gaps=zeros, done=carry.diverged, overflow=jnp.zeros((), bool), iteration=jnp.zeros((), jnp.int32))

    if mech.continuous_hold:
        # Continuous communication: the grid step with held values following the state.
        mask = ((start.values >= 0) | start.force) & ~carry.diverged
        state = _fire(mech, gate, mask, k, start.h, y0, dt, slack, start)
        y_end = integrate(sc, mech, method, k * dt, y0, dt, state.held, options, dt=dt, follow=True)
        state = state._replace(h=jnp.asarray(dt, dtype), y=y_end)
        offset_end = _since(k + 1, 0.0, state.last_event, state.offset, dt)
        values = trigger_values(sc, mech, dt, (k + 1) * dt, offset_end, y_end, state.held, located=True)
        state = state._replace(values=values)
    else:
        # At most N + 1 iterations per instant (cascade rounds, then the search),
        # and at most cap + 1 instants after t_k.
        max_iterations = (cap + 2) * (n + 1) + 1

        def work(s):
            return ~s.done & (s.iteration < max_iterations)

        def body(s):
            new = ((s.values >= 0) | s.force) & ~s.fired_here
            cascade = jnp.any(new)
            fired = _fire(mech, gate, new, k, s.h, s.y, dt, slack, s)
            found, h_root, y_root, e_root, y_end = locate(sc, mech, method, options, dt, k, s.h, s.y, s.held,
                                                  s.last_event, s.offset, s.values, tol_h)
            over = ~cascade & found & (s.located >= cap)
            to_root = ~cascade & found & ~over
            to_end = ~cascade & ~to_root
            h_step = jnp.where(to_root, s.h + h_root, jnp.asarray(dt, dtype))
            moved = s._replace(h=jnp.where(to_end | to_root, h_step, s.h),
                               y=_where(to_root, y_root, _where(to_end, y_end, s.y)),
                               fired_here=jnp.zeros_like(s.fired_here),
                               located=s.located + to_root.astype(jnp.int32), done=to_end,
                               overflow=s.overflow | over)
            nxt = _where(cascade, fired._replace(force=jnp.zeros((), bool)), moved)
            since = _since(k, nxt.h, nxt.last_event, nxt.offset, dt)
            values = trigger_values(sc, mech, dt, k * dt + nxt.h, since, nxt.y, nxt.held, located=True)
            # At a located root, the values the root finder saw (see `locate`).
            values = jnp.where(~cascade & to_root, e_root, values)
            nxt = nxt._replace(values=values, iteration=s.iteration + 1)
            return _where(work(s), nxt, s)

        state = lax.while_loop(work, body, start)
        # A bound reached without finishing (not expected) ends on the grid rule.
        y_end = integrate(sc, mech, method, k * dt + state.h, state.y, dt - state.h, state.held, options,
                          dt=dt)
        unfinished = ~state.done & ~carry.diverged
        state = state._replace(y=_where(unfinished, y_end, state.y), overflow=state.overflow | unfinished)
        values = trigger_values(sc, mech, dt, (k + 1) * dt,
                                _since(k + 1, 0.0, state.last_event, state.offset, dt), state.y, state.held,
                                located=True)
        state = state._replace(values=jnp.where(unfinished, values, state.values))

    # The event offsets are kept relative to each agent's own last step.
    y_next, e_next, diverged, blew_up = freeze(state.y, y0, bound, carry.diverged)
    info = StepInfo(k=k, fire=state.events > 0, last_event=carry.last_event, ode=y_next, error=e_next,
                    diverged=diverged, blew_up=blew_up, overflow=state.overflow, events=state.events,
                    min_gap=state.min_gap, short_gaps=state.short_gaps)
    metric_states = tuple(m.update(s, info) for m, s in zip(metrics, carry.metrics))
    new = carry._replace(step=k + 1, ode=y_next, held=state.held, last_event=state.last_event,
                         event_offset=state.offset, diverged=diverged, ahead=state.values,
                         metrics=metric_states)
    return new, state.events
