"""Type checks of numeric parameters, shared by the Python API and the sweep configs.

A numeric parameter (a pytree leaf of a parameter dataclass) must be a number, an
array of numbers, or a traced value. A string such as ``rho="0.05"`` would
otherwise end in a TypeError from deep inside numpy, or, inside a list, be
converted to a float without a word; a boolean would silently count as 0 or 1.
Both are refused, before any compute: by `etc_jax._pytree.check_numeric` when a
mechanism or a dynamics model is constructed, and by the sweep config reader.
"""

from __future__ import annotations

import numpy as np

__all__ = ["is_not_numeric"]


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
