"""Time-regularised dynamic triggering: Girard's dynamic rule checked after a dwell.

In the form of Dolk, Borgers, Heemels, "Output-based and decentralized dynamic
event-triggered control with guaranteed Lp-gain performance and Zeno-freeness",
IEEE TAC 62(1), 2017, who combine a dynamic variable with a dwell (time
regularisation) to guarantee a minimum inter-event time. Here the dynamic variable
is Girard's (`dynamic.py`; Girard, IEEE TAC 60(7), 2015), and the dwell gates its
trigger (`_dwell.py`):

    eta_i' = -rate eta_i + sigma z_i^2 - e_i^2,          eta_i(0) = eta0 > 0
    broadcast when  since_i >= tau  and  eta_i + theta (sigma z_i^2 - e_i^2) <= 0

with z_i^2 = zx_i^2 + zv_i^2 the sampled relative errors, e_i^2 the measurement
error, since_i the time since agent i's last broadcast and the baseline controller
of `_baseline.py`. These are the equations implemented; Dolk et al. state their
rule for general outputs with a dynamic variable and a timer of their own design.

Minimum inter-event time: tau, by construction (`min_inter_event_bound`).

eta_i follows the same equation during the dwell (a rule's own state evolves
between broadcasts and cannot depend on the time since one). Girard's argument
that eta_i stays positive needs the trigger to fire as soon as eta_i + theta
(sigma z_i^2 - e_i^2) reaches 0; during the dwell it cannot, so eta_i can become
negative where the dwell holds an agent back. It is not clipped: a negative eta_i
makes the agent fire at the end of the dwell, until the slack brings eta_i back.
"""

from __future__ import annotations

from ._dwell import Dwell
from .base import Tradeoff
from .dynamic import DynamicETM


class DynamicRegularisedETM(Dwell, DynamicETM):
    """Girard's dynamic rule (`DynamicETM`) checked once tau has passed since the last broadcast."""

    kind = "dynamic_regularised"
    # sigma, as for `DynamicETM`; tau is the guaranteed minimum inter-event time.
    tradeoff = Tradeoff("sigma", 1e-4, 1.0)

    def trigger_function(self, sc, s, since):
        return self.after_dwell(super().trigger_function(sc, s, since), since, s.dt)

    def located_trigger_function(self, sc, s, since):
        return self.located_after_dwell(super().trigger_function(sc, s, since), since, s.dt)
