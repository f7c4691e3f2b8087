"""Continuous communication: the baseline controller, broadcasting at every step.

On the fixed grid this is the limit rho -> 0 of the constant-threshold rule: every
agent broadcasts position and velocity at every t_k, so the held values lag the
true ones by at most one step.
"""

from __future__ import annotations

from typing import Any

import jax.numpy as jnp

from .._pytree import pytree_dataclass
from . import _baseline
from .base import Mechanism


@pytree_dataclass
class Continuous(Mechanism):
    """Baseline controller with a broadcast at every step."""

    kind = "continuous"

    gain: Any = None  # None: margin * 2 rho_f / lambda_min(H + H^T)
    margin: Any = _baseline.GAIN_MARGIN

    def check(self):
        self._require("margin", lambda m: m > 0, "positive")
        if self.gain is not None:
            self._require("gain", lambda a: a > 0, "positive")

    def broadcast(self, x, v):
        return _baseline.PositionVelocity(x, v)

    def trigger_function(self, sc, s, since):
        return jnp.ones_like(s.x)

    def bind(self, sc):
        return _baseline.bind_gain(self, sc)

    def derivatives(self, sc, s):
        return _baseline.control(sc, s, self.gain), ()

    def coupling_gain(self, sc):
        return self.gain
