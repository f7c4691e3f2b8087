"""Event-triggering mechanisms: one module per rule, one interface (see `base`).

`registry()` maps each `kind` name (as used in sweep configs) to its class; it
imports every module of this folder, so a new rule needs only its own file.
"""

from .adaptive import AdaptiveETM
from .adaptive_local import AdaptiveLocalETM
from .base import Mechanism, Snapshot, registry, relative_error
from .constant_threshold import ConstantThresholdETM
from .continuous import Continuous
from .dynamic import DynamicETM
from .exponential import ExponentialETM
from .open_loop import OpenLoop
from .periodic import Periodic


def get(kind: str) -> type:
    """The mechanism class registered under `kind`."""
    known = registry()
    if kind not in known:
        raise ValueError(f"unknown mechanism kind {kind!r}; known kinds: {', '.join(sorted(known))}")
    return known[kind]


__all__ = [
    "AdaptiveETM",
    "AdaptiveLocalETM",
    "ConstantThresholdETM",
    "Continuous",
    "DynamicETM",
    "ExponentialETM",
    "OpenLoop",
    "Periodic",
    "Mechanism",
    "Snapshot",
    "get",
    "registry",
    "relative_error",
]
