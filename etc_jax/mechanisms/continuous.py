"""Continuous communication: the baseline controller, broadcasting at every step.

On the fixed grid this is the limit rho -> 0 of the constant-threshold rule: every
agent broadcasts position and velocity at every t_k, so the held values lag the
true ones by at most one step.
"""

from __future__ import annotations

import jax.numpy as jnp

from . import _baseline


class Continuous(_baseline.BaselineControlled):
    """Baseline controller with a broadcast at every step."""

    kind = "continuous"

    def trigger_function(self, sc, s, since):
        return jnp.ones_like(s.x)

