"""Input checks shared by the Python API and the sweep configs.

`is_positive_int`: an integer >= 1 that is not a boolean. `whole_steps`: whether a
time is a whole number of grid steps dt, to the one tolerance `STEP_RTOL`.
`available_cores`: the CPU cores this process may run on.

A numeric parameter (a pytree leaf of a parameter dataclass) must be a number, an
array of numbers, or a traced value. A string such as ``rho="0.05"`` would
otherwise end in a TypeError from deep inside numpy, or, inside a list, be
converted to a float without a word; a boolean would silently count as 0 or 1.
Both are refused, before any compute: by `etc_jax.core._pytree.check_numeric` when a
mechanism or a dynamics model is constructed, and by the sweep config reader.
"""

from __future__ import annotations

import os

import numpy as np

__all__ = ["is_not_numeric", "is_positive_int", "whole_steps", "STEP_RTOL", "available_cores"]

# How close time / dt must be to an integer, relative to max(steps, 1), for a time
# (a period, a delay, a dwell time) to count as a whole number of steps: it accepts
# the rounding in user input such as period = 0.07, dt = 1e-3 (70.00000000000001
# steps). For a value stored in a lower precision the tolerance is 8 machine
# epsilons of its dtype instead, where that is larger (a float32 dwell time).
STEP_RTOL = 1e-9


def is_not_numeric(value) -> bool:
    """True for strings, booleans, and lists, tuples or arrays holding them.

    Anything else passes (None, numbers, numeric arrays, tracers, nested parameter
    objects such as a scenario's dynamics): this check only catches what is surely
    wrong, the value checks of each class do the rest.
    """
    if isinstance(value, (str, bytes, bool, np.bool_)):
        return True
    if isinstance(value, (list, tuple)):
        return any(is_not_numeric(item) for item in value)
    if isinstance(value, np.ndarray):
        if value.dtype.kind == "O":
            return any(is_not_numeric(item) for item in value.ravel().tolist())
        return value.dtype.kind in "USb"
    return False


def is_positive_int(value) -> bool:
    """An integer >= 1 (Python or numpy), not a boolean."""
    return (not isinstance(value, (bool, np.bool_)) and isinstance(value, (int, np.integer))
            and value >= 1)


def whole_steps(value, dt):
    """(steps, whole): round(value / dt) as a float64 array, and where value is that
    many steps of dt, to a relative STEP_RTOL of max(steps, 1) (or 8 epsilons of the
    value's dtype where larger). The caller says which step counts it accepts (a
    period >= 1, a delay >= 0)."""
    dtype = np.asarray(value).dtype
    rtol = STEP_RTOL
    if np.issubdtype(dtype, np.floating):
        rtol = max(rtol, 8 * float(np.finfo(dtype).eps))
    ratio = np.asarray(value, np.float64) / dt
    steps = np.round(ratio)
    return steps, np.abs(ratio - steps) <= rtol * np.maximum(steps, 1)


def available_cores() -> int:
    """The CPU cores this process may run on (its affinity where the OS says it)."""
    try:
        return len(os.sched_getaffinity(0))
    except AttributeError:  # not on every OS
        return os.cpu_count() or 1
