"""A differentiable relaxation of the simulator, for tuning parameters by gradients.

The exact simulator decides "fire or not" with a mask, which has no useful
gradient. Here agent i's broadcast at t_k is soft: with w = sigmoid(E_i / tau)
(E_i the trigger function, tau > 0 a temperature),

    held_i <- held_i + w (broadcast_i - held_i),      broadcasts_i += w,

so the held values leak toward the current ones in proportion to how close the
trigger is to firing. As tau -> 0 this is the exact rule; annealing tau from large
to small trades smooth gradients early for fidelity late. At t = 0 every agent
broadcasts fully, as in the exact simulator. The step is the exact simulator's
own (`etc_jax.simulation.step.grid_step`) with a `SigmoidGate` in place of the hard mask, so
the triggers, held values, RK4/Euler integration and divergence freeze have one
definition; only the metrics (`SoftBroadcasts`, `LateExcess`) and the freeze bound
differ.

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

from . import methods
from ..execution.options import ExecutionOptions
from .step import End, SigmoidGate, grid_step, initial_carry, ode_error

__all__ = ["SmoothMetrics", "smooth_rollout"]


# A scenario whose error passes this bound is frozen (as in the simulator, but
# earlier, so that no inf ever enters the backward pass: 0 * inf would be NaN).
FREEZE_BOUND = 1e3
# The gate is evaluated inside its own step (not one step ahead): under
# `jax.checkpoint` per step the forward work is recomputed anyway, and the value
# is the same.
_OPTIONS = ExecutionOptions(trigger_ahead=False)


class SmoothMetrics(NamedTuple):
    broadcasts: Any  # (N,) soft broadcast count, including the one at t = 0
    late_excess: Any  # mean over grid times t >= target of log1p(relu(e(t) / tol - 1))
    final_error: Any  # e(T)
    diverged: Any  # the error passed FREEZE_BOUND


class SoftBroadcasts(NamedTuple):
    """`broadcasts`: the soft broadcast count, sum over steps of the gate's weight
    (0 from the step a scenario diverges)."""

    def init(self, start):
        return jnp.zeros_like(start.sc.x)

    def update(self, count, info):
        return count + jnp.where(info.diverged, 0.0, info.fire)

    def finalize(self, count, end):
        return dict(broadcasts=count)


class LateExcess(NamedTuple):
    """`late_excess`: mean over grid times t >= target of log1p(relu(e(t) / tol - 1)),
    a diverged scenario counting e = FREEZE_BOUND."""

    target: Any
    tol: Any
    dt: Any

    def init(self, start):
        return jnp.zeros((), start.sc.dtype)

    def update(self, excess, info):
        late = (info.k + 1) * self.dt >= self.target
        e = jnp.where(info.diverged, FREEZE_BOUND, ode_error(info.ode))
        return excess + jnp.where(late, jnp.log1p(jax.nn.relu(e / self.tol - 1.0)), 0.0)

    def finalize(self, excess, end):
        n_late = jnp.maximum(1, end.n_steps - jnp.ceil(self.target / end.dt))
        return dict(late_excess=excess / n_late)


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
    if methods.get(method).adaptive:
        raise ValueError(f"smooth_rollout has a fixed step: method must be 'rk4' or 'euler', got {method!r}")
    mech = mech.bind(sc)
    gate = SigmoidGate(temperature, frozen=frozen_gate)
    metrics = (SoftBroadcasts(), LateExcess(target, tol, dt))
    # The gate sees the state through stop_gradient (frozen_gate): a parameter moves
    # the gate directly, and the gate moves the trajectory, but the gate's own
    # sensitivity to the state is dropped (see the module docstring). The time since
    # the last broadcast becomes soft too: it restarts in proportion to the weight
    # (only periodic rules look at it).
    step = jax.checkpoint(functools.partial(grid_step, sc, mech, gate, metrics, dt, FREEZE_BOUND, method,
                                            _OPTIONS))
    zeros = jnp.zeros_like(sc.x)
    carry = initial_carry(sc, mech, gate, metrics, dt, jnp.zeros((), sc.dtype), zeros - 1.0)
    carry, _ = lax.scan(lambda c, _: step(c), carry, None, length=n_steps)
    end = End(sc, mech, carry.ode, carry.diverged, dt, n_steps)
    fields = {}
    for m, state in zip(metrics, carry.metrics):
        fields.update(m.finalize(state, end))
    return SmoothMetrics(**fields, final_error=ode_error(carry.ode), diverged=carry.diverged)
