"""Continuous communication: the baseline controller, broadcasting at every step.

On the fixed grid this is the limit rho -> 0 of the constant-threshold rule: every
agent broadcasts position and velocity at every t_k, so the held values lag the
true ones by at most one step. With located events (`simulate(events="located")`)
it is continuous communication proper: the held values are the current ones at
every instant (`continuous_hold`), i.e. the plain closed-loop ODE; its count is
then one broadcast per agent and grid step, as on the grid (a continuous
broadcast has no finite count).
"""

from __future__ import annotations

import jax.numpy as jnp

from . import _baseline


class Continuous(_baseline.BaselineControlled):
    """Baseline controller with a broadcast at every step."""

    kind = "continuous"
    continuous_hold = True

    def trigger_function(self, sc, s, since):
        return jnp.ones_like(s.x)

