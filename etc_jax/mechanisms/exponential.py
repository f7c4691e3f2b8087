"""Exponentially decaying absolute threshold, after Seyboth, Dimarogonas, Johansson,
"Event-based broadcasting for multi-agent average consensus", Automatica 49 (2013).

Agent i broadcasts position and velocity when the norm of its measurement error
reaches a threshold that depends on time only:

    sqrt((xhat_i - x_i)^2 + (vhat_i - v_i)^2) >= c0 + c1 exp(-rate t)

with the baseline controller of `_baseline.py`. With c0 > 0 the threshold never
falls below c0, so between two broadcasts the error has to grow by at least
c0 + c1 exp(-rate T): Zeno behaviour is excluded by construction, and consensus
is practical (the error settles in a neighbourhood whose size scales with c0).
Seyboth et al. state the rule for single integrators (average consensus); here it
is applied to the pair (position, velocity) of the second-order agents.

Both sides are nonnegative, so the trigger compares their squares: the same
events, and a trigger function that stays differentiable where the error is 0.
"""

from __future__ import annotations

from typing import Any

import jax.numpy as jnp

from . import _baseline
from .base import Tradeoff


class ExponentialETM(_baseline.BaselineControlled):
    """Baseline controller; threshold c0 + c1 exp(-rate t) on the error norm."""

    kind = "exponential"
    # c0, not c1: c0 is the threshold for all t, the size of the neighbourhood the
    # error settles in and the scale of the time between broadcasts late in a run;
    # c1 exp(-rate t) shapes the transient only.
    tradeoff = Tradeoff("c0", 1e-4, 1e-1)

    c0: Any = 3e-3
    c1: Any = 0.1
    rate: Any = 0.5

    def check(self):
        self._require("c0", lambda c: c >= 0, "nonnegative")
        self._require("c1", lambda c: c >= 0, "nonnegative")
        self._require("rate", lambda r: r >= 0, "nonnegative")
        super().check()

    def threshold(self, t):
        """c0 + c1 exp(-rate t), a bound on the norm of the measurement error."""
        return self.c0 + self.c1 * jnp.exp(-self.rate * t)

    def trigger_function(self, sc, s, since):
        return _baseline.measurement_error(s) - self.threshold(s.t) ** 2

