"""The paper's adaptive ETM with a local gain law and a floor on the threshold.

Everything is the paper's protocol (`adaptive.AdaptiveProtocol`: controller,
velocity estimator w_i, threshold law d_i' = -xi_i q_i^2) except two changes:

    c_i' = kappa q_i^2                                  (gain law)
    broadcast when (xhat_i - x_i)^2 >= max(|d_i|, floor) q_i^2 + mu exp(-nu t)

with q_i = sum_j L_ij xhat_j + k_i (xhat_i - x_0). The gain law is the usual
node-based adaptive law of fully distributed consensus (e.g. Li, Ren, Liu, Fu,
"Consensus of multi-agent systems with general linear and Lipschitz nonlinear
dynamics using distributed adaptive protocols", IEEE TAC 58(7), 2013): c_i is
nondecreasing, and an agent with k_i = 0 computes it from broadcast positions
only, with no knowledge of the leader, unlike the paper's law. The floor keeps the
relative threshold from collapsing where d_i crosses zero (d_i decreases from d0
and changes sign). The absolute floor mu exp(-nu t) is off by default.
"""

from __future__ import annotations

from typing import Any

import jax.numpy as jnp

from .adaptive import AdaptiveProtocol
from .base import Tradeoff


class AdaptiveLocalETM(AdaptiveProtocol):
    """The paper's adaptive ETM, local gain law c_i' = kappa q_i^2, threshold floor."""

    kind = "adaptive_local"
    # floor, not kappa: the floor is the smallest threshold factor, a direct knob
    # on when agents broadcast; kappa is the speed of the gain law (the controller).
    tradeoff = Tradeoff("floor", 1e-4, 1.0)

    kappa: Any = 1.0
    floor: Any = 0.01

    def check(self):
        super().check()
        self._require("kappa", lambda a: a >= 0, "nonnegative")
        self._require("floor", lambda a: a >= 0, "nonnegative")

    def threshold_coefficient(self, state):
        return jnp.maximum(jnp.abs(state.d), self.floor)

    def gain_rate(self, sc, s, q):
        return self.kappa * q**2
