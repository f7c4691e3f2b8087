"""Periodic (time-triggered) sampling: the classic alternative to event triggering.

Every agent broadcasts position and velocity at t = 0, period, 2 period, ... (all
agents in step), and the controller is the baseline controller of `_baseline.py`.
Below a horizon T that is ceil(T / period) broadcasts per agent. On the grid,
period must be a multiple of the simulator's step dt (`check_step`); with
located events (`simulate(events="located")`) it is any positive time, and the
broadcasts are at exact multiples of it.

The trigger compares the time since the agent's last broadcast with the period
less half a grid step (`s.dt`): `since` is a multiple of dt up to floating-point
rounding, far below dt / 2, so rounding can neither skip nor double an event, at
any number of steps per period.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from ..core._pytree import concrete
from ..core.checks import whole_steps
from . import _baseline
from .base import Tradeoff

def check_multiple_of_step(mechanism, name, dt):
    """A ValueError unless the time `mechanism.<name>` (every value of a batch) is
    a whole number (>= 1) of steps dt (`etc_jax.core.checks.whole_steps`)."""
    value = concrete(getattr(mechanism, name))
    if value is None:
        return
    steps, whole = whole_steps(value, dt)
    value = np.asarray(value, dtype=np.float64)
    multiple = (steps >= 1) & whole
    if not np.all(multiple):
        bad = value[~multiple] if value.ndim else value
        raise ValueError(
            f"{type(mechanism).__name__}.{name} must be a multiple of the step dt = {dt}, got {bad}"
        )


class Periodic(_baseline.BaselineControlled):
    """Baseline controller, broadcasts every `period` seconds."""

    kind = "periodic"
    # On the grid a period is a multiple of dt (`check_step`): a tuner rounds to one.
    tradeoff = Tradeoff("period", 1e-3, 5e-2)

    period: Any = 0.01

    def check(self):
        self._require("period", lambda p: p > 0, "positive")
        super().check()

    def check_step(self, dt):
        check_multiple_of_step(self, "period", dt)

    def min_inter_event_bound(self):
        return self.period

    def trigger_function(self, sc, s, since):
        # Fires at since = period (a whole number of steps, checked by `check_step`).
        return since - (self.period - 0.5 * s.dt)

    def located_trigger_function(self, sc, s, since):
        # Located events: `since` is a true time, the root is since = period
        # exactly (linear in time, so the root finder lands on it at once).
        return since - self.period

