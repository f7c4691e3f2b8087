"""A user's own dynamics model and topology family, outside the package.

Named in a sweep config as ``[dynamics] model = "plugins.models:Spring"`` and
``[[topology]] family = "plugins.models:complete_minus_one"``.
"""

from typing import Any

import jax
import jax.numpy as jnp

from etc_jax.problem.dynamics import Dynamics


class Spring(Dynamics):
    """A damped linear spring, f(x, v) = -stiffness x - damping v."""

    stiffness: Any = 2.0
    damping: Any = 0.5

    def f(self, x, v):
        return -self.stiffness * x - self.damping * v

    @property
    def lipschitz(self):
        return self.stiffness


def complete_minus_one(key, n_agents, p, neighbours):
    """The complete graph less the edges of one random agent but one (so it stays
    connected): a builder following the contract of etc_jax.problem.topologies."""
    dropped = jax.random.randint(key, (), 0, n_agents)
    keep = jnp.arange(n_agents) == (dropped + 1) % n_agents
    agent = jnp.arange(n_agents)
    touches = (agent[:, None] == dropped) | (agent[None, :] == dropped)
    allowed = ~touches | keep[:, None] | keep[None, :]
    return jnp.where(allowed, 1.0, 0.0) * (1.0 - jnp.eye(n_agents))


def wrong_shape(key, n_agents, p, neighbours):
    return jnp.ones((n_agents, n_agents + 1))


NOT_CALLABLE = 3.0
