"""Periodic event-triggered control (PETC): the relative rule checked every h seconds.

After Heemels, Donkers, Teel, "Periodic event-triggered control for linear
systems", IEEE TAC 58(4), 2013: the triggering condition is evaluated only at the
sampling times t = m h (m = 1, 2, ...), and agent i broadcasts position and
velocity at such a time when

    e_i^2 >= sigma z_i^2

(the static relative rule of `time_regularised.py`: e_i^2 the measurement error,
z_i^2 = zx_i^2 + zv_i^2 the sampled relative errors), with the baseline controller
of `_baseline.py`. Between sampling times nothing is checked. sigma = 0 broadcasts
at every sampling time (the `Periodic` rule with period h).

Minimum inter-event time: h (`min_inter_event_bound`), by construction. The period
h is a multiple of the grid step dt (`check_step`; `simulate` calls it for grid
runs only, so a located run needs the same of its caller): the sampling times are
grid times.

Grid: E_i = e_i^2 - sigma z_i^2 where since_i is within half a step of a positive
multiple of h, -inf elsewhere. Each agent finds the sampling times from the time
since its own last broadcast, which happened at one (every agent broadcasts at
t = 0, and then only at sampling times), as `Periodic` does: since_i is a whole
number of steps up to rounding far below dt / 2, so that the rounding of t late in
a float32 run cannot skip or double a check.

Located events: the rule is sampled by definition, so events are located only at
sampling times, never between them. The trigger is

    min(E_i, RAMP (phase - h + guard), RAMP (since_i - h / 2))

with phase the time since the last sampling time, from t, counted so that it runs
up to h at a sampling time and restarts WINDOW dt after it. It is >= 0 exactly at
a sampling time where E_i >= 0: the ramp crosses zero there, as `Periodic`'s
trigger does (linear: the root finder lands on it), and is negative between
sampling times. The ramp is a function of t alone, the same for every agent, so
that all agents are checked at one instant, to the bit: a ramp of each agent's own
since_i would cross zero at instants an ulp apart, and the first agent's broadcast
would change what the others' rules see before they are checked. guard, a few
rounding errors of t, keeps rounding (the end of a step an ulp short of m h) from
skipping a sampling time; an event is early by rounding only. E_i enters
without its derivative (`lax.stop_gradient`): every root is the ramp's, so the
Newton polish moves an event along the ramp, onto the sampling time. The ramp
jumps back below zero WINDOW dt after a sampling time; there E_i < 0 (else the
agent had fired), and the locator's samples of a step start a quarter of a step
after a sampling time, past the jump. Against the grid rule, the located one adds
the cascade (README, "Located events"): an agent whose rule holds once another
has broadcast at a sampling time broadcasts at that instant too. The last term
lets an agent broadcast once per sampling time: the instant, early by up to guard,
and the start of the next step, at the sampling time itself, are both in its
window (it only matters where guard is not small beside the time the error takes
to reach the threshold: in float32 the guard is 4.8e-6 s at t = 10 s, and without
the term an agent near consensus can fire again that soon after a broadcast). In
float32 the sampling times are resolved to the rounding of t (about 1e-7 t).
"""

from __future__ import annotations

from typing import Any

import jax.numpy as jnp
from jax import lax

from . import _baseline
from ._dwell import RAMP
from .base import Tradeoff
from .periodic import check_multiple_of_step

# The located ramp's restart after a sampling time, in grid steps: below the
# located search's first sample in a step (a quarter of the step).
WINDOW = 0.125
# guard = GUARD eps (|t| + dt), eps the machine epsilon of the dtype.
GUARD = 4.0


class PETC(_baseline.BaselineControlled):
    """Baseline controller; e_i^2 >= sigma z_i^2 checked at t = h, 2 h, ... only."""

    kind = "petc"
    # sigma, the relative threshold; the period h is a multiple of dt, and it is
    # the guaranteed minimum inter-event time, kept fixed while sigma is tuned.
    tradeoff = Tradeoff("sigma", 1e-3, 1.0)

    period: Any = 0.01
    sigma: Any = 0.01

    def check(self):
        self._require("period", lambda p: p > 0, "positive")
        self._require("sigma", lambda a: a >= 0, "nonnegative")
        super().check()

    def check_step(self, dt):
        check_multiple_of_step(self, "period", dt)

    def min_inter_event_bound(self):
        return self.period

    def static_trigger(self, sc, s):
        """e_i^2 - sigma z_i^2: the relative rule, where it is checked."""
        return -_baseline.relative_slack(sc, s, self.sigma)

    def trigger_function(self, sc, s, since):
        # since_i is a whole number of steps up to rounding, far below dt / 2.
        periods = jnp.round(since / self.period)
        sampling = (periods >= 1) & (jnp.abs(since - periods * self.period) < 0.5 * s.dt)
        return jnp.where(sampling, self.static_trigger(sc, s), -jnp.inf)

    def located_trigger_function(self, sc, s, since):
        t = jnp.asarray(s.t, jnp.result_type(since))
        # Sampling times passed, counted WINDOW dt late; one ramp for all agents.
        passed = jnp.maximum(jnp.floor((t - WINDOW * s.dt) / self.period), 0.0)
        phase = t - passed * self.period
        guard = GUARD * jnp.finfo(t.dtype).eps * (jnp.abs(t) + s.dt)
        ramp = RAMP * (phase - self.period + guard)
        once = RAMP * (since - 0.5 * self.period)  # one broadcast per sampling time
        return jnp.minimum(jnp.minimum(lax.stop_gradient(self.static_trigger(sc, s)), ramp), once)
