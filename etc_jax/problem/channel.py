"""Imperfect communication on the grid: delay, dropout, quantisation, measurement noise.

Semantics (README, "Imperfect channels"). Every agent knows its own last broadcast
at once (`held`, the "own" value) but its neighbours' only as they arrived (the
"received" values, `Snapshot.received`); mechanisms apply the Laplacian to the two
through `Scenario.apply_laplacian(own, received)`. On the grid t_k = k dt:

- Delay tau = D dt: what agent j broadcasts at step s reaches its neighbours at
  step s + D. The triggers at t_k see the broadcasts of steps <= k - 1 - D, the
  control over [t_k, t_{k+1}) those of steps <= k - D; before that the t = 0
  broadcast. D = 0 is the ideal channel.
- Dropout p: each broadcast after t = 0 is lost for every receiver with
  probability p; the sender's own held value updates anyway. `lost` counts them.
- Quantisation Delta: what is sent and held (by sender and receivers) is
  Delta round(value / Delta) (ties to even), for every broadcast value.
- Noise sigma: at each grid time every agent measures its own position and
  velocity with additive Gaussian noise of standard deviation sigma, drawn afresh
  at each step and constant within it. A mechanism sees the followers' states only
  through these measurements (its triggers, broadcasts and every term that uses
  the agent's own x_i, v_i); the dynamics f and the tracking error use the true
  states; the leader's state reaches pinned agents exactly.

Random numbers (common random numbers): scenario r of a batch draws from its own
key (`fold_in(key, r)` of the key given to `simulate`, or the r-th of a batch of
keys); step k uses `fold_in(key_r, k)`, from which the dropout uniforms u(k, i)
(stream 0, shape (N,)) and the noise (stream 1, shape (2, N): position, velocity)
are drawn. Every mechanism on the same scenario and key meets the same channel,
whatever the chunking or device count, and a dropout p' > p loses a superset of
the broadcasts that p loses.

Trade-offs taken:
- The delayed broadcasts are a ring buffer of the last max(D) + 1 "delivered"
  values (what receivers would hold with no delay), read and written with one-hot
  masks rather than dynamic indices: every operation stays elementwise over the
  batch (`etc_jax.execution._batch_last`), at O(max(D) N) per step.
- The PRNG primitives have no batch-last rule, so they run through `jax.vmap`
  inside the batch-last program (correct, somewhat slower); only a channel that
  draws (dropout or noise > 0 somewhere in the batch) contains them.
- What the channel does is decided once per call from the concrete parameters
  (`LinkPlan`, static): a batch where no scenario drops, say, draws no uniforms.
"""

from __future__ import annotations

from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from ..core._pytree import check_numeric, concrete, pytree_dataclass
from ..core.checks import whole_steps
from .keys import scenario_keys

__all__ = ["Channel", "LinkPlan", "Link", "Sample", "ChannelState", "prepare", "FIELDS"]

# The channel's parameters, in the order tables and configs list them.
FIELDS = ("delay", "dropout", "quantisation", "noise")


@pytree_dataclass(kw_only=True)
class Channel:
    """What the network does to broadcasts and measurements; every effect off by default.

    delay: seconds, a multiple of the grid step dt (>= 0). dropout: probability in
    [0, 1] that a broadcast after t = 0 is lost. quantisation: step Delta >= 0 of
    the values sent (0: exact). noise: standard deviation sigma >= 0 of each
    agent's measurement of its own position and velocity. Each field is a number or
    holds one value per scenario (a grid over a channel parameter is a batch axis).
    """

    delay: Any = 0.0
    dropout: Any = 0.0
    quantisation: Any = 0.0
    noise: Any = 0.0

    def __post_init__(self):
        check_numeric(self)
        for name in FIELDS:
            value = getattr(self, name)
            if np.ndim(value) > 1:
                raise ValueError(f"Channel.{name} must be a number or one value per scenario, "
                                 f"got shape {np.shape(value)}")
            v = concrete(value)
            if v is None:
                continue
            v = np.asarray(v, np.float64)
            if not np.all(np.isfinite(v)):
                raise ValueError(f"Channel.{name} must be finite, got {v}")
            if name == "dropout":
                if not np.all((v >= 0) & (v <= 1)):
                    raise ValueError(f"Channel.dropout must be a probability in [0, 1], got {v}")
            elif not np.all(v >= 0):
                raise ValueError(f"Channel.{name} must be nonnegative, got {v}")

    def batch_size(self) -> int | None:
        sizes = {name: np.shape(getattr(self, name))[0] for name in FIELDS
                 if np.ndim(getattr(self, name)) == 1}
        if len(set(sizes.values())) > 1:
            detail = ", ".join(f"{k} has {b}" for k, b in sizes.items())
            raise ValueError(f"Channel: parameter batch sizes differ: {detail}")
        return next(iter(sizes.values())) if sizes else None


class LinkPlan(NamedTuple):
    """What the channel of a call does (static, hashable): ring buffer length
    max(D) + 1, and which effects are on for some scenario of the batch."""

    slots: int
    dropout: bool
    quantisation: bool
    noise: bool


class Link(NamedTuple):
    """One scenario's channel parameters (pytree leaves; batch axis first outside)."""

    delay_steps: Any  # () int32, D
    dropout: Any
    quantisation: Any
    noise: Any
    key: Any  # (2,) uint32 key data of this scenario's key


class Sample(NamedTuple):
    """What an agent's mechanism sees at one grid step besides the true state:
    its measurement noise (None: exact) and the received values."""

    noise_x: Any
    noise_v: Any
    received: Any


class ChannelState(NamedTuple):
    """The channel's part of the step carry."""

    delivered: Any  # what receivers would hold with no delay (held-like pytree of (N,))
    history: Any  # delivered of the last `slots` steps, leaves (slots, N); () when slots == 1
    lost: Any  # (N,) int32 broadcasts lost per agent


def prepare(channel, key, dt, n_steps, batch, dtype):
    """(plan, links with a leading batch axis of `batch`) for `simulate`, or (None, None).

    Checks, before anything is compiled: delay a multiple of dt, a key when the
    channel draws. Scenario r's key is `fold_in(key, r)` for one key, or `key[r]`
    for a batch of keys. A delay of n_steps or more steps is the same as n_steps
    (nothing after t = 0 arrives within the horizon) and is stored as that.
    """
    if channel is None:
        return None, None
    if not isinstance(channel, Channel):
        raise ValueError(f"channel must be an etc_jax.Channel or None, got {type(channel).__name__}")
    size = channel.batch_size()
    if size is not None and size != batch:
        raise ValueError(f"the channel parameters have {size} values but the batch has {batch} scenarios")
    values = {name: concrete(getattr(channel, name)) for name in FIELDS}
    if values["delay"] is None:
        raise ValueError("Channel.delay must be concrete (not traced): it sets the ring buffer's length")
    steps, whole = whole_steps(values["delay"], dt)
    delay = np.asarray(values["delay"], np.float64)
    off = ~whole
    if np.any(off):
        bad = delay[off] if delay.ndim else delay
        raise ValueError(f"Channel.delay must be a multiple of the step dt = {dt}, got {bad}")
    steps = np.minimum(steps, n_steps)
    # A traced parameter counts as on (its values are unknown here).
    flags = {name: values[name] is None or bool(np.any(np.asarray(values[name]) > 0))
             for name in ("dropout", "quantisation", "noise")}
    plan = LinkPlan(slots=int(np.max(steps)) + 1, **flags)
    if plan.dropout or plan.noise:
        if key is None:
            raise ValueError("key is required when the channel draws random numbers (dropout or noise > 0): "
                             "pass key=jax.random.key(seed)")
        keys = scenario_keys(key, batch)
    else:
        keys = jnp.zeros((batch, 2), jnp.uint32)
    per = lambda a, dt_: jnp.broadcast_to(jnp.asarray(a, dt_), (batch,))  # noqa: E731
    links = Link(
        delay_steps=per(steps.astype(np.int32), jnp.int32),
        dropout=per(channel.dropout, dtype),
        quantisation=per(channel.quantisation, dtype),
        noise=per(channel.noise, dtype),
        key=keys,
    )
    return plan, links


def _draws(link: Link, k, n, dtype):
    """(u (N,), z (2, N)): step k's dropout uniforms and standard normal noise."""
    step_key = jax.random.fold_in(jax.random.wrap_key_data(link.key), k)
    u = jax.random.uniform(jax.random.fold_in(step_key, 0), (n,), dtype)
    z = jax.random.normal(jax.random.fold_in(step_key, 1), (2, n), dtype)
    return u, z


def noise(plan, link, k, n, dtype):
    """(noise_x, noise_v) of step k, or (None, None) without noise."""
    if not plan.noise:
        return None, None
    _, z = _draws(link, k, n, dtype)
    return link.noise * z[0], link.noise * z[1]


def measured(sample: Sample | None, x, v):
    """The agents' measurements of their own position and velocity."""
    if sample is None or sample.noise_x is None:
        return x, v
    return x + sample.noise_x, v + sample.noise_v


def quantised(plan, link, values):
    """Delta round(value / Delta) for every leaf (the value itself where Delta = 0)."""
    if not plan.quantisation:
        return values
    q = link.quantisation
    safe = jnp.where(q > 0, q, 1)
    return jax.tree_util.tree_map(lambda a: jnp.where(q > 0, safe * jnp.round(a / safe), a), values)


def _one_hot(plan, j):
    return jnp.arange(plan.slots) == jnp.remainder(j, plan.slots)


def delivered_at(plan, state: ChannelState, j):
    """What receivers hold of the broadcasts of steps <= j (j may be negative:
    the t = 0 broadcast), from the ring buffer."""
    if plan.slots == 1:
        return state.delivered
    hot = _one_hot(plan, j)
    return jax.tree_util.tree_map(
        lambda h: jnp.sum(jnp.where(hot[:, None], h, jnp.zeros_like(h)), axis=0), state.history)


def initial_state(plan, link, sc, mech, sent0) -> ChannelState:
    """Before t = 0 every receiver holds the t = 0 broadcast `sent0`."""
    history = ()
    if plan.slots > 1:
        history = jax.tree_util.tree_map(lambda a: jnp.broadcast_to(a, (plan.slots,) + a.shape), sent0)
    return ChannelState(delivered=sent0, history=history, lost=jnp.zeros(sc.x.shape, jnp.int32))


def sample(plan, link, state: ChannelState, k, lag, n, dtype) -> Sample:
    """Step k's view: its noise, and the received values of steps <= k - lag - D
    (lag 1 for the triggers at t_k, 0 for the control over [t_k, t_k+1))."""
    nx, nv = noise(plan, link, k, n, dtype)
    return Sample(nx, nv, delivered_at(plan, state, k - lag - link.delay_steps))


def sent(plan, link, mech, sample_: Sample | None, x, v):
    """What an agent broadcasts: its (quantised) measurement's broadcast values."""
    return quantised(plan, link, mech.broadcast(*measured(sample_, x, v)))


def fire(plan, link, mech, w, k, y, sample_: Sample, held, last_event, state: ChannelState):
    """Broadcast where the mask w is set at step k, through the channel.

    The sender's own held value always updates; what receivers hold updates only
    where the broadcast is not lost. Returns (held, last_event, channel state).
    """
    values = sent(plan, link, mech, sample_, y.x, y.v)
    held = jax.tree_util.tree_map(lambda new, old: jnp.where(w, new, old), values, held)
    last_event = jnp.where(w, k, last_event)
    if plan.dropout:
        u, _ = _draws(link, k, y.x.shape[-1], y.x.dtype)
        lost = w & (k > 0) & (u < link.dropout)
    else:
        lost = jnp.zeros_like(w)
    arrives = w & ~lost
    delivered = jax.tree_util.tree_map(lambda new, old: jnp.where(arrives, new, old), values, state.delivered)
    history = state.history
    if plan.slots > 1:
        hot = _one_hot(plan, k)
        history = jax.tree_util.tree_map(lambda h, d: jnp.where(hot[:, None], d[None], h), history, delivered)
    return held, last_event, ChannelState(delivered, history, state.lost + lost.astype(jnp.int32))

