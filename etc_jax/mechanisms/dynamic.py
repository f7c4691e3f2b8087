"""Dynamic triggering, after Girard, "Dynamic triggering mechanisms for
event-triggered control", IEEE Trans. Automatic Control 60(7) (2015).

Each agent keeps an internal variable eta_i >= 0 that accumulates the slack of
the static relative rule e_i^2 <= sigma z_i^2 and lets the agent wait longer:

    eta_i' = -rate eta_i + sigma z_i^2 - e_i^2,         eta_i(0) = eta0 > 0
    broadcast when  eta_i + theta (sigma z_i^2 - e_i^2) <= 0

with the baseline controller of `_baseline.py`. For the second-order agents

    z_i^2 = zx_i^2 + zv_i^2                  (sampled relative errors, `_baseline.sampled_errors`)
    e_i^2 = (xhat_i - x_i)^2 + (vhat_i - v_i)^2   (measurement error, `_baseline.measurement_error`)

Between broadcasts the trigger condition gives sigma z_i^2 - e_i^2 > -eta_i / theta,
so eta_i' > -(rate + 1 / theta) eta_i and eta_i stays positive; theta -> infinity
is the static rule. On the grid the condition is checked at grid times only, so
that argument holds up to one step: where the rule fires at every step, a
broadcast at t_k does not keep e_i at 0 until t_{k+1}, and as z_i -> 0 eta_i can
become slightly negative (order (|v_i| dt)^2). It is not clipped.
"""

from __future__ import annotations

from typing import Any, NamedTuple

import jax.numpy as jnp

from . import _baseline
from .base import Tradeoff


class DynamicState(NamedTuple):
    eta: Any  # the internal dynamic variable of each agent


class DynamicETM(_baseline.BaselineControlled):
    """Baseline controller; Girard's dynamic rule on the relative errors."""

    kind = "dynamic"
    # sigma, the static rule's threshold, as for the other relative rules; theta
    # only lets the agents wait longer, and its effect ends at the static rule
    # (theta -> infinity).
    tradeoff = Tradeoff("sigma", 1e-4, 1.0)

    sigma: Any = 0.01
    theta: Any = 10.0
    rate: Any = 0.3
    eta0: Any = 0.01

    def check(self):
        self._require("sigma", lambda a: a >= 0, "nonnegative")
        self._require("theta", lambda a: a > 0, "positive")
        self._require("rate", lambda a: a >= 0, "nonnegative")
        self._require("eta0", lambda a: a > 0, "positive")
        super().check()

    def slack(self, sc, s):
        """sigma z_i^2 - e_i^2: positive while the static rule would stay silent."""
        return _baseline.relative_slack(sc, s, self.sigma)

    def init(self, sc):
        return DynamicState(eta=self.eta0 * jnp.ones_like(sc.x))

    def trigger_function(self, sc, s, since):
        return -(s.state.eta + self.theta * self.slack(sc, s))

    def derivatives(self, sc, s):
        eta_rate = -self.rate * s.state.eta + self.slack(sc, s)
        return _baseline.control(sc, s, self.gain), DynamicState(eta=eta_rate)

    def final_metrics(self, sc, state):
        return {"eta": state.eta}
