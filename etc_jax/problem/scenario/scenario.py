"""The Scenario pytree: one problem instance, or a batch, as the simulator reads it."""

from __future__ import annotations

import dataclasses
from typing import Any

import jax
import jax.numpy as jnp

from ...core._pytree import pytree_dataclass, static_field
from ..dynamics import Pendulum
from . import constructors
from .edges import EdgeLaplacian, edge_list_of

__all__ = ["Scenario"]


@pytree_dataclass
class Scenario:
    """One scenario, or a batch of them along a leading axis of every leaf.

    Shapes (B is the optional batch axis): laplacian (B, N, N), pinning (B, N),
    x and v (B, N), leader_x and leader_v (B,), dynamics leaves (B,), or (B, N)
    for a model's parameter with one value per follower.

    `directed`: the Laplacian may be non-symmetric (L_ij < 0: agent i receives
    from j).

    `laplacian` may instead be an `EdgeLaplacian` (`from_edges`); which one is part
    of the pytree's structure, so code dispatching on it is not a traced branch.

    `switching` (`Switching`, None for one fixed graph): the K graphs of a switching
    scenario; `laplacian` and `pinning` then hold graph 0's, the one the cyclic
    order starts from. The step core runs `at_step(k, dt)`, the scenario of the
    graph active at step k.

    `dense_product`: how `apply_laplacian` applies a dense Laplacian: "matmul" (one
    matrix product) or "sums" (written out, `sum_j L[:, j] own_j` in index order).
    An execution detail the simulator sets, not a property of the problem: under
    `jax.vmap` (located events, `ExecutionOptions(batch_last=False)`) a matrix
    product becomes XLA:CPU's batched product of small matrices, ~0.7 us per
    scenario for a 6 x 6 Laplacian times (6, 3) held values, 44 times the written-out
    sums at 2048 scenarios (measured; README, "Located events beside the grid").
    The sums are the arithmetic of the batch-last evaluator's written-out product.
    """

    laplacian: Any
    pinning: Any
    x: Any
    v: Any
    leader_x: Any
    leader_v: Any
    dynamics: Any = Pendulum()
    switching: Any = None
    directed: bool = static_field(False)
    dense_product: str = static_field("matmul")

    @property
    def is_edge_list(self) -> bool:
        """Whether the Laplacian is held as an `EdgeLaplacian` (sparse)."""
        return isinstance(self.laplacian, EdgeLaplacian)

    @property
    def n_agents(self) -> int:
        if self.is_edge_list:
            return self.laplacian.n_agents
        return self.laplacian.shape[-1]

    @property
    def batch_size(self) -> int | None:
        """Number of scenarios in the batch, or None for a single scenario."""
        if self.is_edge_list:
            d = self.laplacian.diagonal
            return d.shape[0] if d.ndim == 2 else None
        return self.laplacian.shape[0] if self.laplacian.ndim == 3 else None

    @property
    def laplacian_entries(self) -> int:
        """Stored entries of one scenario's Laplacian: N^2 dense, N D as an edge list."""
        if self.is_edge_list:
            return self.n_agents * self.laplacian.max_degree
        return self.n_agents**2

    @property
    def dtype(self):
        return self.x.dtype

    @property
    def H(self):
        """H = L + diag(k): the matrix of leader-following consensus (dense only)."""
        if self.is_edge_list:
            raise ValueError("Scenario.H is an N x N matrix; a scenario built by from_edges has none "
                             "(apply it with apply_laplacian(v) + pinning * v)")
        return self.laplacian + self.pinning[..., :, None] * jnp.eye(self.n_agents, dtype=self.dtype)

    @property
    def laplacian_diagonal(self):
        """(N,) the diagonal L_ii: agent i's weighted in-degree."""
        if self.is_edge_list:
            return self.laplacian.diagonal
        return jnp.diagonal(self.laplacian, axis1=-2, axis2=-1)

    def apply_laplacian(self, own, received=None):
        """L_ii own_i + sum_{j != i} L_ij received_j for every agent i.

        The one place the Laplacian is applied: mechanisms call this and never read
        `laplacian` themselves. `own` is what each agent holds of its own value,
        `received` what it holds of its neighbours' (their last broadcasts as they
        arrived); with `received=None` both are the same array and this is L @ own.
        Each is (N,) or (N, k), k values per agent applied at once.
        """
        if jnp.ndim(own) == 2:
            # (N, k): k values per agent. A dense Laplacian is read once for all k
            # (one product); an edge list gathers each column on its own (as fast as
            # gathering rows of k, measured, and the same arithmetic as k calls).
            if self.is_edge_list:
                return jnp.stack([self.apply_laplacian(own[:, c], None if received is None else received[:, c])
                                  for c in range(own.shape[1])], axis=-1)
            if received is None:
                return self._dense_product(own)
            return self.laplacian_diagonal[:, None] * (own - received) + self._dense_product(received)
        if self.is_edge_list:
            return self.laplacian.apply(own, own if received is None else received)
        if received is None:
            return self._dense_product(own)
        return self.laplacian_diagonal * (own - received) + self._dense_product(received)

    def _dense_product(self, values):
        """L @ values for a dense Laplacian, as `dense_product` says."""
        if self.dense_product == "matmul":
            return self.laplacian @ values
        if self.dense_product != "sums":
            raise ValueError(f"Scenario.dense_product must be 'matmul' or 'sums', got {self.dense_product!r}")

        def term(j):  # column j of one scenario's L times agent j's value(s)
            column = self.laplacian[:, j]
            return (column if jnp.ndim(values) == 1 else column[:, None]) * values[j]

        total = term(0)
        for j in range(1, self.n_agents):
            total = total + term(j)
        return total

    def at_step(self, k, dt) -> "Scenario":
        """The scenario of the graph active at grid step k (step dt): itself for one
        fixed graph; for a switching scenario, an ordinary one (`switching=None`)
        holding the active graph's Laplacian and pinning, chosen by masks."""
        if self.switching is None:
            return self
        laplacian, pinning = self.switching.select(self.switching.index(k, dt))
        return dataclasses.replace(self, laplacian=laplacian, pinning=pinning, switching=None)

    def graph(self, j: int) -> "Scenario":
        """Graph j of a switching scenario as an ordinary scenario (same states)."""
        if self.switching is None:
            raise ValueError("graph(j) is for a switching scenario (from_arrays(..., dwell=...))")
        return dataclasses.replace(self, laplacian=self.switching.laplacians[j],
                                   pinning=self.switching.pinnings[j], switching=None)

    def check_step(self, dt: float):
        """Raise ValueError if the scenario cannot run on a grid of step dt (a dwell
        time that is not a multiple of dt); called by `simulate` before compiling."""
        if self.switching is not None:
            self.switching.check_step(dt)

    def with_edge_list(self, width: int = 1) -> "Scenario":
        """The same scenario with its Laplacian held as an `EdgeLaplacian` (same stored
        values; results agree with the dense ones to rounding), padded to at least
        `width` neighbour slots (so that batches of other graphs keep one shape).
        A switching scenario's K graphs are padded to one width."""
        if self.is_edge_list:
            return self
        if self.switching is not None:
            graphs = [edge_list_of(lap, width, self.directed) for lap in self.switching.laplacians]
            width = max(g.max_degree for g in graphs)
            graphs = tuple(edge_list_of(lap, width, self.directed) for lap in self.switching.laplacians)
            return dataclasses.replace(self, laplacian=graphs[0],
                                       switching=dataclasses.replace(self.switching, laplacians=graphs))
        return dataclasses.replace(self, laplacian=edge_list_of(self.laplacian, width, self.directed))

    def take(self, index) -> "Scenario":
        """Scenario `index` of a batch (all leaves indexed along axis 0)."""
        if self.batch_size is None:
            raise ValueError("take() needs a batched scenario")
        return jax.tree_util.tree_map(lambda a: a[index], self)

    @classmethod
    def from_arrays(cls, *, laplacian, pinning, x, v, leader_x, leader_v, dynamics=None,
                    directed=False, dwell=None, order="cyclic", key=None):
        """Check the inputs and build a Scenario in the default float dtype.

        Any input may carry one leading batch axis; unbatched inputs are shared by
        every scenario of the batch. `directed=True` accepts a non-symmetric
        Laplacian (L_ij < 0: agent i receives from j) and requires every follower
        to be reachable from the leader along directed links instead of a
        connected graph (`check_graph`).

        Switching topologies: with `dwell` (seconds, a multiple of the simulation's
        dt, one value or one per scenario) the scenario holds K graphs, laplacian
        (K, N, N) or (B, K, N, N) and pinning (K, N) or (B, K, N), and the active
        graph changes every `dwell` seconds, in the order `order` ("cyclic": 0, 1,
        ..., K-1, 0, ...; "random": each cycle of K dwell intervals runs every graph
        once, in an order drawn from `key`, one key or one per scenario; scenario b
        of a batch draws from fold_in(key, b)). Each graph is checked as a Laplacian
        but need not be connected on its own; the union of the K graphs (the sum of
        their Laplacians and pinning weights), the graph of one cycle, must have
        every follower reached from the leader (`Switching`).
        """
        return cls(**constructors.dense_fields(laplacian=laplacian, pinning=pinning, x=x, v=v, leader_x=leader_x,
                                               leader_v=leader_v, dynamics=dynamics, directed=directed,
                                               dwell=dwell, order=order, key=key))

    @classmethod
    def from_edges(cls, *, edges, weights, pinning, x, v, leader_x, leader_v, directed=False,
                   dynamics=None):
        """Check the inputs and build a Scenario whose Laplacian is an `EdgeLaplacian`.

        `edges` is an (E, 2) integer array of agent pairs numbered from 0, `weights`
        (E,) their positive weights. Undirected (the default): each edge once, in
        either order; L_ij = L_ji = -w. Directed: edge (i, j) means agent i receives
        from agent j, L_ij = -w. The number of agents N is the length of `pinning`,
        `x` and `v`. Batching as in `from_arrays`: any input may carry one leading
        batch axis, so (B, E, 2) edges and (B, E) weights are B graphs with E edges
        each; an unbatched graph is shared by the batch.

        Checks (with messages that name the row of `edges`, agents numbered from 0 as
        in `edges`): integer agents in range, no self loops, no duplicate edges (an
        undirected edge given twice, in either order, is a duplicate: it is refused,
        not summed), positive finite weights, nonnegative pinning, and every follower
        reached from the leader (undirected: the graph is connected and some follower
        is pinned; directed: a path leader -> ... -> i for every i). No N x N array
        is formed.
        """
        return cls(**constructors.edge_fields(edges=edges, weights=weights, pinning=pinning, x=x, v=v,
                                              leader_x=leader_x, leader_v=leader_v, directed=directed,
                                              dynamics=dynamics))
