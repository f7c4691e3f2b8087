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


@pytree_dataclass
class Continuous(_baseline.BaselineControlled):
    """Baseline controller with a broadcast at every step."""

    kind = "continuous"

    gain: Any = None  # None: margin * 2 rho_f / lambda_min(H + H^T)
    margin: Any = _baseline.GAIN_MARGIN

    def trigger_function(self, sc, s, since):
        return jnp.ones_like(s.x)

