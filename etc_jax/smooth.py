"""A differentiable relaxation of the simulator, for tuning parameters by gradients.

The exact simulator decides "fire or not" with a mask, which has no useful
gradient. Here agent i's broadcast at t_k is soft: with w = sigmoid(E_i / tau)
(E_i the trigger function, tau > 0 a temperature),

    held_i <- held_i + w (broadcast_i - held_i),      broadcasts_i += w,

so the held values leak toward the current ones in proportion to how close the
trigger is to firing. As tau -> 0 this is the exact rule; annealing tau from large
to small trades smooth gradients early for fidelity late. At t = 0 every agent
broadcasts fully, as in the exact simulator. The continuous states advance with
the simulator's own RK4/Euler step.

What it returns is what a tuning loss needs, not the exact simulator's metrics:
the soft broadcast count per agent and how far the tracking error stays above
the settling tolerance after a target time (through log1p, so that a run that
blows up weighs like a bad run, not like a million of them). Gradients go through the whole
horizon with `jax.checkpoint` on each step (memory O(steps x carry), compute
twice the forward pass); see `smooth_rollout` for what the gradient leaves out.
A tuned parameter must always be checked in the exact
simulator (`benchmarks.tune` does).
"""

from __future__ import annotations

import functools
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
from jax import lax

from .mechanisms.base import Snapshot
from .simulator import _error as _tracking_error
from .simulator import _integrate, _Ode

__all__ = ["SmoothMetrics", "smooth_rollout"]


# A scenario whose error passes this bound is frozen (as in the simulator, but
# earlier, so that no inf ever enters the backward pass: 0 * inf would be NaN).
FREEZE_BOUND = 1e3


class SmoothMetrics(NamedTuple):
    broadcasts: Any  # (N,) soft broadcast count, including the one at t = 0
    late_excess: Any  # mean over grid times t >= target of log1p(relu(e(t) / tol - 1))
    final_error: Any  # e(T)
    diverged: Any  # the error passed FREEZE_BOUND


def _error(y):
    return _tracking_error(y.x, y.v, y.leader_x, y.leader_v)


@functools.partial(jax.jit, static_argnames=("n_steps", "method", "frozen_gate"))
def smooth_rollout(sc, mech, dt, temperature, target, tol, *, n_steps, method="rk4",
                   frozen_gate=True) -> SmoothMetrics:
    """Soft-triggered rollout of one scenario (vmap it for a batch; grad through it).

    `mech` must be prepared for one scenario (`mech.prepared(N, dtype, None)`).
    With `frozen_gate` (the default) the gradient does not flow through the gate's
    dependence on the state, only through its dependence on the parameters (and
    from the gate on through the trajectory). Trade-off taken: the exact gradient
    of the relaxation goes through every gate's sensitivity to the state, and over
    thousands of steps those products explode (measured on random graphs of 10
    agents: 1e29 after 1000 steps at tau = 1e-3, NaN soon after), which makes it
    useless; the frozen-gate gradient is biased but finite and points the right
    way for the broadcast count (more threshold, fewer broadcasts) and for the
    settling penalty (through the trajectory).
    """
    mech = mech.bind(sc)
    y0 = _Ode(sc.x, sc.v, sc.leader_x, sc.leader_v, mech.init(sc), jnp.zeros((), sc.dtype))
    held0 = mech.broadcast(sc.x, sc.v)
    n_late = jnp.maximum(1, n_steps - jnp.ceil(target / dt))

    @jax.checkpoint
    def step(carry, k):
        y, held, count, last, excess, diverged = carry
        t = k * dt
        # The gate sees the state through stop_gradient: a parameter moves the gate
        # directly, and the gate moves the trajectory, but the gate's own
        # sensitivity to the state is dropped (see the module docstring).
        s = Snapshot(t, y.x, y.v, y.leader_x, y.leader_v, held, y.mechanism, dt)
        if frozen_gate:
            s = lax.stop_gradient(s)
        since = (k - last) * dt
        w = jax.nn.sigmoid(mech.trigger_function(sc, s, since) / temperature)
        w = jnp.where(k == 0, 1.0, w) if mech.initial_broadcast else w
        held = jax.tree_util.tree_map(lambda new, old: old + w * (new - old), mech.broadcast(y.x, y.v), held)
        # The time since the last broadcast becomes soft too: it restarts in
        # proportion to w (only periodic rules look at it).
        last = last + w * (k - last)
        y_next = _integrate(sc, mech, method, t, y, dt, held)
        diverged = diverged | ~(_error(y_next) <= FREEZE_BOUND)
        y = jax.tree_util.tree_map(lambda new, old: jnp.where(diverged, old, new), y_next, y)
        late = (k + 1) * dt >= target
        e = jnp.where(diverged, FREEZE_BOUND, _error(y))
        excess = excess + jnp.where(late, jnp.log1p(jax.nn.relu(e / tol - 1.0)), 0.0)
        count = count + jnp.where(diverged, 0.0, w)
        return (y, held, count, last, excess, diverged), None

    zeros = jnp.zeros_like(sc.x)
    carry = (y0, held0, zeros, zeros - 1.0, jnp.zeros((), sc.dtype), jnp.zeros((), bool))
    (y, _, count, _, excess, diverged), _ = lax.scan(step, carry, jnp.arange(n_steps, dtype=sc.dtype))
    return SmoothMetrics(broadcasts=count, late_excess=excess / n_late, final_error=_error(y),
                         diverged=diverged)
