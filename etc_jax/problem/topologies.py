"""Random follower topologies, drawn in JAX from `jax.random` keys, batched.

Families (`FAMILIES`) and what their parameter `p` means:

    erdos_renyi   each pair linked with probability p
    geometric     agents uniform in the unit square, linked within distance p
    small_world   ring lattice, each agent linked to its `neighbours` nearest
                  (neighbours / 2 on each side), every edge rewired with probability p
                  (Watts-Strogatz; a rewired edge landing on a self-loop or an
                  existing edge is dropped)
    ring, path    the cycle and the path 1 - 2 - ... - N
    star          agent 1 linked to every other agent
    random_tree   random recursive tree (agent i + 1 attaches to a uniform earlier
                  agent), labels shuffled

Every undirected graph is made connected: `REDRAWS` candidates are drawn and the first
connected one is kept; if none is, the last candidate is repaired by linking each
other component's lowest-numbered agent to a random agent of agent 1's component.
Both facts are returned (`redraws`, `repaired`) so that tables can record them.
Edge weights are uniform in `weights`; `informed` followers, chosen uniformly,
are linked to the leader with weights uniform in `leader_weight`.

A family of one's own is a builder function named by import path
("my_module:my_builder", e.g. ``[[topology]] family = ...`` in a sweep config).
Its contract:

    my_builder(key, n_agents, p, neighbours) -> (N, N) adjacency

`key` is a `jax.random` key, the builder's only source of randomness; `n_agents`
and `neighbours` are Python ints, `p` is the config's `p` (a traced scalar). It runs traced (under
`jit` and `vmap`), so it is written in `jax.numpy` without Python branches on
traced values. Entries > 0 are edges; the graph is made undirected (A or A^T)
and the diagonal ignored. Everything else is as for the built-in families:
`REDRAWS` candidates (one key each, split from the topology's key), the first
connected one kept or the last repaired, then edge weights, informed agents and
leader weights.

Directed graphs (`directed=True`, the random families `DIRECTED_FAMILIES`): a
link j -> i (agent i receives from j, L_ij = -w_ij) is drawn per ordered pair:

    erdos_renyi   each ordered pair (i, j), i != j, with probability p
    geometric     each ordered pair within distance p, with probability 1/2
                  (`DIRECTED_KEEP`): a pair is two-way, one-way or unlinked
                  with probabilities 1/4, 1/2, 1/4
    small_world   the ring lattice as ordered pairs (i receives from its
                  `neighbours` nearest), each pair's source rewired to a uniform
                  agent with probability p (self-loops and repeats dropped)
    random_tree   the random recursive tree with its first agent placed at the
                  first informed agent and every link pointing away from it (the
                  child receives from its parent): a random spanning arborescence
                  rooted at an informed agent, the minimal graph that meets the
                  requirement below, so it is never redrawn or repaired

and each edge weight is drawn per ordered pair. The requirement is that every
follower is reachable from the leader (leader -> informed agents, then along the
links): the first of `REDRAWS` candidates that satisfies it is kept; if none
does, the last is repaired by adding, as often as needed, a link from a random
reached agent to the lowest-numbered unreached one (`redraws`, `repaired` as
above). The informed agents are drawn first, since reachability depends on them.
"""

from __future__ import annotations

import functools
import math
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from ..core import plugins
from ..core.registry import Registry

__all__ = ["FAMILIES", "DIRECTED_FAMILIES", "BUILDERS", "DIRECTED_BUILDERS", "REDRAWS", "Topology", "random_topology",
           "random_topologies", "is_connected", "reached_from_leader", "check_builder",
           "prefers_edge_list", "edge_list_width", "EDGE_LIST_MIN_AGENTS", "EDGE_LIST_MAX_DENSITY"]

# Families whose parameter p matters; the others ignore it.
USES_P = ("erdos_renyi", "geometric", "small_world")
# Candidates drawn before falling back to repairing a disconnected graph.
REDRAWS = 8
# Directed geometric graphs: probability of each direction of a pair within range.
DIRECTED_KEEP = 0.5

# When a sweep simulates its random graphs as edge lists (`Scenario.with_edge_list`)
# instead of dense Laplacians: from EDGE_LIST_MIN_AGENTS agents on, and only if the
# largest degree D of the chunk is at most N / EDGE_LIST_MAX_DENSITY. Measured with
# one graph per scenario (as in a sweep), B = 256, float32, on the Monte Carlo's
# small worlds (D ~ 7, 8 slots) and random trees (12-16 slots), five rules, T = 1-2 s
# (`python -m benchmarks.mc_profile`; README, "Large networks"): the dense path,
# whose per-scenario products are loops over written-out blocks and whose RK4
# stages are a loop up to 64 agents (`ExecutionOptions.stage_loop_max_agents`),
# is faster in 6 of 10 cases at N = 50 (up to 2.7x), within 6 % in 2 and slower
# in 2 (the exponential rule, 1.2-1.3x), faster in 7 of 8 at N = 64, and the edge
# list also pays its spectral estimate on the host (0.7-1 s per chunk); at N = 100
# the edge list wins on small worlds (1.3-1.7x) and is about even on trees.
# `python -m benchmarks.perf --only sparse` (its crossover rows, rings with chords
# and Erdos-Renyi graphs) agrees: dense ahead by 1.3-2.2x at N = 16-64, the edge
# list ahead at 128. (Before the dense product became a loop, the edge list won
# from N ~ 16-32.)
EDGE_LIST_MIN_AGENTS = 65
EDGE_LIST_MAX_DENSITY = 2


def prefers_edge_list(n_agents: int, max_degree: int) -> bool:
    """Whether random graphs of `n_agents` with largest degree `max_degree` run
    faster as edge lists than as dense Laplacians (the measured rule above)."""
    return n_agents >= EDGE_LIST_MIN_AGENTS and max_degree * EDGE_LIST_MAX_DENSITY <= n_agents


def edge_list_width(max_degree: int) -> int:
    """The neighbour slots a sweep gives an edge list of largest degree `max_degree`:
    the smallest of 1, 2, 3, 4, 6, 8, 12, 16, 24, 32, ... (2^k and 3 2^(k-1)) that
    holds it. Rounded so that chunks of other graphs of a size mostly keep one shape
    (one compiled program), but by at most 1.5x: every slot is a gather in every
    Laplacian product, and on the Monte Carlo's 50-agent random trees (D = 11)
    16 slots ran 1.17x slower than 12 (README, "Large networks")."""
    if max_degree <= 1:
        return 1
    power = 1 << (max_degree - 1).bit_length()  # the power of two >= max_degree
    three = 3 * power // 4
    return three if three >= max_degree else power


class Topology(NamedTuple):
    laplacian: Any  # (N, N)
    pinning: Any  # (N,)
    adjacency: Any  # (N, N) 0/1, the unweighted edges (directed: [i, j] = 1 where i receives from j)
    redraws: Any  # candidates rejected as disconnected before the one kept
    repaired: Any  # True when no candidate was connected and edges were added


def _symmetric(upper_mask):
    m = jnp.triu(upper_mask, 1)
    return (m | m.T).astype(jnp.float32)


# Each builder turns a vector of uniforms into an adjacency matrix; `_UNIFORMS`
# says how many it needs. Trade-off taken: every random number of a topology comes
# from ONE `jax.random.uniform` call, sliced, because on CPU the compile time of
# a threefry call dominates small sweeps (permutations are argsorts of uniforms).


def _erdos_renyi(u, n, p, neighbours):
    return _symmetric(u.reshape(n, n) < p)


def _geometric(u, n, p, neighbours):
    points = u.reshape(n, 2)
    dist2 = jnp.sum((points[:, None, :] - points[None, :, :]) ** 2, axis=-1)
    return _symmetric(dist2 < p**2)


def _lattice_edges(n, neighbours):
    i = jnp.arange(n)
    offsets = jnp.arange(1, max(1, neighbours // 2) + 1)
    src = jnp.repeat(i, offsets.size)
    dst = (src + jnp.tile(offsets, n)) % n
    return src, dst


def _from_edges(n, src, dst):
    adj = jnp.zeros((n, n), jnp.float32).at[src, dst].set(1.0)
    adj = jnp.maximum(adj, adj.T)
    return adj * (1.0 - jnp.eye(n, dtype=jnp.float32))


def _small_world(u, n, p, neighbours):
    src, dst = _lattice_edges(n, neighbours)
    u_rewire, u_target = jnp.split(u, 2)
    target = jnp.minimum(jnp.floor(u_target * n), n - 1).astype(jnp.int32)
    return _from_edges(n, src, jnp.where(u_rewire < p, target, dst))


def _ring(u, n, p, neighbours):
    i = jnp.arange(n)
    return _from_edges(n, i, (i + 1) % n)


def _path(u, n, p, neighbours):
    i = jnp.arange(n - 1)
    return _from_edges(n, i, i + 1)


def _star(u, n, p, neighbours):
    i = jnp.arange(1, n)
    return _from_edges(n, jnp.zeros_like(i), i)


def _random_tree(u, n, p, neighbours):
    u_parent, u_label = u[: n - 1], u[n - 1 :]
    child = jnp.arange(1, n)
    parent = jnp.floor(u_parent * child).astype(jnp.int32)
    label = jnp.argsort(u_label)
    return _from_edges(n, label[child], label[parent])


# The families by name, each an adjacency builder from uniforms; an import path names
# a builder from a key instead (the module docstring), resolved by `BUILDERS.get`.
BUILDERS: Registry = Registry(
    "topology family", "families", callable, "a callable topology builder", "my_graphs:build"
).register_all({
    "erdos_renyi": _erdos_renyi,
    "geometric": _geometric,
    "small_world": _small_world,
    "ring": _ring,
    "path": _path,
    "star": _star,
    "random_tree": _random_tree,
})
FAMILIES = BUILDERS.names()


def _plugin_candidates(family, key, n, p, neighbours):
    """REDRAWS adjacency candidates of a plugin family, made undirected and 0/1."""
    build = BUILDERS.get(family)
    keys = jax.random.split(key, REDRAWS)
    raw = jax.vmap(lambda k: jnp.asarray(build(k, n, p, neighbours)))(keys)
    return jax.vmap(lambda a: _symmetric((a > 0) | (a.T > 0)))(raw)


def check_builder(family, n_agents, p, neighbours):
    """Trace a plugin builder once (no compute) and check what it returns."""
    build = BUILDERS.get(family)
    try:
        out = jax.eval_shape(lambda k: jnp.asarray(build(k, n_agents, p, neighbours)), jax.random.key(0))
    except Exception as err:  # noqa: BLE001 - any failure of user code, reported in one line
        raise ValueError(f"{family!r} failed for {n_agents} agents: {type(err).__name__}: {err}") from None
    if out.shape != (n_agents, n_agents):
        raise ValueError(
            f"{family!r} must return an ({n_agents}, {n_agents}) adjacency for {n_agents} agents, "
            f"got shape {out.shape}"
        )


def _uniforms(family, n, neighbours):
    if plugins.is_import_path(family):
        return 0  # a plugin draws its candidates from keys of its own
    if family == "erdos_renyi":
        return n * n
    if family == "geometric":
        return 2 * n
    if family == "small_world":
        return 2 * n * max(1, neighbours // 2)
    if family == "random_tree":
        return 2 * n - 1
    return 0


def _reach(adj):
    """reach[i, j]: agent j can be reached from agent i (repeated squaring)."""
    n = adj.shape[0]
    reach = ((adj + jnp.eye(n, dtype=adj.dtype)) > 0).astype(jnp.float32)
    for _ in range(max(1, math.ceil(math.log2(max(n, 2))))):
        reach = ((reach @ reach) > 0).astype(jnp.float32)
    return reach > 0


def is_connected(adj):
    return jnp.all(_reach(adj)[0])


def _repair(u, adj):
    """Link each component's lowest agent to a random agent of agent 1's component."""
    n = adj.shape[0]
    reach = _reach(adj)
    label = jnp.argmax(reach, axis=1)  # lowest-numbered agent of each agent's component
    is_root = (label == jnp.arange(n)) & (label != 0)
    anchor = jnp.argmax(jnp.where(label == 0, u, -1.0))
    link = jnp.zeros((n, n), jnp.float32).at[:, anchor].set(is_root.astype(jnp.float32))
    return jnp.maximum(adj, jnp.maximum(link, link.T))


# Directed builders: adjacency[i, j] = 1 where agent i receives from agent j.


def _off_diagonal(n):
    return 1.0 - jnp.eye(n, dtype=jnp.float32)


def _erdos_renyi_directed(u, n, p, neighbours, root):
    return (u.reshape(n, n) < p).astype(jnp.float32) * _off_diagonal(n)


def _geometric_directed(u, n, p, neighbours, root):
    u_points, u_keep = u[: 2 * n], u[2 * n:]
    points = u_points.reshape(n, 2)
    dist2 = jnp.sum((points[:, None, :] - points[None, :, :]) ** 2, axis=-1)
    keep = u_keep.reshape(n, n) < DIRECTED_KEEP
    return ((dist2 < p**2) & keep).astype(jnp.float32) * _off_diagonal(n)


def _small_world_directed(u, n, p, neighbours, root):
    src, dst = _lattice_edges(n, neighbours)
    # Both orientations of each lattice edge: receiver, source.
    receiver, source = jnp.concatenate([src, dst]), jnp.concatenate([dst, src])
    u_rewire, u_target = jnp.split(u, 2)
    target = jnp.minimum(jnp.floor(u_target * n), n - 1).astype(jnp.int32)
    source = jnp.where(u_rewire < p, target, source)
    adj = jnp.zeros((n, n), jnp.float32).at[receiver, source].set(1.0)
    return adj * _off_diagonal(n)


def _random_tree_directed(u, n, p, neighbours, root):
    u_parent, u_label = u[: n - 1], u[n - 1:]
    child = jnp.arange(1, n)
    parent = jnp.floor(u_parent * child).astype(jnp.int32)
    label = jnp.argsort(u_label)
    # Swap labels so that the tree's first agent (every agent's ancestor) is `root`.
    at = jnp.argmax(label == root)
    label = label.at[at].set(label[0]).at[0].set(root)
    return jnp.zeros((n, n), jnp.float32).at[label[child], label[parent]].set(1.0)


DIRECTED_BUILDERS: Registry = Registry(
    "directed topology family", "families", callable, "a callable topology builder", "my_graphs:build"
).register_all({
    "erdos_renyi": _erdos_renyi_directed,
    "geometric": _geometric_directed,
    "small_world": _small_world_directed,
    "random_tree": _random_tree_directed,
})
# Families that can be drawn directed.
DIRECTED_FAMILIES = DIRECTED_BUILDERS.names()


def _directed_uniforms(family, n, neighbours):
    if family == "erdos_renyi":
        return n * n
    if family == "geometric":
        return 2 * n + n * n
    if family == "small_world":
        return 4 * n * max(1, neighbours // 2)
    return 2 * n - 1  # random_tree


def reached_from_leader(adj, pinned):
    """(N,) bool: agents reachable from the leader in a directed adjacency
    (adj[i, j] = 1: i receives from j), the leader linked to the `pinned` agents."""
    reach = _reach(adj.T)  # reach[s, t]: information from s arrives at t
    return (pinned.astype(jnp.float32) @ reach.astype(jnp.float32)) > 0


def _repair_directed(u, adj, pinned):
    """Link a random reached agent to the lowest-numbered unreached one until every
    agent is reached (each round reaches at least one more: at most N rounds)."""
    n = adj.shape[0]

    def round_(i, adj):
        reached = reached_from_leader(adj, pinned)
        target = jnp.argmax(~reached)
        source = jnp.argmax(jnp.where(reached, u[i], -1.0))
        return jnp.where(jnp.all(reached), adj, adj.at[target, source].set(1.0))

    return jax.lax.fori_loop(0, n, round_, adj)


def _random_digraph(key, family, n, p, neighbours, weights, informed, leader_weight) -> Topology:
    per_candidate = _directed_uniforms(family, n, neighbours)
    sizes = [REDRAWS * per_candidate, n * n, n * n, n, informed]
    u = jax.random.uniform(key, (sum(sizes),), jnp.float32)
    u_graph, u_repair, u_weight, u_informed, u_leader = jnp.split(u, np.cumsum(sizes)[:-1])

    chosen_agents = jnp.argsort(u_informed)[:informed]
    leader_w = leader_weight[0] + (leader_weight[1] - leader_weight[0]) * u_leader
    pinning = jnp.zeros((n,), jnp.float32).at[chosen_agents].set(leader_w)
    pinned = pinning > 0

    build = DIRECTED_BUILDERS.get(family)
    root = chosen_agents[0]
    candidates = jax.vmap(lambda v: build(v, n, p, neighbours, root))(u_graph.reshape(REDRAWS, per_candidate))
    reachable = jax.vmap(lambda a: jnp.all(reached_from_leader(a, pinned)))(candidates)
    any_reachable = jnp.any(reachable)
    first = jnp.argmax(reachable)  # 0 when none is
    adj = candidates[jnp.where(any_reachable, first, REDRAWS - 1)]
    adj = jnp.where(any_reachable, adj, _repair_directed(u_repair.reshape(n, n), adj, pinned))

    w = weights[0] + (weights[1] - weights[0]) * u_weight.reshape(n, n)
    weighted = adj * w
    laplacian = jnp.diag(weighted.sum(axis=1)) - weighted
    return Topology(laplacian, pinning, adj, jnp.where(any_reachable, first, REDRAWS), ~any_reachable)


@functools.partial(jax.jit, static_argnames=("family", "n_agents", "informed", "neighbours",
                                             "directed"))
def random_topology(key, family: str, n_agents: int, *, p=0.5, neighbours: int = 4,
                    weights=(1.0, 1.0), informed: int = 1, leader_weight=(1.0, 1.0),
                    directed: bool = False) -> Topology:
    """One random connected topology of `family` with `n_agents` followers; with
    `directed`, a digraph in which every follower is reachable from the leader."""
    n = n_agents
    if directed:
        if family not in DIRECTED_FAMILIES:
            raise ValueError(f"directed=True is for the families {DIRECTED_FAMILIES}, not {family!r}")
        return _random_digraph(key, family, n, p, neighbours, weights, informed, leader_weight)
    per_candidate = _uniforms(family, n, neighbours)
    sizes = [REDRAWS * per_candidate, n, n * n, n, informed]
    u = jax.random.uniform(key, (sum(sizes),), jnp.float32)
    u_graph, u_repair, u_weight, u_informed, u_leader = jnp.split(u, np.cumsum(sizes)[:-1])

    if plugins.is_import_path(family):
        # Keys of their own, so that the built-in families' streams stay as they were.
        candidates = _plugin_candidates(family, jax.random.fold_in(key, 1), n, p, neighbours)
    else:
        build = BUILDERS.get(family)
        candidates = jax.vmap(lambda v: build(v, n, p, neighbours))(u_graph.reshape(REDRAWS, per_candidate))
    connected = jax.vmap(is_connected)(candidates)
    any_connected = jnp.any(connected)
    first = jnp.argmax(connected)  # 0 when none is connected
    chosen = jnp.where(any_connected, first, REDRAWS - 1)
    adj = candidates[chosen]
    adj = jnp.where(any_connected, adj, _repair(u_repair, adj))

    w = jnp.triu(weights[0] + (weights[1] - weights[0]) * u_weight.reshape(n, n), 1)
    weighted = adj * (w + w.T)
    laplacian = jnp.diag(weighted.sum(axis=1)) - weighted

    chosen_agents = jnp.argsort(u_informed)[:informed]
    leader_w = leader_weight[0] + (leader_weight[1] - leader_weight[0]) * u_leader
    pinning = jnp.zeros((n,), jnp.float32).at[chosen_agents].set(leader_w)
    return Topology(laplacian, pinning, adj, jnp.where(any_connected, first, REDRAWS), ~any_connected)


def random_topologies(keys, family: str, n_agents: int, *, p=0.5, neighbours: int = 4,
                      weights=(1.0, 1.0), informed: int = 1, leader_weight=(1.0, 1.0),
                      directed: bool = False) -> Topology:
    """A batch of random topologies, one per key (vmap of `random_topology`)."""
    return jax.vmap(
        lambda k: random_topology(k, family, n_agents, p=p, neighbours=neighbours, weights=weights,
                                  informed=informed, leader_weight=leader_weight, directed=directed)
    )(keys)
