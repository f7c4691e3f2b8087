"""The exact simulator's metrics, each a small object that owns its result fields.

A metric has three methods, all pure:

- `init(start) -> state`: its state at t = 0 (a pytree; `()` for none), from a
  `Start` (scenario, bound mechanism, initial state and error);
- `update(state, info) -> state`: after each grid step, from an
  `etc_jax.simulation.step.StepInfo` (who fired, the new state and its error, divergence);
- `finalize(state, end) -> dict`: its fields of `SimulationResult`, from an `End`.

Adding a metric is one object here (added to `exact_metrics`) and its field(s) in
`SimulationResult` (and, for the sweep tables, a column). Its state rides in the
scan carry, so memory stays O(B N) whatever the horizon.
"""

from __future__ import annotations

from typing import Any, NamedTuple

import jax.numpy as jnp
import numpy as np

from . import methods
from .step import End, Start, ode_error, step_check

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
    "Integration",
    "CAUSES",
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

    `located`: events located in continuous time (`etc_jax.simulation.events`); the gap is a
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
    `zeno_suspected` (bool: that happened at least once in a step that did not
    diverge, so events may accumulate and the counts no longer measure the
    continuous-time rule). A state that blows up inside a step crosses a trigger
    again and again: that step's overflow counts in `event_overflow` (the raw
    count) but not for `zeno_suspected`, and the simulator also clears the flag of
    a run whose divergence was the step's (`Integration`, `diverged_cause`
    "step"; docs/integration.md, "Zeno flags"). On the grid there is no cap
    (`StepInfo.overflow` is None): 0 and False."""

    def init(self, start):
        return (jnp.zeros((), jnp.int32), jnp.zeros((), jnp.int32))

    def update(self, state, info):
        overflow, zeno = state
        if info.overflow is None:
            return state
        return (overflow + info.overflow.astype(jnp.int32), zeno + (info.overflow & ~info.blew_up).astype(jnp.int32))

    def finalize(self, state, end):
        overflow, zeno = state
        return dict(zeno_suspected=zeno > 0, event_overflow=overflow)


# `diverged_cause`: the codes inside a program and their names in results.
CAUSES = ("", "step", "state")
NO_CAUSE, CAUSE_STEP, CAUSE_STATE = 0, 1, 2


class Integration(NamedTuple):
    """`unresolved_steps` (int32: grid steps where an error-controlled method
    forced a sub-step that failed its tolerance; 0 with a fixed step) and
    `diverged_cause` (int32 code of `CAUSES`, named on the host: "" where the run
    did not diverge, "step" where the integrator's step was too large for the
    dynamics it met, "state" where the solution itself grew past the bound with
    the step resolved). docs/integration.md, "Divergence causes".

    The step that diverged is judged once, at the end of the run: with an
    error-controlled method, by whether that grid step had a sub-step forced
    unresolved (its estimate failed or the bound of sub-steps was reached); with
    a fixed step (RK4, Euler), by `etc_jax.simulation.step.step_check` from the state the
    freeze kept (the step's start) and the held values of that step.
    """

    method: Any  # an `etc_jax.simulation.methods` object
    located: bool = False  # events located in continuous time (`etc_jax.simulation.events`)

    def init(self, start):
        return (jnp.zeros((), jnp.int32), jnp.asarray(-1, jnp.int32), jnp.zeros((), bool))

    def update(self, state, info):
        count, blown_step, blown_unresolved = state
        unresolved = jnp.zeros((), bool) if info.unresolved is None else info.unresolved
        return (count + unresolved.astype(jnp.int32), jnp.where(info.blew_up, info.k, blown_step),
                jnp.where(info.blew_up, unresolved, blown_unresolved))

    def finalize(self, state, end):
        count, blown_step, blown_unresolved = state
        if self.method.adaptive:
            step_cause = blown_unresolved
        else:
            sc = end.sc.at_step(jnp.maximum(blown_step, 0), end.dt)
            # Located continuous communication integrates with the held values following the state.
            follow = self.located and end.mech.continuous_hold
            step_cause = ~step_check(sc, end.mech, self.method, blown_step * end.dt, end.ode, end.dt, end.held,
                                     follow)
        cause = jnp.where(end.diverged, jnp.where(step_cause, CAUSE_STEP, CAUSE_STATE), NO_CAUSE)
        return dict(unresolved_steps=count, diverged_cause=cause.astype(jnp.int32))


def exact_metrics(tol, located: bool = False, method="rk4") -> tuple:
    """The metrics of `SimulationResult`, with settling tolerance `tol`;
    `located`: for events located in continuous time (`etc_jax.simulation.events`);
    `method`: the integration method (`etc_jax.simulation.methods`, or its name)."""
    return (Triggers(), InterEvent(located), Settling(tol), MaxError(), FinalError(), Divergence(),
            ControlEnergy(), CouplingGain(), EventCap(), Integration(methods.get(method), located))
