"""The one definition of a grid step, shared by the exact and the smoothed simulator.

Semantics (README, Modelling choices, "Fixed-step semantics"). On the grid t_k = k dt,
at each t_k:

1. `gate_value`: every agent's trigger function is evaluated from the state at
   t_k and its held values, and the gate turns it into a broadcast weight: the
   exact simulator's `HardGate` fires where trigger_function >= 0 (a bool mask),
   the smoothed simulator's `SigmoidGate` gives w = sigmoid(E / temperature) in
   (0, 1). At k = 0 every agent broadcasts (`Mechanism.initial_broadcast`), and a
   diverged scenario broadcasts no more.
2. `fire`: held values move to the current ones by that weight (all the way where
   the hard gate fires), and the time of the last broadcast restarts.
3. `integrate`: every continuous state (followers, leader, the mechanism's own,
   the control energy integral) advances over [t, t + h] by one RK4 (or Euler)
   step, the held values constant during it; `advance` does it for a grid step and
   freezes a scenario that diverged (a non-finite state or an error above the
   bound) at its last finite state. An error-controlled method
   (`etc_jax.simulation.methods.Dopri5`) takes the grid step in sub-steps instead
   (`integrate_substeps`; docs/integration.md), the proposed sub-step carried
   from step to step (`StepCarry.substep`).
4. every metric (`etc_jax.simulation.metrics.Metric`) is updated from a `StepInfo`.

`grid_step` composes these; the exact simulator (`etc_jax.simulation.simulator`) and the
smoothed one (`etc_jax.simulation.smooth`) differ only in the gate and in their metrics.

Located events (`etc_jax.simulation.events`): inside a grid step, bounded loops (`fire` the
agents whose trigger holds, re-evaluate for a cascade, find the earliest root of
a trigger along the continuous extension of one RK4 step from `stages`,
`integrate` to it over a sub-interval, go on to the step's end, `freeze` there)
replace the single fire-then-integrate of `grid_step`, reusing `trigger_values`,
`fire`, `stages`, `integrate(h=..., dt=...)` and `freeze` unchanged: `integrate`
takes the sub-interval length `h` separately from the grid step `dt` that
triggers see.

An imperfect channel (`etc_jax.problem.channel`, built): with a `channel.Link` given,
what a broadcast changes is two things, what the sender holds (`held`) and what
its neighbours received (`StepCarry.channel`: delayed, dropped, quantised), and
the mechanism sees the agents' noisy measurements; `channel.fire` replaces `fire`
and a `channel.Sample` (noise, received values) reaches `gate_value` and `rhs`.
Without a link (`link=None`) every function here is what it was, bit for bit.

Switching topologies: `grid_step` and `initial_carry` hand every mechanism call
the scenario of the graph active at that grid time, `sc.at_step(k, dt)` (the
trigger at t_k and the integration over [t_k, t_{k+1}] see the graph of step k; at
a switch instant that is the new graph). For one fixed graph `at_step` is the
scenario itself, so nothing changes.

Trade-offs taken:
- Branch-free: masks (`jnp.where`) for triggers and for freezing a diverged
  scenario; under a batch a `lax.cond` would run both branches anyway.
- `ExecutionOptions.trigger_ahead`: the gate of step k is evaluated at the end of
  step k-1, which has everything it needs, and passed on in the carry. The values
  are the same; evaluated inside step k instead, XLA:CPU fuses the whole trigger
  function into each of the updates that use the mask (held values, counts, last
  event, gaps, resolution limit), computing it five times; the price is one
  unused evaluation at t_n.
"""

from __future__ import annotations

import functools
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
from jax import lax

from ..problem import channel as _channel
from . import methods as _methods
from ..mechanisms.base import Snapshot
from ..execution.options import ExecutionOptions

__all__ = [
    "Ode",
    "StepCarry",
    "StepInfo",
    "HardGate",
    "SigmoidGate",
    "tracking_error",
    "initial_ode",
    "rhs",
    "integrate",
    "integrate_substeps",
    "step_error",
    "step_check",
    "stages",
    "trigger_values",
    "gate_value",
    "fire",
    "advance",
    "freeze",
    "Start",
    "End",
    "initial_carry",
    "grid_step",
]


class Ode(NamedTuple):
    """Everything that evolves continuously between grid times."""

    x: Any
    v: Any
    leader_x: Any
    leader_v: Any
    mechanism: Any
    energy: Any  # integral of sum_i u_i^2 dt


class StepCarry(NamedTuple):
    """What one grid step hands to the next (fields may be added, e.g. a channel's state)."""

    step: Any  # k: the grid index of this step's start (int32; a float in the smoothed rollout)
    ode: Ode
    held: Any  # the mechanism's held broadcast values
    last_event: Any  # step of each agent's last broadcast, -1 before the first
    diverged: Any
    ahead: Any  # (N,) the gate at this step's grid time, when evaluated one step ahead
    metrics: tuple  # one state per metric, in the order of the metrics given
    channel: Any = None  # `channel.ChannelState`, or None on the ideal channel
    # Located events (`etc_jax.simulation.events`): (N,) time of each agent's last broadcast
    # after the start of its step `last_event` (seconds, in [0, dt]); None on the
    # grid, where broadcasts happen at grid times only.
    event_offset: Any = None
    # An error-controlled method (`etc_jax.simulation.methods.Dopri5`): the controller's proposal
    # for the next sub-step (seconds), carried from grid step to grid step; None with
    # a fixed-step method, whose carry and programs stay as they were.
    substep: Any = None


class StepInfo(NamedTuple):
    """What a metric sees of one step t_k -> t_{k+1}."""

    k: Any
    fire: Any  # (N,) the gate's weight at t_k (bool for the hard gate)
    last_event: Any  # each agent's last broadcast step before t_k
    ode: Any  # the state at t_{k+1} (the last finite one when diverged)
    error: Any  # e(t_{k+1}) of the advanced state, before the divergence freeze
    diverged: Any  # diverged at or before this step
    blew_up: Any  # diverged in this step
    # Located events (`etc_jax.simulation.events`); None on the grid, where `fire` and
    # `last_event` say it all (one broadcast at most per agent and step):
    overflow: Any = None  # () the step reached the cap of located events (bool)
    events: Any = None  # (N,) int32 broadcasts of each agent in [t_k, t_{k+1})
    min_gap: Any = None  # () smallest time between two broadcasts of one agent in the step (inf if none)
    short_gaps: Any = None  # (N,) int32 broadcasts less than dt after the agent's previous one
    # An error-controlled method: () bool, some sub-step of the step was forced
    # without meeting the tolerance (`methods.solve`); None with a fixed step.
    unresolved: Any = None
    # An imperfect channel (`etc_jax.problem.channel`); None on the ideal channel:
    lost: Any = None  # (N,) bool broadcasts of this step lost by the channel
    delay_steps: Any = None  # () int32 the channel's delay D in steps
    # Located events with an event log (`etc_jax.simulation.event_log.StepRecords`): the
    # step's instants and who fired at each; None otherwise.
    records: Any = None


class HardGate(NamedTuple):
    """The exact rule: agent i broadcasts where trigger_function_i >= 0."""

    def weight(self, value):
        return value >= 0

    def force(self, w, where):
        return w | where

    def stop(self, w, where):
        return w & ~where

    def blend(self, w, new, old):
        return jnp.where(w, new, old)


class SigmoidGate(NamedTuple):
    """The smoothed rule: weight sigmoid(trigger_function / temperature) in (0, 1).

    `frozen`: the gate reads the state through `lax.stop_gradient` (see
    `etc_jax.simulation.smooth.smooth_rollout` for why).
    """

    temperature: Any
    frozen: bool = True

    def weight(self, value):
        return jax.nn.sigmoid(value / self.temperature)

    def force(self, w, where):
        return jnp.where(where, 1.0, w)

    def stop(self, w, where):
        return jnp.where(where, 0.0, w)

    def blend(self, w, new, old):
        return old + w * (new - old)


def tracking_error(x, v, leader_x, leader_v):
    """Tracking error e = sqrt(sum_i (x_i - x_0)^2 + (v_i - v_0)^2)."""
    return jnp.sqrt(jnp.sum((x - leader_x) ** 2 + (v - leader_v) ** 2))


def ode_error(y: Ode):
    return tracking_error(y.x, y.v, y.leader_x, y.leader_v)


def initial_ode(sc, mech) -> Ode:
    return Ode(sc.x, sc.v, sc.leader_x, sc.leader_v, mech.init(sc), jnp.zeros((), sc.dtype))


def rhs(sc, mech, dt, t, y: Ode, held, sample=None, follow=False) -> Ode:
    """Time derivatives of every continuous state at time t, held values fixed.

    `sample` (`channel.Sample`, None on the ideal channel): the mechanism sees the
    measured states and the received values; f sees the true state. `follow`:
    the held values are the current ones at every instant (continuous
    communication, located events), `held` is ignored.
    """
    if follow:
        held = mech.broadcast(y.x, y.v)
    if sample is None:
        s = Snapshot(t, y.x, y.v, y.leader_x, y.leader_v, held, y.mechanism, dt)
    else:
        x, v = _channel.measured(sample, y.x, y.v)
        s = Snapshot(t, x, v, y.leader_x, y.leader_v, held, y.mechanism, dt, sample.received)
    u, mech_rate = mech.derivatives(sc, s)
    f = sc.dynamics.f
    return Ode(
        x=y.v,
        v=f(y.x, y.v) + u,
        leader_x=y.leader_v,
        leader_v=f(y.leader_x, y.leader_v),
        mechanism=mech_rate,
        energy=jnp.sum(u**2),
    )


def _axpy(y, a, k):
    return jax.tree_util.tree_map(lambda yi, ki: yi + a * ki, y, k)


def integrate(sc, mech, method, t, y: Ode, h, held, options: ExecutionOptions, dt=None,
              sample=None, follow=False) -> Ode:
    """y at t + h from y at t by one RK4 (or Euler) step, held values constant
    (`method`: a name or an `etc_jax.simulation.methods` object of a fixed-step method).

    `dt` is the grid step that the mechanism sees (`Snapshot.dt`); default h. A
    sub-interval of a grid step (located events) passes h < dt. `sample`: the
    channel's view of the step (see `rhs`), constant over it; `follow`: see `rhs`.
    """
    method = _methods.get(method)
    if method.adaptive:
        raise ValueError(f"integrate takes a fixed-step method; {method.name} runs as integrate_substeps")
    if stage_loop(options, method, sc):
        rhs_ = functools.partial(rhs, sc, mech, h if dt is None else dt, sample=sample, follow=follow)
        return _rk4_loop(rhs_, t, y, h, held)
    return stages(sc, mech, method, t, y, h, held, dt=dt, sample=sample, follow=follow)[1]


def integrate_substeps(sc, mech, method, t, y: Ode, span, held, h, budget, active, dt=None, sample=None,
                       follow=False) -> _methods.Solve:
    """y at t + span from y at t in sub-steps of an error-controlled `method`
    (`etc_jax.simulation.methods.solve`), held values constant: the first sub-step of proposed
    length `h`, at most `budget` attempts, the last forced to t + span; nothing is
    integrated where `active` is False (a diverged scenario). `dt`, `sample`,
    `follow` as in `integrate`."""
    rhs_ = functools.partial(rhs, sc, mech, span if dt is None else dt, sample=sample, follow=follow)
    return _methods.solve(method, lambda s, z: rhs_(s, z, held), t, y, span, h, budget, active)


# `step_check`: a fixed step resolves the dynamics where one step of dt and two of
# dt/2 agree to this relative tolerance in every component (plus the absolute one
# near zero). Loose on purpose: the question is not accuracy but whether a
# divergence is the integrator's; the numbers behind them are in
# docs/integration.md, "Divergence causes".
STEP_CHECK_RTOL = 1e-2
STEP_CHECK_ATOL = 1e-6


def step_error(sc, mech, method, t, y: Ode, h, held, follow=False):
    """The largest component of |y_2 - y_1| / (STEP_CHECK_ATOL + STEP_CHECK_RTOL
    max(|y|, |y_1|, |y_2|)), with y_1 one fixed step of `method` from (t, y) of
    length h and y_2 two of h/2 (step doubling): the relative size of the step's
    own error, about (2^p - 1) / 2^p times the error of y_1 for a method of order
    p where the step resolves the dynamics, and of order one or non-finite where it
    does not. Held values constant, as in the step (`follow`: the held values
    follow the state, as `rhs`'s)."""
    method = _methods.get(method)
    f = lambda s, z: rhs(sc, mech, h, s, z, held, follow=follow)  # noqa: E731
    one, _, _ = method.step(f, t, y, h)
    half, _, _ = method.step(f, t, y, h / 2)
    two, _, _ = method.step(f, t + h / 2, half, h / 2)
    ratios = jax.tree_util.tree_map(
        lambda a, b, c: jnp.max(jnp.abs(c - b) / (STEP_CHECK_ATOL + STEP_CHECK_RTOL
                                                  * jnp.maximum(jnp.abs(a), jnp.maximum(jnp.abs(b), jnp.abs(c))))),
        y, one, two)
    return jnp.max(jnp.stack(jax.tree_util.tree_leaves(ratios)))


def step_check(sc, mech, method, t, y: Ode, h, held, follow=False):
    """Whether one fixed step of `method` of length h from (t, y) resolves the
    dynamics there (`step_error` <= 1; False where it is not finite)."""
    return step_error(sc, mech, method, t, y, h, held, follow) <= 1


def stage_loop(options: ExecutionOptions, method, sc) -> bool:
    """Whether an RK4 step runs its stages as a loop (`_rk4_loop`): the grid step's
    `integrate` and the located search's `stages(loop=...)` (`ExecutionOptions.stage_loop`)."""
    return options.stage_loop and _methods.get(method).name == "rk4" and sc.n_agents <= options.stage_loop_max_agents


def stages(sc, mech, method, t, y: Ode, h, held, dt=None, sample=None, follow=False, loop=False):
    """(the stages k_j, y at t + h) of one RK4 (or Euler: one stage) step, the
    straight-line form of `integrate`; located events keep the stages for the
    step's continuous extension (`etc_jax.simulation.events.dense_output`). `loop`: RK4's
    stages as `_rk4_loop`'s loop of four iterations, which also returns them (see
    `_rk4_loop`: the same operations, rounded alike up to the last bits). An
    error-controlled method (`methods.Dopri5`): (its dense data, y at t + h) of one
    step without error control. `method`: a name or an `etc_jax.simulation.methods` object."""
    method = _methods.get(method)
    rhs_ = functools.partial(rhs, sc, mech, h if dt is None else dt, sample=sample, follow=follow)
    if loop and method.name == "rk4":
        return _rk4_loop(rhs_, t, y, h, held, keep_stages=True)
    if method.adaptive:  # one step without error control (a located root, `events._polish`)
        y1, _, data = method.step(lambda s, z: rhs_(s, z, held), t, y, h)
        return data, y1
    k1 = rhs_(t, y, held)
    if method.name == "euler":
        return (k1,), _axpy(y, h, k1)
    half = h / 2
    k2 = rhs_(t + half, _axpy(y, half, k1), held)
    k3 = rhs_(t + half, _axpy(y, half, k2), held)
    k4 = rhs_(t + h, _axpy(y, h, k3), held)
    return (k1, k2, k3, k4), jax.tree_util.tree_map(
        lambda yi, a, b, c, d: yi + h / 6 * (a + 2 * b + 2 * c + d), y, k1, k2, k3, k4
    )


# RK4's stages as a loop (moved to `etc_jax.simulation.methods`, unchanged).
_rk4_loop = _methods.rk4_loop


def trigger_values(sc, mech, dt, t, since, y: Ode, held, sample=None, frozen=False, located=False):
    """(N,) the trigger functions E_i at time t, from the state `y` at t, the held
    values and the time `since` each agent's last broadcast; `sample` as in `rhs`;
    `frozen`: the state is read through `lax.stop_gradient`; `located`: the rule
    as checked in continuous time (`Mechanism.located_trigger_function`)."""
    if sample is None:
        s = Snapshot(t, y.x, y.v, y.leader_x, y.leader_v, held, y.mechanism, dt)
    else:
        x, v = _channel.measured(sample, y.x, y.v)
        s = Snapshot(t, x, v, y.leader_x, y.leader_v, held, y.mechanism, dt, sample.received)
    if frozen:
        s = lax.stop_gradient(s)
    if located:
        return mech.located_trigger_function(sc, s, since)
    return mech.trigger_function(sc, s, since)


def gate_value(sc, mech, gate, dt, k, y: Ode, held, last_event, sample=None):
    """The gate's weight at t_k = k dt, from the state at t_k and the values held
    since t_{k-1} (before the t = 0 and divergence masks); `sample` as in `rhs`."""
    value = trigger_values(sc, mech, dt, k * dt, (k - last_event) * dt, y, held, sample,
                           frozen=getattr(gate, "frozen", False))
    return gate.weight(value)


def fire(mech, gate, w, k, y: Ode, held, last_event):
    """Broadcast with weight w at step k: (held values, last broadcast step)."""
    held = jax.tree_util.tree_map(lambda new, old: gate.blend(w, new, old), mech.broadcast(y.x, y.v), held)
    return held, gate.blend(w, k, last_event)


def advance(sc, mech, method, t, y: Ode, dt, held, bound, diverged, options, sample=None):
    """One grid step of the continuous states with the divergence freeze.

    Returns (state at t + dt, its error before the freeze, diverged, blew_up): a
    scenario whose advanced state is non-finite or whose error exceeds `bound`
    keeps its last finite state (the step is computed, then discarded by a mask).
    """
    y_next = integrate(sc, mech, method, t, y, dt, held, options, sample=sample)
    return freeze(y_next, y, bound, diverged)


def freeze(y_next: Ode, y: Ode, bound, diverged):
    """The divergence freeze of a grid step from `y` to `y_next`: (state at the
    step's end, its error before the freeze, diverged, blew_up)."""
    e_next = ode_error(y_next)
    finite = jnp.all(jnp.stack([jnp.all(jnp.isfinite(a)) for a in jax.tree_util.tree_leaves(y_next)]))
    # `~(e <= bound)` is also true for a NaN error.
    blew_up = ~diverged & (~finite | ~(e_next <= bound))
    diverged = diverged | blew_up
    y_next = jax.tree_util.tree_map(lambda new, old: jnp.where(diverged, old, new), y_next, y)
    return y_next, e_next, diverged, blew_up


class Start(NamedTuple):
    """What a metric sees at t = 0 (`Metric.init`)."""

    sc: Any
    mech: Any
    ode: Any  # the state at t = 0
    error: Any  # e(0)


class End(NamedTuple):
    """What a metric sees at the end (`Metric.finalize`)."""

    sc: Any
    mech: Any
    ode: Any  # the final state (the last finite one when diverged)
    diverged: Any
    dt: Any
    n_steps: Any  # an int, or traced (the simulator's programs serve every T and dt)
    # The held values at the end: for a diverged scenario those of the step that
    # diverged (a diverged scenario broadcasts no more), with which
    # `metrics.Integration` re-examines that step. None where nobody asks.
    held: Any = None


def initial_carry(sc, mech, gate, metrics, dt, k0, last_event, link=None, method="rk4") -> StepCarry:
    """The carry at t_0: held values are the initial broadcast values; each metric
    starts from `Start`. With a channel `link`, the initial values are those sent
    at t = 0 (measured, quantised), held by everybody. An error-controlled
    `method` proposes the whole grid step dt as its first sub-step."""
    carry = _initial_carry(sc, mech, gate, metrics, dt, k0, last_event, link)
    if _methods.get(method).adaptive:
        carry = carry._replace(substep=jnp.asarray(dt, sc.dtype))
    return carry


def _initial_carry(sc, mech, gate, metrics, dt, k0, last_event, link=None) -> StepCarry:
    y = initial_ode(sc, mech)
    start = Start(sc, mech, y, ode_error(y))
    sc = sc.at_step(k0, dt)
    if link is not None:
        plan, params = link
        sample = _channel.Sample(*_channel.noise(plan, params, k0, sc.n_agents, sc.dtype), None)
        held = _channel.sent(plan, params, mech, sample, sc.x, sc.v)
        state = _channel.initial_state(plan, params, sc, mech, held)
        sample = _channel.sample(plan, params, state, k0, 1, sc.n_agents, sc.dtype)
        return StepCarry(
            step=k0, ode=y, held=held, last_event=last_event, diverged=jnp.zeros((), bool),
            ahead=gate_value(sc, mech, gate, dt, k0, y, held, last_event, sample),
            metrics=tuple(m.init(start) for m in metrics), channel=state,
        )
    held = mech.broadcast(sc.x, sc.v)
    return StepCarry(
        step=k0,
        ode=y,
        held=held,
        last_event=last_event,
        diverged=jnp.zeros((), bool),
        ahead=gate_value(sc, mech, gate, dt, k0, y, held, last_event),
        metrics=tuple(m.init(start) for m in metrics),
    )


def grid_step(sc, mech, gate, metrics, dt, bound, method, options: ExecutionOptions, carry: StepCarry,
              link=None):
    """One grid step t_k -> t_{k+1}; returns the new carry and the gate's weights at t_k.

    `link`: (`channel.LinkPlan`, `channel.Link`) of an imperfect channel (exact gate
    only), or None.
    """
    k, y = carry.step, carry.ode
    t = k * dt
    switching = sc
    sc = switching.at_step(k, dt)  # the graph active on [t_k, t_{k+1})
    trigger_view = control_view = None
    if link is not None:
        plan, params = link
        trigger_view = _channel.sample(plan, params, carry.channel, k, 1, sc.n_agents, sc.dtype)
    if options.trigger_ahead:
        w = carry.ahead
    else:
        w = gate_value(sc, mech, gate, dt, k, y, carry.held, carry.last_event, trigger_view)
    if mech.initial_broadcast:
        w = gate.force(w, k == 0)
    w = gate.stop(w, carry.diverged)

    if link is None:
        held, last_event = fire(mech, gate, w, k, y, carry.held, carry.last_event)
        state = None
    else:
        held, last_event, state = _channel.fire(plan, params, mech, w, k, y, trigger_view, carry.held,
                                                carry.last_event, carry.channel)
        control_view = trigger_view._replace(
            received=_channel.delivered_at(plan, state, k - params.delay_steps))
    method = _methods.get(method)
    unresolved = substep = None
    if method.adaptive:
        if carry.substep is None:
            raise ValueError(f"method {method.name!r} needs the carry of initial_carry(..., method=...)")
        solved = integrate_substeps(sc, mech, method, t, y, dt, held, carry.substep, method.max_substeps,
                                    ~carry.diverged, sample=control_view)
        y_next, e_next, diverged, blew_up = freeze(solved.y, y, bound, carry.diverged)
        unresolved, substep = solved.unresolved, solved.h_next
    else:
        y_next, e_next, diverged, blew_up = advance(sc, mech, method, t, y, dt, held, bound, carry.diverged,
                                                    options, control_view)
    if options.trigger_ahead:
        ahead_view = None
        if link is not None:
            ahead_view = _channel.sample(plan, params, state, k + 1, 1, sc.n_agents, sc.dtype)
        ahead = gate_value(switching.at_step(k + 1, dt), mech, gate, dt, k + 1, y_next, held, last_event,
                           ahead_view)
    else:
        ahead = carry.ahead
    lost = delay_steps = None
    if link is not None:
        lost, delay_steps = state.lost != carry.channel.lost, params.delay_steps
    info = StepInfo(k=k, fire=w, last_event=carry.last_event, ode=y_next, error=e_next,
                    diverged=diverged, blew_up=blew_up, unresolved=unresolved, lost=lost,
                    delay_steps=delay_steps)
    states = tuple(m.update(s, info) for m, s in zip(metrics, carry.metrics))
    new = StepCarry(step=k + 1, ode=y_next, held=held, last_event=last_event, diverged=diverged,
                    ahead=ahead, metrics=states, channel=state, substep=substep)
    return new, w
