"""The time grid t_k = k dt of a run: how many steps cover [0, T].

Kept apart from the simulator (no JAX), so that what only needs the number of
steps (a config's checks, a report's end time) does not import it.
"""

from __future__ import annotations

import math

import numpy as np

__all__ = ["MAX_STEPS", "grid_steps"]

# The step counters are int32.
MAX_STEPS = 2**31 - 1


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
    steps = max(1, int(round(T / dt)))
    if steps > MAX_STEPS:
        raise ValueError(f"T / dt = {T} / {dt} is {steps} steps, more than the {MAX_STEPS} a run can take")
    return steps
