"""Event-triggering mechanisms: one module per rule, one interface (see `base`).

`MECHANISMS` is the registry of the built-in rules, each under its `kind` (the
name sweep configs write), listed explicitly below: a new built-in rule is its own
file plus one line here. A rule outside the package is named by import path,
"my_module:MyRule" (`get`); a class with a `kind` that is not registered is not a
config name.

Everything a rule of one's own needs is exported here: the base classes
(`Mechanism`, `BaselineControlled`, `AbsoluteFloor`, `AdaptiveProtocol`, `Dwell`),
the `Tradeoff` declaration, the `Snapshot` a trigger sees, the held-value and state tuples, the error helpers
(`relative_error`, `sampled_errors`, `measurement_error`, `relative_slack`), the baseline controller
(`baseline_control`, `spectral_gain`) and `static_field` for a fixed option.

Layer rule: may import only core, execution, problem and theory, never the simulator.
"""

from ..core._pytree import static_field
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
from .base import Mechanism, Snapshot, Tradeoff, missing_members, relative_error
from .constant_threshold import ConstantThresholdETM
from .continuous import Continuous
from .dynamic import DynamicETM
from .dynamic_regularised import DynamicRegularisedETM
from .exponential import ExponentialETM
from .open_loop import OpenLoop
from .periodic import Periodic
from .petc import PETC
from .time_regularised import TimeRegularisedETM
from ..core.registry import Registry, subclass_of

_BUILT_IN = (AdaptiveETM, AdaptiveLocalETM, ConstantThresholdETM, Continuous, DynamicETM,
             DynamicRegularisedETM, ExponentialETM, OpenLoop, Periodic, PETC, TimeRegularisedETM)

MECHANISMS: Registry[type] = Registry(
    "mechanism kind", "kinds", subclass_of(Mechanism), "a Mechanism subclass", "my_module:MyRule"
).register_all({cls.kind: cls for cls in _BUILT_IN})
"""The built-in rules by `kind` (a `Registry`); `get` also resolves "module:Class"."""


def get(kind: str) -> type:
    """The mechanism class registered under `kind`, or named by "module:Class"."""
    return MECHANISMS.get(kind)


def registry() -> dict[str, type]:
    """kind name -> class, for the built-in rules."""
    return MECHANISMS.as_dict()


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
    "MECHANISMS",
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
