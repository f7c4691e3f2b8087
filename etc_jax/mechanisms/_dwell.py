"""The dwell of the time-regularised rules: no trigger for tau after a broadcast.

Time regularisation (e.g. Borgers and Heemels, "Event-separation properties of
event-triggered control systems", IEEE TAC 59(10), 2014, on why relative rules
need it to keep a minimum inter-event time under disturbances) checks a rule's
own trigger E_i only once tau has passed since agent i's last broadcast:

    agent i fires when  since_i >= tau  and  E_i >= 0

so two broadcasts of one agent are at least tau apart, whatever the trajectory.

On the grid the condition is checked at grid times: the dwell is over at the
first grid time at or after tau (a tau within a relative `rtol` of a whole number
of steps counts as that number, for the rounding of input such as tau = 0.005,
dt = 1e-3), and before it the trigger is -inf (weight 0 for the smoothed gate too).

With located events the gated trigger must stay continuous in time for the root
finder and the polish (`etc_jax.simulation.events`), so it is

    min(E_i, RAMP (since_i - tau))

which is >= 0 exactly where both conditions hold: below tau the ramp is negative,
after it the rule's own E_i decides. Where E_i is already >= 0 at the end of the
dwell, the root is the ramp's, since_i = tau exactly (linear: the secant lands on
it, and the Newton polish along the ramp moves it there). The ramp's slope is
arbitrary (any positive one has the same zero set); RAMP = 1 per second in the
units of E. One guard: within POLISH_WINDOW dt after tau, E_i's own derivative
is hidden from the polish (`lax.stop_gradient`, the same values). There a root is
the ramp's, or E_i's crossing just after tau, and a Newton step along E_i from a
root at since_i = tau (where E_i happens to be the smaller of the two, both near
0) could move it up to the polish's limit (events.POLISH_LIMIT of the remaining
step) before tau. Farther from tau the polish cannot reach tau, and it keeps E_i's
crossings at the order of the integration.

A rule with a dwell derives from `Dwell` (which declares `tau` once) and gates its
trigger with `after_dwell` and `located_after_dwell`.
"""

from __future__ import annotations

from typing import Any

import jax.numpy as jnp
from jax import lax

from .base import Mechanism
from ..core.checks import STEP_RTOL

# The ramp's slope (units of the trigger per second); see the module docstring.
RAMP = 1.0
# The band after tau, in grid steps, where the polish sees the ramp only: at
# least the locator's polish limit (`etc_jax.simulation.events.POLISH_LIMIT`, 1e-3).
POLISH_WINDOW = 2e-3


def step_rtol(dtype):
    """How close tau / dt must be to a whole number to count as it: STEP_RTOL,
    or a few rounding errors of `dtype` (float32 input such as 0.005 / 0.001)."""
    return max(STEP_RTOL, 64 * float(jnp.finfo(dtype).eps))


class Dwell(Mechanism):
    """Mixin of a time-regularised rule: the dwell tau after each broadcast (no `kind`)."""

    tau: Any = 2e-3

    def check(self):
        super().check()
        self._require("tau", lambda t: t > 0, "positive")

    def min_inter_event_bound(self):
        return self.tau

    def dwell_over(self, since, dt):
        """(N,) bool: the dwell is over at this grid time (the first at or after tau)."""
        steps = jnp.ceil(self.tau / dt * (1 - step_rtol(jnp.result_type(since))))
        return since >= (steps - 0.5) * dt

    def after_dwell(self, trigger, since, dt):
        """The grid trigger: `trigger` once the dwell is over, -inf before."""
        return jnp.where(self.dwell_over(since, dt), trigger, -jnp.inf)

    def located_after_dwell(self, trigger, since, dt):
        """The located trigger: min(trigger, RAMP (since - tau)), continuous in time."""
        late = since - self.tau
        trigger = jnp.where(late < POLISH_WINDOW * dt, lax.stop_gradient(trigger), trigger)
        return jnp.minimum(trigger, RAMP * late)
