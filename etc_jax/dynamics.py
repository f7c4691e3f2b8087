"""Self-dynamics f(x, v) of leader and followers.

A dynamics model is a subclass of `Dynamics`; the base class makes it a frozen
dataclass and a pytree (no decorator needed), whose fields are parameters (pytree
leaves, so they can differ per scenario in a batch). It has two members, both
required (a TypeError names a missing one when the class is defined):

- ``f(x, v)``: the drift of the velocity, elementwise over agents;
- ``lipschitz``: a Lipschitz constant of the position part of ``f``, which the
  constant-threshold baseline needs for its spectral default gain.

Pass a model as ``Scenario.from_arrays(..., dynamics=MyModel(...))``. A class
attribute ``name`` registers it under that name for sweep configs
(``[dynamics] model = "pendulum"``); a model outside the package is named there by
import path, ``model = "my_module:MyModel"``.
"""

from __future__ import annotations

import abc

import jax.numpy as jnp
import numpy as np

from . import plugins
from ._pytree import check_numeric, concrete, pytree_dataclass

__all__ = ["Pendulum", "Dynamics", "check_dynamics", "registry", "get"]

_REGISTRY: dict[str, type] = {}


class Dynamics:
    """Base class of self-dynamics models: subclasses are frozen pytree dataclasses."""

    def __init_subclass__(cls, **kwargs):
        super().__init_subclass__(**kwargs)
        cls.__dict__.get("__annotations__", {}).pop("name", None)
        pytree_dataclass(cls)
        fields = cls.__dataclass_fields__
        missing = sorted(
            member for member in ("f", "lipschitz")
            if member not in fields and getattr(getattr(cls, member), "__isabstractmethod__", False)
        )
        if missing:
            raise TypeError(f"dynamics {cls.__name__} must implement {', '.join(missing)}")
        name = cls.__dict__.get("name")
        if name is None:
            return
        if not isinstance(name, str) or not name:
            raise TypeError(f"{cls.__name__}.name must be a non-empty string, got {name!r}")
        known = _REGISTRY.get(name)
        if known is not None and known.__qualname__ != cls.__qualname__:
            raise ValueError(
                f"dynamics name {name!r} of {cls.__qualname__} is already registered "
                f"by {known.__module__}.{known.__qualname__}"
            )
        _REGISTRY[name] = cls

    def __post_init__(self):
        check_numeric(self)

    @abc.abstractmethod
    def f(self, x, v):  # pragma: no cover - interface
        """The drift of the velocity, elementwise over agents."""

    @property
    @abc.abstractmethod
    def lipschitz(self):  # pragma: no cover - interface
        """A Lipschitz constant of the position part of f."""

    def check(self):
        """Raise ValueError for impossible parameter values; called before compiling."""


def registry() -> dict[str, type]:
    """name -> dynamics class, for every registered model."""
    return dict(_REGISTRY)


def get(model: str) -> type:
    """The dynamics class registered under `model`, or named by "module:Class"."""
    if plugins.is_import_path(model):
        cls = plugins.load(model)
        if not (isinstance(cls, type) and issubclass(cls, Dynamics)):
            raise ValueError(f"{model!r} is not a Dynamics subclass (got {cls!r})")
        return cls
    if model not in _REGISTRY:
        raise ValueError(f"unknown dynamics model {model!r}; known models: {', '.join(sorted(_REGISTRY))} "
                         "(or name a class by import path, 'my_module:MyModel')")
    return _REGISTRY[model]


class Pendulum(Dynamics):
    """Damped pendulum of the paper: f(x, v) = -(g/l) sin x - (k/m) v.

    Defaults are the paper's g = 9.8, l = 4, k = 0.1, m = 1. Note the damping: with
    no control every state decays with time constant about 2 m / k = 20 s.
    """

    name = "pendulum"

    g: float = 9.8
    l: float = 4.0  # noqa: E741 - the paper's name for the length
    k: float = 0.1
    m: float = 1.0

    def f(self, x, v):
        return -(self.g / self.l) * jnp.sin(x) - (self.k / self.m) * v

    @property
    def lipschitz(self):
        # |sin a - sin b| <= |a - b|, so g / l bounds the position part.
        return self.g / self.l

    def check(self):
        for name in ("g", "l", "k", "m"):
            value = concrete(getattr(self, name))
            if value is None:
                continue
            if not np.all(np.isfinite(value)):
                raise ValueError(f"Pendulum.{name} has non-finite entries")
            if name in ("l", "m") and np.any(value <= 0):
                raise ValueError(f"Pendulum.{name} must be positive, got {value}")
            if name in ("g", "k") and np.any(value < 0):
                raise ValueError(f"Pendulum.{name} must be nonnegative, got {value}")


def check_dynamics(dynamics):
    if not (callable(getattr(dynamics, "f", None)) and hasattr(type(dynamics), "lipschitz")):
        raise ValueError(
            f"dynamics must provide f(x, v) and lipschitz, got {type(dynamics).__name__}"
        )
    dynamics.check()
