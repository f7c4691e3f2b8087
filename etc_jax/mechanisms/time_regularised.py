"""Time-regularised relative triggering: a dwell tau, then a static relative rule.

Tabuada's relative rule ("Event-triggered real-time scheduling of stabilizing
control tasks", IEEE TAC 52(9), 2007: broadcast when |e| >= sigma |x|) in the
decentralised form of multi-agent consensus, each agent comparing its measurement
error with its sampled relative error (the static rule of `dynamic.py`), with the
time regularisation of Borgers and Heemels ("Event-separation properties of
event-triggered control systems", IEEE TAC 59(10), 2014; see also Tallapragada and
Chopra, "Decentralized event-triggering for control of nonlinear systems", IEEE
TAC 59(12), 2014): agent i broadcasts position and velocity when

    since_i >= tau   and   e_i^2 >= sigma z_i^2

    e_i^2 = (xhat_i - x_i)^2 + (vhat_i - v_i)^2     (`_baseline.measurement_error`)
    z_i^2 = zx_i^2 + zv_i^2                         (`_baseline.sampled_errors`)

with since_i the time since agent i's last broadcast and the baseline controller
of `_baseline.py`, so that it compares with the constant-threshold rule: with the
weights 1, 1 and rho = sigma that rule is this one without the dwell.

Minimum inter-event time: tau, by construction (`min_inter_event_bound`); on the
grid the first grid time at or after tau. Without the dwell the static rule can
be Zeno in continuous time as the errors go to zero together (README, "Located
events"). How the dwell gates the trigger, on the grid and with located events
(min(E_i, RAMP (since_i - tau)), continuous in time): `_dwell.py`.
"""

from __future__ import annotations

from typing import Any

from . import _baseline
from ._dwell import Dwell
from .base import Tradeoff


class TimeRegularisedETM(Dwell, _baseline.BaselineControlled):
    """Baseline controller; e_i^2 >= sigma z_i^2 checked once tau has passed since the last broadcast."""

    kind = "time_regularised"
    # sigma, the static rule's threshold (the dwell tau is the safety net: the
    # guaranteed minimum inter-event time, kept fixed while sigma is tuned).
    tradeoff = Tradeoff("sigma", 1e-3, 1.0)

    sigma: Any = 0.01

    def check(self):
        self._require("sigma", lambda a: a >= 0, "nonnegative")
        super().check()

    def static_trigger(self, sc, s):
        """e_i^2 - sigma z_i^2: the relative rule without the dwell."""
        return -_baseline.relative_slack(sc, s, self.sigma)

    def trigger_function(self, sc, s, since):
        return self.after_dwell(self.static_trigger(sc, s), since, s.dt)

    def located_trigger_function(self, sc, s, since):
        return self.located_after_dwell(self.static_trigger(sc, s), since, s.dt)
