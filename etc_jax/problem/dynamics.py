"""Self-dynamics f(x, v) of leader and followers.

A dynamics model is a subclass of `Dynamics`; the base class makes it a frozen
dataclass and a pytree (no decorator needed), whose fields are parameters (pytree
leaves, so they can differ per scenario in a batch). It has two members (a
TypeError names a missing one when the class is defined):

- ``f(x, v)``: the drift of the velocity, elementwise over agents;
- ``lipschitz``: a Lipschitz constant of the position part of ``f`` over every
  agent, which the baseline controller's spectral default gain needs (0 when f
  does not depend on the position, ``inf`` when f has no global constant); a
  model with per-agent parameters implements ``agent_lipschitz`` instead and
  inherits ``lipschitz`` (the largest over followers and leader).

Models: `Pendulum` (the paper's agents), `DoubleIntegrator` (f = 0), `Duffing` and
`VanDerPol`. Each class names its numeric parameters in `parameters`; the class
attribute `name` is what sweep configs write as ``[dynamics] model = "..."``.

Per-agent parameters. Each parameter may hold one value per follower: shape (N,)
for one scenario, (B, N) for a batch of B (for a batch a 1-D value is one value
per scenario, as always). The leader has its own scalar parameters `leader_<name>`;
left at None, the leader uses the followers' value, which must then be one value
per scenario (`Scenario.from_arrays` says so otherwise). `f(x, v)` serves both:
called with the followers' states (shape (N,)) it uses their parameters, called
with the leader's scalar state it uses the leader's. Trade-off taken: the choice is
made on the shape of x, so the simulator calls the same `f` for leader and
followers and needs to know nothing of per-agent parameters.

Pass a model as ``Scenario.from_arrays(..., dynamics=MyModel(...))``. The built-in
models are registered under their class attribute ``name`` in `MODELS`, the names
sweep configs write (``[dynamics] model = "pendulum"``); a model outside the package
is named there by import path, ``model = "my_module:MyModel"``.
"""

from __future__ import annotations

import abc
from typing import Any, ClassVar

import jax.numpy as jnp
import numpy as np

from ..core._pytree import check_numeric, concrete, pytree_dataclass
from ..core.registry import Registry, subclass_of

__all__ = ["Pendulum", "DoubleIntegrator", "Duffing", "VanDerPol", "Dynamics", "check_dynamics",
           "MODELS", "registry", "get"]


class Dynamics:
    """Base class of self-dynamics models: parameter access, checks.

    Subclasses are frozen pytree dataclasses (made so here, at class creation). A
    subclass implements `f(x, v)` and either `lipschitz` or, for per-agent
    parameters, `agent_lipschitz(*values)` (elementwise over agents); it lists its
    numeric fields in `parameters` (each with a field `leader_<name> = None`) and
    states in `constraints` which of them must be "positive" or "nonnegative".
    """

    name: ClassVar[str]
    parameters: ClassVar[tuple[str, ...]] = ()
    constraints: ClassVar[dict] = {}

    def __init_subclass__(cls, **kwargs):
        super().__init_subclass__(**kwargs)
        cls.__dict__.get("__annotations__", {}).pop("name", None)
        pytree_dataclass(cls)
        missing = []
        if getattr(cls.f, "__isabstractmethod__", False):
            missing.append("f")
        if cls.lipschitz is Dynamics.lipschitz and getattr(cls.agent_lipschitz, "__isabstractmethod__", False):
            missing.append("lipschitz (or agent_lipschitz)")
        if missing:
            raise TypeError(f"dynamics {cls.__name__} must implement {', '.join(missing)}")
        name = cls.__dict__.get("name")
        if name is not None and (not isinstance(name, str) or not name):
            raise TypeError(f"{cls.__name__}.name must be a non-empty string, got {name!r}")

    def __post_init__(self):
        check_numeric(self)  # types, and lists or tuples as arrays (leaves, not nodes)
        self.check()

    @abc.abstractmethod
    def f(self, x, v):  # pragma: no cover - interface
        """The drift of the velocity, elementwise over agents."""

    @abc.abstractmethod
    def agent_lipschitz(self, *values):  # pragma: no cover - interface
        """A Lipschitz constant of the position part of f for agents with these
        parameter values (in the order of `parameters`), elementwise."""

    # -- parameters of followers and leader ------------------------------------------
    def values(self, x):
        """The parameter values for agents with positions x: the followers' for x of
        shape (N,) (each a scalar or one value per follower), the leader's for a
        scalar x (one scenario; inside the simulator's per-scenario program)."""
        if jnp.ndim(x) == 0:
            return self.leader_values()
        return self.follower_values()

    def follower_values(self):
        return tuple(getattr(self, name) for name in self.parameters)

    def leader_values(self):
        """The leader's parameter values: `leader_<name>`, or the followers' value."""
        out = []
        for name in self.parameters:
            own = getattr(self, "leader_" + name)
            out.append(getattr(self, name) if own is None else own)
        return tuple(out)

    @property
    def lipschitz(self):
        """A Lipschitz constant of the position part of f over every agent of one
        scenario: the largest of the followers' and the leader's."""
        followers = self.agent_lipschitz(*self.follower_values())
        if self._homogeneous():
            return followers
        leader = self.agent_lipschitz(*self.leader_values())
        return jnp.maximum(jnp.max(followers), leader)

    def _homogeneous(self):
        """True when every parameter is one value per scenario, shared by the leader."""
        return all(
            getattr(self, "leader_" + name) is None and jnp.ndim(getattr(self, name)) == 0
            for name in self.parameters
        )

    def _numeric_fields(self):
        return tuple(self.parameters) + tuple("leader_" + n for n in self.parameters)

    # -- checks, before anything is compiled ------------------------------------------
    def check(self):
        """Raise ValueError for impossible parameter values (concrete values only)."""
        cls = type(self).__name__
        for field in self._numeric_fields():
            value = concrete(getattr(self, field))
            if value is None:
                continue
            try:
                value = np.asarray(value, dtype=float)
            except (TypeError, ValueError):
                raise ValueError(f"{cls}.{field} must be numeric, got {value!r}") from None
            if not np.all(np.isfinite(value)):
                raise ValueError(f"{cls}.{field} has non-finite entries")
            rule = self.constraints.get(field.removeprefix("leader_"))
            if rule == "positive" and np.any(value <= 0):
                raise ValueError(f"{cls}.{field} must be positive, got {value}")
            if rule == "nonnegative" and np.any(value < 0):
                raise ValueError(f"{cls}.{field} must be nonnegative, got {value}")


class Pendulum(Dynamics):
    """Damped pendulum of the paper: f(x, v) = -(g/l) sin x - (k/m) v.

    Defaults are the paper's g = 9.8, l = 4, k = 0.1, m = 1. Note the damping: with
    no control every state decays with time constant about 2 m / k = 20 s.
    """

    name = "pendulum"
    parameters = ("g", "l", "k", "m")
    constraints = {"g": "nonnegative", "l": "positive", "k": "nonnegative", "m": "positive"}

    g: Any = 9.8
    l: Any = 4.0  # noqa: E741 - the paper's name for the length
    k: Any = 0.1
    m: Any = 1.0
    leader_g: Any = None
    leader_l: Any = None
    leader_k: Any = None
    leader_m: Any = None

    def f(self, x, v):
        g, l, k, m = self.values(x)  # noqa: E741
        return -(g / l) * jnp.sin(x) - (k / m) * v

    def agent_lipschitz(self, g, l, k, m):  # noqa: E741
        # |sin a - sin b| <= |a - b|, so g / l bounds the position part.
        return g / l


class DoubleIntegrator(Dynamics):
    """f(x, v) = 0: x'' = u. No parameters; its Lipschitz constant is 0, so a rule
    with the baseline controller needs an explicit `gain` on it."""

    name = "double_integrator"

    def f(self, x, v):
        return jnp.zeros_like(v)

    def agent_lipschitz(self):
        return 0.0


class Duffing(Dynamics):
    """Unforced Duffing oscillator: f(x, v) = -a x - b x^3 - c v.

    Defaults a = 1, b = 1, c = 0.1 (a hardening spring, damped like the paper's
    pendulum). b >= 0 and c >= 0: a softening spring (b < 0) lets states escape to
    infinity. With b != 0 f has no global Lipschitz constant (`lipschitz` is inf):
    rules with the baseline controller then need an explicit `gain`.
    """

    name = "duffing"
    parameters = ("a", "b", "c")
    constraints = {"b": "nonnegative", "c": "nonnegative"}

    a: Any = 1.0
    b: Any = 1.0
    c: Any = 0.1
    leader_a: Any = None
    leader_b: Any = None
    leader_c: Any = None

    def f(self, x, v):
        a, b, c = self.values(x)
        return -a * x - b * x**3 - c * v

    def agent_lipschitz(self, a, b, c):
        return jnp.where(b == 0, jnp.abs(a), jnp.inf)


class VanDerPol(Dynamics):
    """Van der Pol oscillator: f(x, v) = mu (1 - x^2) v - x, mu >= 0 (default 1).

    Uncontrolled, every state but the origin tends to the limit cycle (amplitude
    about 2 in x). With mu != 0 f has no global Lipschitz constant (`lipschitz` is
    inf): rules with the baseline controller then need an explicit `gain`.
    """

    name = "van_der_pol"
    parameters = ("mu",)
    constraints = {"mu": "nonnegative"}

    mu: Any = 1.0
    leader_mu: Any = None

    def f(self, x, v):
        (mu,) = self.values(x)
        return mu * (1 - x**2) * v - x

    def agent_lipschitz(self, mu):
        return jnp.where(mu == 0, 1.0, jnp.inf)


MODELS: Registry[type] = Registry(
    "dynamics model", "models", subclass_of(Dynamics), "a Dynamics subclass", "my_module:MyModel"
).register_all({cls.name: cls for cls in (Pendulum, DoubleIntegrator, Duffing, VanDerPol)})


def registry() -> dict[str, type]:
    """name -> dynamics class, for the built-in models."""
    return MODELS.as_dict()


def get(model: str) -> type:
    """The dynamics class registered under `model`, or named by "module:Class"."""
    return MODELS.get(model)


def check_dynamics(dynamics):
    if not (callable(getattr(dynamics, "f", None)) and hasattr(type(dynamics), "lipschitz")):
        raise ValueError(
            f"dynamics must provide f(x, v) and lipschitz, got {type(dynamics).__name__}"
        )
    dynamics.check()

