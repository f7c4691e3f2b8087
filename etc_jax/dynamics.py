"""Self-dynamics f(x, v) of leader and followers.

A dynamics model is a small frozen dataclass of parameters (pytree leaves, so they
can differ per scenario in a batch) with two members:

- ``f(x, v)``: the drift of the velocity, elementwise over agents;
- ``lipschitz``: a Lipschitz constant of the position part of ``f``, which the
  constant-threshold baseline needs for its spectral default gain.

To plug in another model, write such a class and pass it as
``Scenario.from_arrays(..., dynamics=MyModel(...))``.
"""

from __future__ import annotations

import jax.numpy as jnp
import numpy as np

from ._pytree import concrete, pytree_dataclass

__all__ = ["Pendulum", "Dynamics", "check_dynamics"]


class Dynamics:
    """Base class of self-dynamics models (documentation of the interface)."""

    def f(self, x, v):  # pragma: no cover - interface
        raise NotImplementedError

    @property
    def lipschitz(self):  # pragma: no cover - interface
        raise NotImplementedError

    def check(self):
        """Raise ValueError for impossible parameter values; called before compiling."""


@pytree_dataclass
class Pendulum(Dynamics):
    """Damped pendulum of the paper: f(x, v) = -(g/l) sin x - (k/m) v.

    Defaults are the paper's g = 9.8, l = 4, k = 0.1, m = 1. Note the damping: with
    no control every state decays with time constant about 2 m / k = 20 s.
    """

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
