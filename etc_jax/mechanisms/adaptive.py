"""The paper's fully distributed adaptive ETM (docs/model.md).

Each agent broadcasts only its position. With q_i the sampled relative position
error, sum_j L_ij xhat_j + k_i (xhat_i - x_0(t)):

    v_i' = f(x_i, v_i) - alpha c_i q_i - alpha w_i
    w_i' = -gamma w_i - beta c_i q_i                       (velocity estimator)
    c_i' = (beta - alpha) xt_i q_i + delta (beta^2 - alpha^2) / beta * w_i q_i
    d_i' = -xi_i q_i^2                                     (adaptive threshold)

and agent i broadcasts when (xhat_i - x_i)^2 >= |d_i| q_i^2 + mu exp(-nu t) (the
paper writes d_i sign(d_i); the absolute floor mu exp(-nu t) is ours, off by
default, see `_absolute_floor`). xt_i is the paper's x~_i(t_k^i, t) = xhat_i - x_0(t)
(gain_error = "held", the default) or the current x_i - x_0 (gain_error =
"current"). Either way c_i' needs the leader's position x_0, which an agent
without a leader link cannot know: the paper's gain law is not local for
uninformed agents (`adaptive_local.py` is the variant whose law is).

`AdaptiveProtocol` holds everything but the gain law, for both rules.
"""

from __future__ import annotations

import abc
import dataclasses
from typing import Any, NamedTuple

import jax.numpy as jnp
import numpy as np

from ..core._pytree import static_field
from ._absolute_floor import AbsoluteFloor
from .base import received, relative_error

# The paper's xi for its six agents; docs/model.md: 0.4 for every agent when N != 6.
PAPER_XI = (0.5, 0.2, 0.4, 0.3, 0.5, 0.6)
DEFAULT_XI = 0.4
GAIN_ERRORS = ("held", "current")


class AdaptiveState(NamedTuple):
    """The adaptive rules' own state per agent: estimator w, gain c, threshold d."""

    w: Any  # velocity estimator
    c: Any  # adaptive coupling gain
    d: Any  # adaptive threshold


class HeldPosition(NamedTuple):
    """Held values of a rule that broadcasts its position only."""

    x: Any


def position_error(sc, s):
    """q_i = sum_j L_ij xhat_j + k_i (xhat_i - x_0): needs x_0 only where k_i > 0."""
    return relative_error(sc, s.held.x, s.leader_x, received(s, "x"))


class AdaptiveProtocol(AbsoluteFloor):
    """The paper's controller, velocity estimator, threshold law and trigger.

    Not a rule by itself (no `kind`): it declares the protocol's parameters (and
    inherits the absolute floor's); a subclass implements `gain_rate` (c_i') and,
    if its threshold is not |d_i|, `threshold_coefficient`.
    """

    param_ndim = {"xi": 1}

    alpha: Any = 1.0
    beta: Any = 30.0
    gamma: Any = 35.0
    xi: Any = None  # None: PAPER_XI for N = 6, DEFAULT_XI for each agent otherwise
    c0: Any = 1.0  # not given by the paper (docs/model.md)
    d0: Any = 0.1  # not given by the paper
    w0: Any = 0.0  # not given by the paper

    def check(self):
        super().check()
        for name in ("alpha", "beta", "gamma"):
            self._require(name, lambda a: a > 0, "positive")
        if self.xi is not None:
            self._require("xi", lambda a: a > 0, "positive")
        for name in ("c0", "d0", "w0"):
            self._require(name, lambda a: True, "finite")

    def for_agents(self, n_agents):
        if self.xi is not None:
            return self
        # np.full, not a tuple: jnp.asarray of N Python floats costs ~0.3 s at N = 16384.
        xi = np.asarray(PAPER_XI) if n_agents == len(PAPER_XI) else np.full(n_agents, DEFAULT_XI)
        return dataclasses.replace(self, xi=jnp.asarray(xi))

    def init(self, sc):
        ones = jnp.ones_like(sc.x)
        return AdaptiveState(w=self.w0 * ones, c=self.c0 * ones, d=self.d0 * ones)

    def broadcast(self, x, v):
        return HeldPosition(x)

    def threshold_coefficient(self, state):
        """The factor of q_i^2 in the trigger: the paper's |d_i|."""
        return jnp.abs(state.d)

    @abc.abstractmethod
    def gain_rate(self, sc, s, q):  # pragma: no cover - interface
        """c_i', the rule's adaptive gain law."""

    def trigger_function(self, sc, s, since):
        q = position_error(sc, s)
        relative = (s.held.x - s.x) ** 2 - self.threshold_coefficient(s.state) * q**2
        return self.subtract_floor(relative, s.t)

    def derivatives(self, sc, s):
        w, c, _ = s.state
        q = position_error(sc, s)
        state_rate = AdaptiveState(
            w=-self.gamma * w - self.beta * c * q,
            c=self.gain_rate(sc, s, q),
            d=-self.xi * q**2,
        )
        return -self.alpha * c * q - self.alpha * w, state_rate

    def final_metrics(self, sc, state):
        return {"c": state.c, "d": state.d}


class AdaptiveETM(AdaptiveProtocol):
    """The paper's adaptive ETM; defaults are the paper's values."""

    kind = "adaptive"
    # No trade-off parameter: the rule adapts its threshold |d_i| by itself. xi is
    # one value per agent, and neither xi nor d0 moves communication one way: d_i
    # falls from d0 through 0 (d_i' = -xi_i q_i^2 <= 0), so |d_i| first shrinks,
    # then grows, sooner the larger xi_i. Scored at the paper's parameters.
    tradeoff = None

    delta: Any = 13.67
    gain_error: str = static_field("held")

    def check(self):
        self._require_choice("gain_error", GAIN_ERRORS)
        super().check()
        self._require("delta", lambda a: a > 0, "positive")

    def gain_rate(self, sc, s, q):
        own = s.held.x if self.gain_error == "held" else s.x
        return (self.beta - self.alpha) * (own - s.leader_x) * q + self.delta * (
            self.beta**2 - self.alpha**2
        ) / self.beta * s.state.w * q
