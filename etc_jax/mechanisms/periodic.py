"""Periodic (time-triggered) sampling: the classic alternative to event triggering.

Every agent broadcasts position and velocity at t = 0, period, 2 period, ... (all
agents in step), and the controller is the baseline controller of `_baseline.py`.
Below a horizon T that is ceil(T / period) broadcasts per agent. period must be
a multiple of the simulator's step dt (`check_step`).

The trigger compares the time since the agent's last broadcast with the period
less a tolerance, so that rounding in `since` (a multiple of dt in floating point)
can neither skip nor double an event. The interface does not hand dt to the
trigger function, so the tolerance is a fraction of the period,
PERIOD_TOLERANCE * period; `check_step` rejects periods of more than
MAX_PERIOD_STEPS steps, for which that fraction would exceed half a step.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from .._pytree import concrete, pytree_dataclass
from . import _baseline

# Periods of up to this many steps are exact: the tolerance below is then at most
# half a step, and at least 5e-6 of the period, far above float32 rounding of
# `since` (a few 1e-8 relative).
MAX_PERIOD_STEPS = 100_000
PERIOD_TOLERANCE = 0.5 / MAX_PERIOD_STEPS
# How close period / dt must be to an integer (relative), to accept rounding in
# user input such as period = 0.07, dt = 1e-3.
MULTIPLE_RTOL = 1e-9


@pytree_dataclass
class Periodic(_baseline.BaselineControlled):
    """Baseline controller, broadcasts every `period` seconds."""

    kind = "periodic"

    period: Any = 0.01
    gain: Any = None  # None: margin * 2 rho_f / lambda_min(H + H^T)
    margin: Any = _baseline.GAIN_MARGIN

    def check(self):
        self._require("period", lambda p: p > 0, "positive")
        super().check()

    def check_step(self, dt):
        period = concrete(self.period)
        if period is None:
            return
        period = np.asarray(period, dtype=np.float64)
        steps = np.round(period / dt)
        multiple = (steps >= 1) & (np.abs(period / dt - steps) <= MULTIPLE_RTOL * np.maximum(steps, 1))
        if not np.all(multiple):
            bad = period[~multiple] if period.ndim else period
            raise ValueError(
                f"{type(self).__name__}.period must be a multiple of the step dt = {dt}, got {bad}"
            )
        if np.any(steps > MAX_PERIOD_STEPS):
            raise ValueError(
                f"{type(self).__name__}.period must be at most {MAX_PERIOD_STEPS} steps of "
                f"dt = {dt}, got {np.max(period)}"
            )

    def trigger_function(self, sc, s, since):
        return since - (1.0 - PERIOD_TOLERANCE) * self.period

