"""The one interface every event-triggering mechanism implements.

A mechanism is a subclass of `Mechanism`; the base class makes every subclass a
frozen dataclass and a JAX pytree (no decorator needed): its numeric fields are
parameters (pytree leaves: scalars, per-agent vectors for the fields named in
`param_ndim`, or either with one leading value per scenario), its
`static_field(...)` fields (strings, flags) are static options. Fields are
keyword-only, so a subclass may add fields after inherited ones with defaults.
The simulator calls only these methods:

    bind(sc)                        -> mech    constants computed once per scenario
                                               (e.g. a spectral default gain)
    init(sc)                        -> state   the mechanism's own continuous state,
                                               a pytree of (N,) arrays (may be ())
    broadcast(x, v)                 -> held    what an agent sends when it fires,
                                               a pytree of (N,) arrays
    trigger_function(sc, s, since)  -> (N,)    agent i fires where this is >= 0
    located_trigger_function(...)   -> (N,)    the same, for located events
                                               (default: trigger_function)
    derivatives(sc, s)              -> (u, dstate)
                                               control input (N,) and d(state)/dt
    coupling_gain(sc)               -> ()      the constant gain used (NaN if adaptive)
    final_metrics(sc, state)        -> dict    extra per-agent metrics at t = T
    min_inter_event_bound()         -> time    the rule's guaranteed smallest time between
                                               two broadcasts of one agent, or None

and, on the host before anything is traced, `check_step(dt)` and `check_scenario(sc)`
(a ValueError where the rule cannot run on that grid or that scenario).

`s` is a `Snapshot` of time, states and held values; `since` is the time since
each agent's last broadcast. Every method is pure and must be branch-free in
traced values (use `jnp.where`), since it runs inside one `lax.scan` under `vmap`.

A subclass that sets a class attribute `kind` is a rule: `kind` is its name in
tables and, for the built-in rules, the name sweep configs write (the package
registers those explicitly, `etc_jax.mechanisms.MECHANISMS`; any other class is
named by import path, "my_module:MyRule"), and it must implement `broadcast`, `trigger_function` and
`derivatives` (inheriting them counts), else a TypeError at class definition names
what is missing. A subclass without `kind` is a base for other rules (like
`BaselineControlled`); constructing one that still lacks a member is the same
TypeError.

A rule may declare its trade-off parameter, the one number that trades
communication for performance, as the class attribute `tradeoff` (a `Tradeoff`:
the field's name and the range a tuner searches); it is checked when the class is
defined. A rule without one (`tradeoff = None`, the default) is scored at its
given parameters only.
"""

from __future__ import annotations

import abc
import dataclasses
from typing import Any, ClassVar, NamedTuple

import jax.numpy as jnp
import numpy as np

from ..core._pytree import array_module, check_numeric, concrete, pytree_dataclass

__all__ = ["Mechanism", "Snapshot", "Tradeoff", "TRADEOFF_SCALES", "relative_error", "received",
           "missing_members"]

# Class-level settings of a rule, never dataclass fields (even when annotated).
_CLASS_SETTINGS = ("kind", "param_ndim", "initial_broadcast", "continuous_hold", "tradeoff")

TRADEOFF_SCALES = ("log", "linear")


class Tradeoff(NamedTuple):
    """A rule's trade-off parameter and the range a tuner searches over it.

    `name`: a numeric parameter of the rule, one number per scenario (not a
    per-agent field of `param_ndim`, not a `static_field`); `low` < `high`: finite
    ends of the range; `scale`: "log" (then `low` > 0) or "linear", how a tuner
    spaces its values. The range is where tuning makes sense, not every value
    the rule accepts (its `check`): the constant-threshold rule takes rho = 0
    (a broadcast at every step), but its range on a log scale starts above 0.
    Convention of the built-in rules: a larger value communicates less.
    """

    name: str
    low: float
    high: float
    scale: str = "log"



class Snapshot(NamedTuple):
    """What a mechanism may look at, at time t (or inside an RK stage)."""

    t: Any
    x: Any  # (N,) follower positions
    v: Any  # (N,) follower velocities
    leader_x: Any  # () leader position
    leader_v: Any  # () leader velocity
    held: Any  # last broadcast values, as returned by `broadcast`
    state: Any  # the mechanism's own state
    dt: Any = None  # the grid step of the simulation (the largest integration step)
    # What each agent holds of its neighbours' broadcasts, as they arrived through
    # an imperfect channel (a pytree like `held`); None on the ideal channel, where
    # it is `held` itself. Read it with `received(s, name)`.
    received: Any = None


def received(s, name):
    """Field `name` of what each agent holds of its neighbours' broadcasts, for
    `relative_error` and `Scenario.apply_laplacian(own, received)`; None on the ideal
    channel (the same as the agent's own held value)."""
    return None if s.received is None else getattr(s.received, name)


def relative_error(sc, held_value, leader_value, received_value=None):
    """sum_j L_ij hat_j + k_i (hat_i - leader): agent i's sampled relative error.

    `held_value` is what each agent holds of its own broadcast, `received_value`
    what it holds of its neighbours' (None: the same, the ideal channel); the
    leader's value reaches pinned agents exactly.
    """
    return sc.apply_laplacian(held_value, received_value) + sc.pinning * (held_value - leader_value)


class Mechanism:
    """Base class: defaults for the optional members, checks, registration."""

    kind: ClassVar[str]
    # Parameters that are not scalars per scenario, with their number of axes; the
    # first axis is the agent axis (e.g. {"xi": 1} for one value per agent).
    param_ndim: ClassVar[dict] = {}
    # Whether every agent broadcasts at t = 0 (docs/model.md); the open loop does not.
    initial_broadcast: ClassVar[bool] = True
    # Whether the rule is continuous communication: with events located in
    # continuous time (`simulate(events="located")`) its held values are the
    # current ones at every instant (the plain closed-loop ODE) instead of values
    # held between located events. On the grid it changes nothing.
    continuous_hold: ClassVar[bool] = False
    # The rule's trade-off parameter and its tuning range (`Tradeoff`), or None: a
    # rule without one is scored at its given parameters only.
    tradeoff: ClassVar[Tradeoff | None] = None

    def __init_subclass__(cls, **kwargs):
        super().__init_subclass__(**kwargs)
        annotations = cls.__dict__.get("__annotations__", {})
        for name in _CLASS_SETTINGS:
            annotations.pop(name, None)
        pytree_dataclass(cls, kw_only=True)
        check_tradeoff(cls)
        kind = cls.__dict__.get("kind")
        if kind is None:
            return
        if not isinstance(kind, str) or not kind:
            raise TypeError(f"{cls.__name__}.kind must be a non-empty string, got {kind!r}")
        missing = missing_members(cls)
        if missing:
            raise TypeError(
                f"mechanism {cls.__name__} (kind {kind!r}) must implement {', '.join(missing)}"
            )

    def __post_init__(self):
        missing = missing_members(type(self))
        if missing:
            raise TypeError(f"mechanism {type(self).__name__} must implement {', '.join(missing)}")
        check_numeric(self)
        self.check()

    # -- the interface; subclasses override -------------------------------------------
    def bind(self, sc) -> "Mechanism":
        """Precompute scenario-dependent constants once, before the scan (traced)."""
        return self

    def init(self, sc):
        return ()

    @abc.abstractmethod
    def broadcast(self, x, v):  # pragma: no cover - interface
        """What an agent sends when it fires (a pytree of (N,) arrays)."""

    @abc.abstractmethod
    def trigger_function(self, sc, s: Snapshot, since):  # pragma: no cover - interface
        """(N,): agent i fires where this is >= 0."""

    @abc.abstractmethod
    def derivatives(self, sc, s: Snapshot):  # pragma: no cover - interface
        """(u, dstate): the control input (N,) and the rate of the mechanism's state."""

    def located_trigger_function(self, sc, s: Snapshot, since):
        """(N,): the trigger checked in continuous time (`simulate(events="located")`),
        where `since` is a true time, not a multiple of dt. Default:
        `trigger_function`; a rule whose grid trigger guards against the grid's
        rounding (e.g. `Periodic`) overrides it. It must be differentiable by
        `jax.jvp` in the state and time (plain jax.numpy code is): the located
        search polishes each root by one Newton step along time."""
        return self.trigger_function(sc, s, since)

    def coupling_gain(self, sc):
        return jnp.asarray(jnp.nan, sc.dtype)

    def final_metrics(self, sc, state) -> dict:
        return {}

    def min_inter_event_bound(self):
        """The smallest time between two broadcasts of one agent that the rule
        guarantees by construction, whatever the trajectory (seconds: a parameter,
        with its batch axis if it has one), or None where it guarantees none
        (a relative rule can be Zeno in continuous time). On the grid every gap is
        also a multiple of dt."""
        return None

    # -- checks, before anything is compiled --------------------------------------------
    def check(self):
        """Raise ValueError for impossible parameter values (concrete values only)."""

    def check_step(self, dt: float):
        """Raise ValueError if the rule cannot run on a grid of step dt (e.g. a period
        that is not a multiple of dt); called by `simulate` before compiling."""

    def check_scenario(self, sc):
        """Raise ValueError if the rule cannot run on scenario (or batch) `sc`, e.g. a
        default it would compute from the scenario is not defined there (the baseline
        controller's spectral gain); called by `simulate` on the concrete scenario
        before compiling."""

    def for_agents(self, n_agents: int) -> "Mechanism":
        """This mechanism with any agent-count-dependent default filled in."""
        return self

    def _require(self, name, predicate, description):
        value = concrete(getattr(self, name))
        if value is None:
            return
        if not np.all(np.isfinite(value)):
            raise ValueError(f"{type(self).__name__}.{name} has non-finite values")
        if not np.all(predicate(value)):
            raise ValueError(f"{type(self).__name__}.{name} must be {description}, got {value}")

    def _require_choice(self, name, choices):
        value = getattr(self, name)
        if value not in choices:
            raise ValueError(
                f"{type(self).__name__}.{name} = {value!r} is not an option; "
                f"choose one of {', '.join(map(repr, choices))}"
            )

    # -- batching ------------------------------------------------------------------------
    def batch_size(self) -> int | None:
        """Leading scenario axis of the parameters, or None when they are shared."""
        sizes = {}
        for name, base in self._param_ndims():
            value = getattr(self, name)
            ndim = np.ndim(value)
            if ndim == base + 1:
                sizes[name] = np.shape(value)[0]
            elif ndim != base:
                shape = f"{base}-dimensional (agents first), or that with a leading batch axis"
                raise ValueError(
                    f"{type(self).__name__}.{name} must be {shape}, got shape {np.shape(value)}"
                )
        if len(set(sizes.values())) > 1:
            detail = ", ".join(f"{k} has {b}" for k, b in sizes.items())
            raise ValueError(f"{type(self).__name__}: parameter batch sizes differ: {detail}")
        return next(iter(sizes.values())) if sizes else None

    def prepared(self, n_agents: int, dtype, batch: int | None) -> "Mechanism":
        """Parameters cast to `dtype`, checked against N, broadcast to the batch."""
        mech = self.for_agents(n_agents)
        changes = {}
        for name, base in mech._param_ndims():
            value = getattr(mech, name)
            # numpy where the value is concrete: jax.numpy would compile a cast and a
            # broadcast per parameter shape (`etc_jax.core._pytree.on_host`).
            xp = array_module(value)
            value = xp.asarray(value, dtype)
            shape = jnp.shape(value)[jnp.ndim(value) - base:]
            if base and shape[0] != n_agents:
                raise ValueError(
                    f"{type(mech).__name__}.{name} has {shape[0]} values "
                    f"but the scenario has {n_agents} agents"
                )
            if batch is not None:
                if jnp.ndim(value) == base + 1 and jnp.shape(value)[0] != batch:
                    raise ValueError(
                        f"{type(mech).__name__}.{name} has {jnp.shape(value)[0]} values "
                        f"but the batch has {batch} scenarios"
                    )
                value = xp.broadcast_to(value, (batch,) + shape)
            changes[name] = value
        return dataclasses.replace(mech, **changes)

    def _param_ndims(self):
        """(name, ndim per scenario) of every numeric parameter that is set."""
        return [
            (f.name, self.param_ndim.get(f.name, 0))
            for f in _own_fields_first(type(self))
            if not f.metadata.get("static", False) and getattr(self, f.name) is not None
        ]


def check_tradeoff(cls):
    """A TypeError naming the problem if `cls.tradeoff` (its own or inherited) is
    not None nor a valid `Tradeoff` of one of its scalar numeric parameters."""
    tradeoff = getattr(cls, "tradeoff", None)
    if tradeoff is None:
        return
    where = f"{cls.__name__}.tradeoff"
    if not isinstance(tradeoff, Tradeoff) or not isinstance(tradeoff.name, str):
        raise TypeError(f"{where} must be None or a Tradeoff(name, low, high, scale), got {tradeoff!r}")
    fields = {f.name: f for f in dataclasses.fields(cls)}
    field = fields.get(tradeoff.name)
    if field is None or field.metadata.get("static", False):
        numeric = ", ".join(n for n, f in fields.items() if not f.metadata.get("static", False)) or "none"
        raise TypeError(f"{where} names {tradeoff.name!r}, which is not a numeric parameter of {cls.__name__} "
                        f"(its numeric parameters: {numeric})")
    if cls.param_ndim.get(tradeoff.name, 0):
        raise TypeError(f"{where} names {tradeoff.name!r}, a per-agent parameter; a trade-off parameter is "
                        "one number per scenario")
    for end in ("low", "high"):
        value = getattr(tradeoff, end)
        if isinstance(value, bool) or not isinstance(value, (int, float, np.integer, np.floating)) \
                or not np.isfinite(value):
            raise TypeError(f"{where}.{end} must be a finite number, got {value!r}")
    if tradeoff.scale not in TRADEOFF_SCALES:
        raise TypeError(f"{where}.scale = {tradeoff.scale!r} is not an option; choose one of "
                        f"{', '.join(map(repr, TRADEOFF_SCALES))}")
    if not tradeoff.low < tradeoff.high:
        raise TypeError(f"{where}: low must be below high, got {tradeoff.low} and {tradeoff.high}")
    if tradeoff.scale == "log" and not tradeoff.low > 0:
        raise TypeError(f"{where}: a log scale needs low > 0, got {tradeoff.low} (use scale='linear' for a "
                        "range from 0)")


def _own_fields_first(cls):
    """The dataclass fields of `cls`, the class's own first, then its bases' (in MRO
    order), so that messages name a rule's own parameters before inherited ones."""
    mro = cls.__mro__

    def depth(field):
        return next(i for i, c in enumerate(mro) if field.name in c.__dict__.get("__annotations__", {}))

    return sorted(dataclasses.fields(cls), key=depth)


def missing_members(cls) -> tuple[str, ...]:
    """The members marked `abc.abstractmethod` that `cls` does not implement."""
    fields = getattr(cls, "__dataclass_fields__", {})
    return tuple(sorted(
        name for name in dir(cls)
        if name not in fields and getattr(getattr(cls, name, None), "__isabstractmethod__", False)
    ))

