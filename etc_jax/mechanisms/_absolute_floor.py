"""The absolute floor of the relative rules: mu exp(-nu t) added to the threshold.

A relative rule (adaptive, constant_threshold, adaptive_local) compares a
measurement error with a multiple of the sampled relative error. As consensus is
approached both sides go to zero together and the rule can fire at every step
(chattering; Zeno behaviour in continuous time). Adding an absolute term

    error >= relative threshold + mu exp(-nu t)

keeps the threshold away from zero for a while (for ever when nu = 0), the usual
remedy in the literature (e.g. Seyboth et al. 2013 add c0 + c1 exp(-alpha t)).
mu is in the units of the rule's error side (a squared distance for all three
rules here). mu = 0 (the default) switches it off and gives exactly the rule
without the floor.

A rule with the floor derives from `AbsoluteFloor`, which declares the two fields
once, as flat numbers so that sweeps can make them grid axes, and calls
`subtract_floor` on its relative trigger.
"""

from __future__ import annotations

from typing import Any

import jax.numpy as jnp

from .base import Mechanism

FIELDS = ("absolute_floor_mu", "absolute_floor_nu")


class AbsoluteFloor(Mechanism):
    """Mixin of a relative rule: the fields mu, nu of the floor mu exp(-nu t) (no `kind`)."""

    absolute_floor_mu: Any = 0.0  # ours, off by default
    absolute_floor_nu: Any = 0.0

    def check(self):
        """Both fields nonnegative (nu < 0 would make the floor grow without bound)."""
        super().check()
        for name in FIELDS:
            self._require(name, lambda a: a >= 0, "nonnegative")

    def subtract_floor(self, relative_trigger, t):
        """`relative_trigger` (error - relative threshold) less mu exp(-nu t).

        Subtracted last, so that with mu = 0 the trigger function is the relative one
        to the bit (error - threshold - 0.0 is error - threshold).
        """
        return relative_trigger - self.absolute_floor_mu * jnp.exp(-self.absolute_floor_nu * t)
