"""Event-triggering mechanisms: one module per rule, one interface (see `base`).

`registry()` maps each `kind` name (as used in sweep configs) to its class; it
imports every module of this folder, so a new rule needs only its own file. A
rule outside the package is named by import path, "my_module:MyRule" (`get`).

Everything a rule of one's own needs is exported here: the base classes
(`Mechanism`, `BaselineControlled`, `AbsoluteFloor`, `AdaptiveProtocol`, `Dwell`),
the `Tradeoff` declaration, the `Snapshot` a trigger sees, the held-value and state tuples, the error helpers
(`relative_error`, `sampled_errors`, `measurement_error`, `relative_slack`), the baseline controller
(`baseline_control`, `spectral_gain`) and `static_field` for a fixed option.
"""

from .. import plugins
from .._pytree import static_field
from ._absolute_floor import AbsoluteFloor
from ._baseline import (
    GAIN_MARGIN,
    BaselineControlled,
    PositionVelocity,
    measurement_error,
    relative_slack,
    sampled_errors,
    spectral_gain,
)
from ._baseline import control as baseline_control
from .adaptive import AdaptiveETM, AdaptiveProtocol, AdaptiveState, HeldPosition, position_error
from .adaptive_local import AdaptiveLocalETM
from ._dwell import Dwell
from .base import Mechanism, Snapshot, Tradeoff, missing_members, registry, relative_error
from .constant_threshold import ConstantThresholdETM
from .continuous import Continuous
from .dynamic import DynamicETM
from .dynamic_regularised import DynamicRegularisedETM
from .exponential import ExponentialETM
from .open_loop import OpenLoop
from .periodic import Periodic
from .petc import PETC
from .time_regularised import TimeRegularisedETM


def get(kind: str) -> type:
    """The mechanism class registered under `kind`, or named by "module:Class"."""
    if plugins.is_import_path(kind):
        cls = plugins.load(kind)
        if not (isinstance(cls, type) and issubclass(cls, Mechanism)):
            raise ValueError(f"{kind!r} is not a Mechanism subclass (got {cls!r})")
        return cls
    known = registry()
    if kind not in known:
        raise ValueError(f"unknown mechanism kind {kind!r}; known kinds: {', '.join(sorted(known))} "
                         "(or name a class by import path, 'my_module:MyRule')")
    return known[kind]


__all__ = [
    "AbsoluteFloor",
    "AdaptiveETM",
    "AdaptiveLocalETM",
    "AdaptiveProtocol",
    "AdaptiveState",
    "BaselineControlled",
    "ConstantThresholdETM",
    "Continuous",
    "DynamicETM",
    "DynamicRegularisedETM",
    "Dwell",
    "ExponentialETM",
    "GAIN_MARGIN",
    "HeldPosition",
    "Mechanism",
    "OpenLoop",
    "PETC",
    "Periodic",
    "PositionVelocity",
    "Snapshot",
    "TimeRegularisedETM",
    "Tradeoff",
    "baseline_control",
    "get",
    "measurement_error",
    "missing_members",
    "position_error",
    "registry",
    "relative_error",
    "relative_slack",
    "sampled_errors",
    "spectral_gain",
    "static_field",
]
