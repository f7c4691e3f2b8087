"""Open loop: no control and no communication, the null baseline.

The paper's pendulum is damped (time constant about 20 s), so every state decays
toward 0 without any control. A mechanism's "convergence" is evidence of control
only when it happens well before the open loop gets there.
"""

from __future__ import annotations

import jax.numpy as jnp

from .base import Mechanism


class OpenLoop(Mechanism):
    """u = 0; nobody ever broadcasts (not even at t = 0)."""

    kind = "open_loop"
    initial_broadcast = False

    def broadcast(self, x, v):
        return ()

    def trigger_function(self, sc, s, since):
        return -jnp.ones_like(s.x)

    def derivatives(self, sc, s):
        return jnp.zeros_like(s.x), ()

    def coupling_gain(self, sc):
        return jnp.zeros((), sc.dtype)
