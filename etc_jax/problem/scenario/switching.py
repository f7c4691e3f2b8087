"""Switching topologies: the K graphs of a scenario and which one is active at each step."""

from __future__ import annotations

from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from ...core._pytree import concrete, pytree_dataclass, static_field
from ...core.checks import whole_steps

__all__ = ["Switching", "SWITCHING_ORDERS", "SWITCHING_STREAM", "cycle_words"]


SWITCHING_ORDERS = ("cyclic", "random")
# The stream of the key a random switching order draws from (fold_in(key_r, this)),
# apart from the channel's per-step streams fold_in(key_r, k), k < 2^31 - 1.
SWITCHING_STREAM = 2**31 - 1


def _mix32(x):
    """A 32-bit integer hash (Wellons' "lowbias32": xor-shifts and two odd multipliers)."""
    x = x ^ (x >> 16)
    x = x * jnp.uint32(0x7FEB352D)
    x = x ^ (x >> 15)
    x = x * jnp.uint32(0x846CA68B)
    return x ^ (x >> 16)


def cycle_words(key, cycle, n):
    """The K = n random words of one cycle of a random switching order: from the
    scenario's (2,) uint32 key data (k0, k1) and the cycle c (uint32), word j is
    mix(mix(mix(c ^ k0) ^ k1 ^ (j * 0x9E3779B9))), mix = `_mix32`, in uint32
    arithmetic (wrapping). A counter-based hash instead of `jax.random` inside the
    step: it is elementwise integer work, so the batch-last evaluator keeps it
    (jax.random's key primitives would go through `jax.vmap` at every step). At
    N = 6, B = 256 on a loaded 2-core machine a random order ran in 2.2 times the
    fixed graph's time with jax.random (one run), 1.26 times with the hash (best
    of 5, interleaved; the cyclic order 1.07 times).
    The key itself is a `jax.random` draw (`from_arrays`)."""
    j = jnp.arange(n, dtype=jnp.uint32)
    seed = _mix32(_mix32(cycle ^ key[0]) ^ key[1] ^ (j * jnp.uint32(0x9E3779B9)))
    return _mix32(seed)


@pytree_dataclass
class Switching:
    """The K graphs of a switching scenario and when each is active.

    `laplacians` and `pinnings`: tuples of K arrays, graph j's Laplacian ((N, N), or
    (B, N, N) in a batch; or K `EdgeLaplacian`s of one width) and pinning ((N,) or
    (B, N)); K is part of the pytree's structure, so a batch holds one K. `dwell`
    (seconds, () or (B,)): graph changes happen at t = m dwell, m = 1, 2, ...; the
    interval [m dwell, (m + 1) dwell) is dwell interval m. `order` (static):
    "cyclic" runs graph m mod K in interval m; "random" cuts the intervals into
    cycles of K and runs, in cycle c, the K graphs in the order of a permutation
    drawn from `key` ((2,) or (B, 2) uint32 key data) and c (`cycle_words`), so that
    every graph is active once per cycle in either order.
    """

    laplacians: tuple
    pinnings: tuple
    dwell: Any
    key: Any
    order: str = static_field("cyclic")

    @property
    def n_graphs(self) -> int:
        return len(self.laplacians)

    def index(self, k, dt):
        """The active graph's index (int32) at grid step k of step dt (one scenario).

        Masks and integer arithmetic only, no Python branch on k: dwell interval
        m = k // (dwell / dt), then graph m mod K (cyclic) or the graph at position
        m mod K of cycle m // K's permutation (random). A permutation of K graphs is
        the ranks of K random words (`cycle_words`; ties, rare, broken by the graph's
        index), which is elementwise work (no sort) under the batch-last evaluator.
        """
        n = self.n_graphs
        steps = jnp.maximum(jnp.round(self.dwell / dt).astype(jnp.int32), 1)
        m = jnp.asarray(k).astype(jnp.int32) // steps
        position = m % n
        if self.order == "cyclic":
            return position
        words = cycle_words(self.key, (m // n).astype(jnp.uint32), n)
        j = jnp.arange(n)
        before = (words[None, :] < words[:, None]) | ((words[None, :] == words[:, None]) & (j[None, :] < j[:, None]))
        rank = jnp.sum(before.astype(jnp.int32), axis=1)  # graph j runs at position rank[j]
        return jnp.sum(jnp.where(rank == position, j, 0))

    def select(self, index):
        """(Laplacian, pinning) of graph `index`: a chain of masks over the K graphs."""
        lap, pin = self.laplacians[0], self.pinnings[0]
        for j in range(1, self.n_graphs):
            chosen = index == j
            lap = jax.tree_util.tree_map(lambda new, old: jnp.where(chosen, new, old), self.laplacians[j], lap)
            pin = jnp.where(chosen, self.pinnings[j], pin)
        return lap, pin

    def check_step(self, dt):
        """A ValueError naming `dwell` unless every dwell time is a positive multiple of dt."""
        dwell = concrete(self.dwell)
        if dwell is None:
            return
        # The one rule of `etc_jax.core.checks.whole_steps` (a float32 dwell time: 8 epsilons).
        steps, whole = whole_steps(dwell, dt)
        bad = ~whole | (steps < 1)
        if np.any(bad):
            value = float(np.asarray(dwell).reshape(-1)[int(np.argmax(np.asarray(bad).reshape(-1)))])
            raise ValueError(f"dwell = {value:g} is not a positive multiple of dt = {dt:g} (graphs switch "
                             "at grid times only)")

