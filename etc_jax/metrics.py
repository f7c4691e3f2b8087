"""The exact simulator's metrics, each a small object that owns its result fields.

A metric has three methods, all pure:

- `init(start) -> state`: its state at t = 0 (a pytree; `()` for none), from a
  `Start` (scenario, bound mechanism, initial state and error);
- `update(state, info) -> state`: after each grid step, from an
  `etc_jax.step.StepInfo` (who fired, the new state and its error, divergence);
- `finalize(state, end) -> dict`: its fields of `SimulationResult`, from an `End`.

Adding a metric is one object here (added to `exact_metrics`) and its field(s) in
`SimulationResult` (and, for the sweep tables, a column). Its state rides in the
scan carry, so memory stays O(B N) whatever the horizon.
"""

from __future__ import annotations

from typing import Any, NamedTuple

import jax.numpy as jnp
import numpy as np

from .step import End, Start, ode_error

__all__ = [
    "Start",
    "End",
    "Triggers",
    "InterEvent",
    "Settling",
    "MaxError",
    "FinalError",
    "Divergence",
    "ControlEnergy",
    "CouplingGain",
    "EventCap",
    "exact_metrics",
    "NO_GAP",
]

NO_GAP = np.iinfo(np.int32).max


class Triggers(NamedTuple):
    """`triggers`: (N,) broadcasts per agent, including the one at t = 0."""

    def init(self, start):
        return jnp.zeros(start.sc.x.shape, jnp.int32)

    def update(self, count, info):
        # Located events: several broadcasts of one agent in a step.
        return count + (info.fire if info.events is None else info.events)

    def finalize(self, count, end):
        return dict(triggers=count)


class InterEvent(NamedTuple):
    """`min_inter_event` (smallest gap between two broadcasts of one agent; inf if
    none) and `resolution_limited` ((N,) broadcasts one step after the previous).

    `located`: events located in continuous time (`etc_jax.events`); the gap is a
    true time, from the step's `StepInfo.min_gap`, and `resolution_limited`
    counts broadcasts less than dt after the agent's previous one
    (`StepInfo.short_gaps`: those the grid could not have resolved).
    """

    located: bool = False

    def init(self, start):
        if self.located:
            return (jnp.asarray(jnp.inf, start.sc.dtype), jnp.zeros(start.sc.x.shape, jnp.int32))
        return (jnp.asarray(NO_GAP, jnp.int32), jnp.zeros(start.sc.x.shape, jnp.int32))

    def update(self, state, info):
        min_gap, resolution_limited = state
        if self.located:
            return (jnp.minimum(min_gap, info.min_gap), resolution_limited + info.short_gaps)
        had_previous = info.last_event >= 0
        gap = info.k - info.last_event
        refire = info.fire & had_previous
        resolution_limited = resolution_limited + (refire & (gap == 1))
        min_gap = jnp.minimum(min_gap, jnp.min(jnp.where(refire, gap, NO_GAP)))
        return (min_gap, resolution_limited)

    def finalize(self, state, end):
        min_gap, resolution_limited = state
        if self.located:
            return dict(min_inter_event=min_gap, resolution_limited=resolution_limited)
        inf = jnp.asarray(jnp.inf, end.sc.dtype)
        return dict(min_inter_event=jnp.where(min_gap == NO_GAP, inf, min_gap * end.dt),
                    resolution_limited=resolution_limited)


class Settling(NamedTuple):
    """`settling_time` (first grid time after which e <= tol to T; NaN if not
    settled) and `settled` (e(T) <= tol and not diverged)."""

    tol: Any

    def init(self, start):
        # The last grid index with e > tol, -1 if none.
        return jnp.where(start.error > self.tol, 0, -1).astype(jnp.int32)

    def update(self, last_unsettled, info):
        return jnp.where(~info.diverged & (info.error > self.tol), info.k + 1, last_unsettled)

    def finalize(self, last_unsettled, end):
        settled = ~end.diverged & (last_unsettled < end.n_steps)
        nan = jnp.asarray(jnp.nan, end.sc.dtype)
        return dict(settling_time=jnp.where(settled, (last_unsettled + 1) * end.dt, nan), settled=settled)


class MaxError(NamedTuple):
    """`max_error`: max over the grid of e(t); inf when diverged."""

    def init(self, start):
        return start.error

    def update(self, max_error, info):
        return jnp.where(info.diverged, max_error, jnp.maximum(max_error, info.error))

    def finalize(self, max_error, end):
        return dict(max_error=jnp.where(end.diverged, jnp.asarray(jnp.inf, end.sc.dtype), max_error))


class FinalError(NamedTuple):
    """`final_error`: e(T); inf when diverged."""

    def init(self, start):
        return ()

    def update(self, state, info):
        return state

    def finalize(self, state, end):
        return dict(final_error=jnp.where(end.diverged, jnp.asarray(jnp.inf, end.sc.dtype), ode_error(end.ode)))


class Divergence(NamedTuple):
    """`diverged` and `diverged_time` (grid time of the step that diverged; NaN if none)."""

    def init(self, start):
        return jnp.asarray(-1, jnp.int32)

    def update(self, diverged_step, info):
        return jnp.where(info.blew_up, info.k, diverged_step)

    def finalize(self, diverged_step, end):
        nan = jnp.asarray(jnp.nan, end.sc.dtype)
        return dict(diverged=end.diverged, diverged_time=jnp.where(end.diverged, diverged_step * end.dt, nan))


class ControlEnergy(NamedTuple):
    """`control_energy`: the integral of sum_i u_i^2 dt (a continuous state of the step)."""

    def init(self, start):
        return ()

    def update(self, state, info):
        return state

    def finalize(self, state, end):
        return dict(control_energy=end.ode.energy)


class CouplingGain(NamedTuple):
    """`gain`: the constant coupling gain used (NaN when adaptive)."""

    def init(self, start):
        return ()

    def update(self, state, info):
        return state

    def finalize(self, state, end):
        return dict(gain=jnp.asarray(end.mech.coupling_gain(end.sc), end.sc.dtype))


class EventCap(NamedTuple):
    """`event_overflow` (int32: grid steps where the cap of located events per
    step was reached and the rest of the step fell back to the grid rule) and
    `zeno_suspected` (bool: that happened at least once, so events may accumulate
    and the counts no longer measure the continuous-time rule). On the grid there
    is no cap (`StepInfo.overflow` is None): 0 and False."""

    def init(self, start):
        return jnp.zeros((), jnp.int32)

    def update(self, overflow, info):
        if info.overflow is None:
            return overflow
        return overflow + info.overflow.astype(jnp.int32)

    def finalize(self, overflow, end):
        return dict(zeno_suspected=overflow > 0, event_overflow=overflow)


def exact_metrics(tol, located: bool = False) -> tuple:
    """The metrics of `SimulationResult`, with settling tolerance `tol`;
    `located`: for events located in continuous time (`etc_jax.events`)."""
    return (Triggers(), InterEvent(located), Settling(tol), MaxError(), FinalError(), Divergence(),
            ControlEnergy(), CouplingGain(), EventCap())
