"""When triggers are checked: `Grid()` (at grid times t_k = k dt) or `Located(...)`
(each trigger's instant found in continuous time, `etc_jax.simulation.events`).

    ej.simulate(sc, rule, T, dt, events=ej.Located(max_per_step=16))
    ej.simulate(sc, rule, T, dt, events="grid")       # the same as ej.Grid()

`event_mode` turns what `simulate(events=...)` accepts (one of these objects, or
the names "grid" and "located") into one of them, with a one-line ValueError for
anything else.
"""

from __future__ import annotations

import dataclasses

from ..core.checks import is_positive_int

__all__ = ["Grid", "Located", "EVENTS", "MAX_EVENTS_PER_STEP", "event_mode"]

# The names `simulate(events=...)` and sweep configs accept.
EVENTS = ("grid", "located")
# Located events: at most this many events per grid step and scenario; at the cap
# the rest of the step falls back to the grid rule and the run is flagged
# (`zeno_suspected`, `event_overflow`), so that accumulating events cannot hang
# or slow the batch without bound.
MAX_EVENTS_PER_STEP = 32


@dataclasses.dataclass(frozen=True)
class Grid:
    """Triggers checked at grid times t_k = k dt only (periodic event-triggered
    control with period dt)."""

    name = "grid"


@dataclasses.dataclass(frozen=True)
class Located:
    """Triggers located in continuous time, at most `max_per_step` events per grid
    step and scenario (an integer >= 1)."""

    max_per_step: int = MAX_EVENTS_PER_STEP
    name = "located"

    def __post_init__(self):
        if not is_positive_int(self.max_per_step):
            raise ValueError(f"Located.max_per_step must be a positive int, got {self.max_per_step!r}")
        object.__setattr__(self, "max_per_step", int(self.max_per_step))


def event_mode(events, max_events_per_step=None) -> Grid | Located:
    """`Grid()` or `Located(...)` for what `simulate(events=...)` was given.

    `max_events_per_step` is the older spelling of `Located(max_per_step=...)`, kept
    for the names "grid" and "located" (with "grid" it is checked and unused)."""
    if max_events_per_step is not None and not is_positive_int(max_events_per_step):
        raise ValueError(f"max_events_per_step must be a positive int, got {max_events_per_step!r}")
    if isinstance(events, (Grid, Located)):
        if max_events_per_step is not None:
            raise ValueError("max_events_per_step is for events='located'; with a Located object give "
                             "Located(max_per_step=...)")
        return events
    if not isinstance(events, str) or events not in EVENTS:
        raise ValueError(f"events={events!r} is not an option; choose one of {EVENTS}, ej.Grid() or "
                         "ej.Located(max_per_step=...)")
    if events == "grid":
        return Grid()
    return Located(MAX_EVENTS_PER_STEP if max_events_per_step is None else max_events_per_step)
