"""The edge-list Laplacian (`EdgeLaplacian`): its checks, and the packing of edges into it."""

from __future__ import annotations

from typing import Any

import jax.numpy as jnp
import numpy as np
from jax import lax

from ...core._pytree import pytree_dataclass, static_field
from .checks import first_unreached

__all__ = ["EdgeLaplacian", "check_edges", "edge_list_of", "neighbour_lists"]


@pytree_dataclass
class EdgeLaplacian:
    """A weighted Laplacian as a padded neighbour list (the sparse representation).

    Row i of `neighbours` lists the agents j that agent i receives from (each
    neighbour of an undirected edge once per direction), in increasing order, and
    row i of `weights` their weights w_ij = -L_ij > 0; rows shorter than the largest
    in-degree D are padded with agent i itself and weight 0. `diagonal` holds L_ii =
    sum_j w_ij. Shapes: neighbours and weights (N, D) or (B, N, D), diagonal (N,) or
    (B, N). `directed` (static) says whether L may be asymmetric.

    Trade-off taken: a padded list makes applying L a gather of N x D values and a
    sum over the padded axis, elementwise over a batch held in the last axis; a
    list of edges with a scatter-add would waste no slots on padding, but XLA:CPU's
    scatter is serial. Padding costs D / mean degree (about 3 for Erdos-Renyi graphs
    of mean degree 6 at N = 16384).
    """

    neighbours: Any
    weights: Any
    diagonal: Any
    directed: bool = static_field(False)

    @property
    def n_agents(self) -> int:
        return self.diagonal.shape[-1]

    @property
    def max_degree(self) -> int:
        return self.neighbours.shape[-1]

    def apply(self, own, received):
        """L_ii own_i - sum_j w_ij received_j, one scenario (N,) at a time.

        One gather per padded slot d (received[neighbours[:, d]], N values), summed
        in slot order, i.e. in increasing neighbour order. Trade-off taken: one
        gather of all N x D values and a sum over the padded axis is one operation
        instead of D, but under the batch-last evaluator (a row of B values per
        index) it was measured ~36 times slower at N = 4096, D = 17, B = 256.
        """
        dims = lax.GatherDimensionNumbers(offset_dims=(), collapsed_slice_dims=(0,), start_index_map=(0,))
        out = self.diagonal * own
        for d in range(self.max_degree):
            # Indices are in range by construction (no bounds handling needed).
            neighbour = lax.gather(received, self.neighbours[:, d, None], dims, slice_sizes=(1,),
                                   mode=lax.GatherScatterMode.PROMISE_IN_BOUNDS)
            out = out - self.weights[:, d] * neighbour
        return out

    def dense(self):
        """The N x N Laplacian (for tests and small graphs; never used by the simulator)."""
        lead = self.diagonal.shape[:-1]
        n = self.n_agents
        flat = np.asarray(self.neighbours).reshape((-1,) + self.neighbours.shape[-2:])
        w = np.asarray(self.weights, np.float64).reshape(flat.shape)
        out = np.zeros((flat.shape[0], n, n))
        rows = np.broadcast_to(np.arange(n)[:, None], flat.shape[1:])
        for b in range(flat.shape[0]):
            np.add.at(out[b], (rows, flat[b]), -w[b])
        out += np.einsum("bi,ij->bij", np.asarray(self.diagonal, np.float64).reshape(-1, n), np.eye(n))
        return out.reshape(lead + (n, n))


def check_edges(edges, weights, pinning, *, directed=False, batched=True):
    """Check edge lists (G, E, 2), weights (G, E) and pinning (G, N); raise ValueError.

    Checks, in order: agents in range, no self loops, no duplicate edges, weights
    positive, pinning nonnegative, every follower reached from the leader. Work and
    memory are O(G (N + E)): duplicates by sorting edge keys, reachability by
    scipy's connected components / breadth-first search on a sparse graph holding
    all G graphs as blocks.
    """
    import scipy.sparse as sp
    from scipy.sparse import csgraph

    g, e = edges.shape[:2]
    n = pinning.shape[-1]

    def where(b):
        return f"scenario {b}: " if batched else ""

    out_of_range = (edges < 0) | (edges >= n)
    if out_of_range.any():
        b, row, _ = np.argwhere(out_of_range)[0]
        raise ValueError(f"{where(b)}edges row {row} = {tuple(edges[b, row].tolist())} names an agent "
                         f"outside 0..{n - 1} (agents numbered from 0; N = {n} from pinning)")
    loops = edges[..., 0] == edges[..., 1]
    if loops.any():
        b, row = np.argwhere(loops)[0]
        raise ValueError(f"{where(b)}edges row {row} = {tuple(edges[b, row].tolist())} is a self loop")
    a, c = edges[..., 0], edges[..., 1]
    if not directed:
        a, c = np.minimum(a, c), np.maximum(a, c)
    keys = a * n + c
    order = np.argsort(keys, axis=1, kind="stable")
    sorted_keys = np.take_along_axis(keys, order, axis=1)
    repeated = sorted_keys[:, 1:] == sorted_keys[:, :-1]
    if repeated.any():
        b, k = np.argwhere(repeated)[0]
        first, second = sorted(order[b, k:k + 2].tolist())
        kind = "the same edge" if directed else "the same undirected edge"
        raise ValueError(f"{where(b)}edges rows {first} and {second} are {kind} "
                         f"{tuple(edges[b, second].tolist())}: give each edge once")
    nonpositive = ~(weights > 0)
    if nonpositive.any():
        b, row = np.argwhere(nonpositive)[0]
        raise ValueError(f"{where(b)}weight of edges row {row} = {tuple(edges[b, row].tolist())} is "
                         f"{weights[b, row]:g}; edge weights must be positive")
    negative = pinning < 0
    if negative.any():
        b, i = np.argwhere(negative)[0]
        raise ValueError(f"{where(b)}pinning weight of agent {i} (numbered from 0) is negative "
                         f"({pinning[b, i]:g})")
    uninformed = ~(pinning > 0).any(axis=1)
    if uninformed.any():
        b = int(np.argwhere(uninformed)[0, 0])
        raise ValueError(f"{where(b)}no follower is linked to the leader: every pinning weight is 0")
    offset = (np.arange(g) * n)[:, None]
    if not directed:
        graph = sp.coo_matrix((np.ones(g * e), ((a + offset).ravel(), (c + offset).ravel())),
                              shape=(g * n, g * n)).tocsr()
        _, labels = csgraph.connected_components(graph, directed=False)
        labels = labels.reshape(g, n)
        reached = labels == labels[:, :1]
        if not reached.all():
            b, missing = first_unreached(reached)
            raise ValueError(f"{where(b)}follower graph is not connected: agents {_few(missing)} "
                             "(numbered from 0) cannot be reached from agent 0")
        return
    # Directed: information flows from j to i along edge (i, j), and from the leader
    # (node g N) to each pinned follower; every follower must be reached from it.
    leader = g * n
    pinned_b, pinned_i = np.nonzero(pinning > 0)
    src = np.concatenate([(c + offset).ravel(), np.full(pinned_b.size, leader)])
    dst = np.concatenate([(a + offset).ravel(), pinned_b * n + pinned_i])
    graph = sp.coo_matrix((np.ones(src.size), (src, dst)), shape=(leader + 1, leader + 1)).tocsr()
    order = csgraph.breadth_first_order(graph, leader, directed=True, return_predecessors=False)
    reached = np.zeros(leader + 1, bool)
    reached[order] = True
    reached = reached[:leader].reshape(g, n)
    if not reached.all():
        b, missing = first_unreached(reached)
        raise ValueError(f"{where(b)}agents {_few(missing)} (numbered from 0) receive nothing that "
                         "started at the leader: no directed path leader -> ... -> agent "
                         "(edge (i, j) means i receives from j)")


def _few(agents, limit=10):
    """`[a, b, c]`, or the first `limit` and a count when there are more."""
    listed = ", ".join(str(a) for a in agents[:limit].tolist())
    return f"[{listed}]" if agents.size <= limit else f"[{listed}, ...] ({agents.size} in all)"


def neighbour_lists(edges, weights, n, directed):
    """Padded in-neighbour lists of G graphs with E edges each: (neighbours (G, N, D),
    weights (G, N, D), diagonal (G, N)); see `_pack`."""
    g, e = edges.shape[:2]
    receiver, sender = edges[..., 0], edges[..., 1]
    if not directed:
        receiver, sender = (np.concatenate([receiver, sender], axis=1),
                            np.concatenate([sender, receiver], axis=1))
        weights = np.concatenate([weights, weights], axis=1)
    graph = np.repeat(np.arange(g), receiver.shape[1])
    neighbours, padded = _pack(graph, receiver.ravel(), sender.ravel(), weights.ravel(), g, n)
    return neighbours, padded, padded.sum(axis=2)


def _pack(graph, receiver, sender, weights, g, n, width=1):
    """Entries (graph, receiver i, sender j, w_ij) as padded lists (G, N, D): row i
    sorted by j, padded with i itself and weight 0; D the largest in-degree, at
    least `width`."""
    order = np.lexsort((sender, receiver, graph))
    graph, receiver, sender, weights = (a[order] for a in (graph, receiver, sender, weights))
    flat_row = graph * n + receiver
    degree = np.bincount(flat_row, minlength=g * n)
    start = np.cumsum(degree) - degree  # first slot of each (graph, agent)
    position = np.arange(flat_row.size) - start[flat_row]
    width = max(1, width, int(degree.max(initial=0)))
    neighbours = np.broadcast_to(np.arange(n)[None, :, None], (g, n, width)).copy()
    padded = np.zeros((g, n, width))
    neighbours[graph, receiver, position] = sender
    padded[graph, receiver, position] = weights
    return neighbours, padded


def edge_list_of(laplacian, width=1, directed=None):
    """An `EdgeLaplacian` holding the same Laplacian(s) as dense (N, N) or (B, N, N)
    arrays (checked already, e.g. by `Scenario.from_arrays`), with the same stored
    values: w_ij = -L_ij for every nonzero off-diagonal entry and L_ii as given;
    padded to at least `width` slots. `directed` (None: whether some L is not
    symmetric) marks the list as directed."""
    lap = np.asarray(laplacian)
    lead, n = lap.shape[:-2], lap.shape[-1]
    lap3 = lap.reshape((-1, n, n))
    off = lap3 * (1 - np.eye(n, dtype=lap3.dtype))
    graph, receiver, sender = np.nonzero(off)
    neighbours, padded = _pack(graph, receiver, sender, -off[graph, receiver, sender], lap3.shape[0], n,
                               width)
    d = neighbours.shape[-1]
    dtype = lap.dtype
    return EdgeLaplacian(
        neighbours=jnp.asarray(neighbours.reshape(lead + (n, d)), dtype=jnp.int32),
        weights=jnp.asarray(padded.reshape(lead + (n, d)), dtype=dtype),
        diagonal=jnp.asarray(np.diagonal(lap3, axis1=1, axis2=2).reshape(lead + (n,)), dtype=dtype),
        directed=bool(np.any(lap3 != np.swapaxes(lap3, 1, 2))) if directed is None else bool(directed),
    )

