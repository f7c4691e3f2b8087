"""The Scenario pytree and every check on its inputs. Nothing is simulated here.

A Scenario holds one problem instance (or a batch of them along a leading axis):
the followers' weighted Laplacian L, the leader's pinning weights k, the initial
positions and velocities of followers and leader, and the self-dynamics.

`Scenario.from_arrays` is the checked way in: every problem raises a ValueError
that names it (which input, which scenario of a batch, which row), before anything
is compiled. Agents are numbered from 1 in messages, as in the paper; arrays are
indexed from 0.

`Scenario.from_edges` is the way in for large sparse graphs: the Laplacian is then
an `EdgeLaplacian` (a padded neighbour list) instead of an N x N matrix, checked
and built without ever forming one. `Scenario.apply_laplacian` works on both.

A switching scenario (`from_arrays(..., dwell=...)`) holds K graphs and changes
the active one every `dwell` seconds (`Switching`); the step core asks for the
scenario of the active graph (`Scenario.at_step`), so mechanisms only ever see one
ordinary graph and apply it through `apply_laplacian` as always.
"""

from __future__ import annotations

import dataclasses
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np
from jax import lax

from ._pytree import concrete, pytree_dataclass, static_field
from .checks import whole_steps
from .keys import scenario_keys
from .dynamics import Pendulum, check_dynamics

__all__ = ["Scenario", "EdgeLaplacian", "Switching", "check_graph", "check_edges", "default_float",
           "SWITCHING_ORDERS"]


def default_float():
    """float32, or float64 when jax's x64 mode is on."""
    return jnp.result_type(float)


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
        # The one rule of `etc_jax.checks.whole_steps` (a float32 dwell time: 8 epsilons).
        steps, whole = whole_steps(dwell, dt)
        bad = ~whole | (steps < 1)
        if np.any(bad):
            value = float(np.asarray(dwell).reshape(-1)[int(np.argmax(np.asarray(bad).reshape(-1)))])
            raise ValueError(f"dwell = {value:g} is not a positive multiple of dt = {dt:g} (graphs switch "
                             "at grid times only)")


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
        if not isinstance(directed, (bool, np.bool_)):
            raise ValueError(f"directed must be True or False, got {directed!r}")
        directed = bool(directed)
        dynamics = Pendulum() if dynamics is None else dynamics
        check_dynamics(dynamics)
        if dwell is not None:
            return cls._switching(laplacian=laplacian, pinning=pinning, x=x, v=v, leader_x=leader_x,
                                  leader_v=leader_v, dynamics=dynamics, directed=directed, dwell=dwell,
                                  order=order, key=key)
        if order != "cyclic" or key is not None:
            raise ValueError("order and key are for a switching scenario: give dwell= as well")
        arrays = {
            "laplacian": laplacian,
            "pinning": pinning,
            "x": x,
            "v": v,
            "leader_x": leader_x,
            "leader_v": leader_v,
        }
        eps = _input_eps(laplacian)
        arrays = {name: _as_float_array(name, value) for name, value in arrays.items()}
        batch = _check_shapes(arrays)
        check_graph(arrays["laplacian"], arrays["pinning"], eps=eps, directed=directed)

        dtype = default_float()
        n = arrays["laplacian"].shape[-1]
        per_scenario = {"laplacian": (n, n), "pinning": (n,), "x": (n,), "v": (n,),
                        "leader_x": (), "leader_v": ()}
        lead = () if batch is None else (batch,)
        out = {
            name: _device(np.broadcast_to(value, lead + per_scenario[name]), dtype)
            for name, value in arrays.items()
        }
        dyn = _dynamics_leaves(dynamics, n, batch, dtype)
        return cls(dynamics=dyn, directed=directed, **out)


    @classmethod
    def _switching(cls, *, laplacian, pinning, x, v, leader_x, leader_v, dynamics, directed, dwell,
                   order, key):
        """`from_arrays` with K graphs (see there)."""
        if order not in SWITCHING_ORDERS:
            raise ValueError(f"order={order!r} is not an option; choose one of {SWITCHING_ORDERS}")
        eps = _input_eps(laplacian)
        arrays = {"laplacian": laplacian, "pinning": pinning, "x": x, "v": v, "leader_x": leader_x,
                  "leader_v": leader_v, "dwell": dwell}
        arrays = {name: _as_float_array(name, value) for name, value in arrays.items()}
        lap, pin = arrays["laplacian"], arrays["pinning"]
        if lap.ndim not in (3, 4) or lap.shape[-1] != lap.shape[-2]:
            raise ValueError(f"laplacian of a switching scenario (dwell given) must have shape (K, N, N) "
                             f"or (B, K, N, N), one N x N Laplacian per graph, got {lap.shape}")
        k_graphs, n = lap.shape[-3], lap.shape[-1]
        if k_graphs < 1 or n < 1:
            raise ValueError(f"laplacian must hold at least one graph of at least one agent, got {lap.shape}")
        if pin.ndim not in (2, 3) or pin.shape[-2:] != (k_graphs, n):
            raise ValueError(f"pinning of a switching scenario must have shape (K, N) or (B, K, N), one row "
                             f"per graph: ({k_graphs}, {n}) for this laplacian, got {pin.shape}")
        batches = {}
        if lap.ndim == 4:
            batches["laplacian"] = lap.shape[0]
        if pin.ndim == 3:
            batches["pinning"] = pin.shape[0]
        dw = arrays["dwell"]
        if dw.ndim > 1:
            raise ValueError(f"dwell must be a number or have shape (B,), got {dw.shape}")
        if dw.ndim == 1:
            batches["dwell"] = dw.shape[0]
        if np.any(dw <= 0):
            first = float(dw.reshape(-1)[np.argmax(dw.reshape(-1) <= 0)])
            raise ValueError(f"dwell must be positive (seconds), got {first:g}")
        batch = _agent_arrays_batch(arrays, ("x", "v"), n, "the laplacian", batches)
        lead = () if batch is None else (batch,)
        size = 1 if batch is None else batch
        lap4 = np.broadcast_to(lap, (size, k_graphs, n, n))
        pin3 = np.broadcast_to(pin, (size, k_graphs, n))

        def graph_label(flat):
            b, j = divmod(int(flat), k_graphs)
            return f"scenario {b}, graph {j}: " if batch is not None else f"graph {j}: "

        # Each graph alone: a valid Laplacian, connected or not.
        check_graph(lap4.reshape(-1, n, n), pin3.reshape(-1, n), eps=eps, directed=directed, reach=False,
                    label=graph_label)
        # The union over a cycle: every follower reached from the leader.
        union = f"the union of the {k_graphs} graphs (one cycle of the switching)"
        check_graph(lap4.sum(axis=1), pin3.sum(axis=1), eps=eps, directed=directed,
                    label=lambda b: f"scenario {b}: {union}: " if batch is not None else f"{union}: ")

        keys = np.zeros(lead + (2,), np.uint32)
        if order == "random":
            if key is None:
                raise ValueError('key is required for order="random" (the order is drawn from it): pass '
                                 "key=jax.random.key(seed)")
            data = scenario_keys(key, size)  # fold_in(key, b), as the channel's
            stream = jax.vmap(lambda d: jax.random.key_data(
                jax.random.fold_in(jax.random.wrap_key_data(d), SWITCHING_STREAM)))(data)
            keys = np.asarray(stream).reshape(lead + (2,))
        elif key is not None:
            raise ValueError('key is only used by order="random"; the cyclic order draws nothing')

        dtype = default_float()
        states = {name: _device(np.broadcast_to(arrays[name], lead + shape), dtype)
                  for name, shape in (("x", (n,)), ("v", (n,)), ("leader_x", ()), ("leader_v", ()))}
        laps = tuple(jnp.asarray(lap4[:, j].reshape(lead + (n, n)), dtype=dtype) for j in range(k_graphs))
        pins = tuple(jnp.asarray(pin3[:, j].reshape(lead + (n,)), dtype=dtype) for j in range(k_graphs))
        switching = Switching(laplacians=laps, pinnings=pins,
                              dwell=_device(np.broadcast_to(dw, lead), dtype),
                              key=jnp.asarray(keys, jnp.uint32), order=order)
        dyn = _dynamics_leaves(dynamics, n, batch, dtype)
        return cls(laplacian=laps[0], pinning=pins[0], dynamics=dyn, switching=switching, directed=directed,
                   **states)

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
        dynamics = Pendulum() if dynamics is None else dynamics
        check_dynamics(dynamics)
        edge_array = _as_edge_array(edges)
        arrays = {
            "weights": weights,
            "pinning": pinning,
            "x": x,
            "v": v,
            "leader_x": leader_x,
            "leader_v": leader_v,
        }
        arrays = {name: _as_float_array(name, value) for name, value in arrays.items()}
        batch = _check_edge_shapes(edge_array, arrays)
        n = arrays["pinning"].shape[-1]
        lead = () if batch is None else (batch,)
        e = edge_array.shape[-2]
        # One graph shared by the batch is checked and built once.
        per_graph = edge_array.ndim == 3 or arrays["weights"].ndim == 2 or arrays["pinning"].ndim == 2
        graphs = (batch,) if per_graph and batch is not None else (1,)
        edge3 = np.broadcast_to(edge_array, graphs + (e, 2))
        w2 = np.broadcast_to(arrays["weights"], graphs + (e,))
        pin2 = np.broadcast_to(arrays["pinning"], graphs + (n,))
        check_edges(edge3, w2, pin2, directed=bool(directed), batched=graphs[0] > 1)
        neighbours, nweights, diagonal = _neighbour_lists(edge3, w2, n, bool(directed))

        dtype = default_float()
        per_scenario = {"pinning": (n,), "x": (n,), "v": (n,), "leader_x": (), "leader_v": ()}
        out = {
            name: _device(np.broadcast_to(arrays[name], lead + shape), dtype)
            for name, shape in per_scenario.items()
        }
        d = neighbours.shape[-1]
        if batch is not None and neighbours.shape[0] == 1:
            neighbours, nweights, diagonal = (np.broadcast_to(a, (batch,) + a.shape[1:])
                                              for a in (neighbours, nweights, diagonal))
        shape = lead + (n, d)
        laplacian = EdgeLaplacian(
            neighbours=jnp.asarray(neighbours.reshape(shape), dtype=jnp.int32),
            weights=jnp.asarray(nweights.reshape(shape), dtype=dtype),
            diagonal=jnp.asarray(diagonal.reshape(lead + (n,)), dtype=dtype),
            directed=bool(directed),
        )
        dyn = _dynamics_leaves(dynamics, n, batch, dtype)
        return cls(laplacian=laplacian, dynamics=dyn, directed=bool(directed), **out)


def _as_edge_array(edges):
    try:
        array = np.asarray(edges)
    except (TypeError, ValueError) as err:
        raise ValueError(f"edges must be an integer array of shape (E, 2) or (B, E, 2): {err}") from None
    if array.size == 0 and array.dtype.kind == "f":
        array = array.astype(np.int64)
    if array.dtype.kind not in "iu":
        raise ValueError(f"edges must hold integer agent numbers (from 0), got dtype {array.dtype}")
    if array.ndim not in (2, 3) or array.shape[-1] != 2:
        raise ValueError(f"edges must have shape (E, 2) or (B, E, 2), got {array.shape}")
    return array.astype(np.int64)


def _check_edge_shapes(edges, arrays) -> int | None:
    pin = arrays["pinning"]
    if pin.ndim not in (1, 2):
        raise ValueError(f"pinning must have shape (N,) or (B, N), got {pin.shape}")
    n = pin.shape[-1]
    if n < 1:
        raise ValueError("pinning must have at least one agent")
    w = arrays["weights"]
    if w.ndim not in (1, 2):
        raise ValueError(f"weights must have shape (E,) or (B, E), got {w.shape}")
    if w.shape[-1] != edges.shape[-2]:
        raise ValueError(f"weights has {w.shape[-1]} entries but edges has {edges.shape[-2]} edges")
    batches = {"edges": edges.shape[0]} if edges.ndim == 3 else {}
    if w.ndim == 2:
        batches["weights"] = w.shape[0]
    if pin.ndim == 2:
        batches["pinning"] = pin.shape[0]
    return _agent_arrays_batch(arrays, ("x", "v"), n, "pinning", batches)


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
            b, missing = _first_unreached(reached)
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
        b, missing = _first_unreached(reached)
        raise ValueError(f"{where(b)}agents {_few(missing)} (numbered from 0) receive nothing that "
                         "started at the leader: no directed path leader -> ... -> agent "
                         "(edge (i, j) means i receives from j)")


def _few(agents, limit=10):
    """`[a, b, c]`, or the first `limit` and a count when there are more."""
    listed = ", ".join(str(a) for a in agents[:limit].tolist())
    return f"[{listed}]" if agents.size <= limit else f"[{listed}, ...] ({agents.size} in all)"


def _neighbour_lists(edges, weights, n, directed):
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


def _device(value, dtype):
    """A numpy array as a JAX array of `dtype`, cast on the host: casting a JAX array
    (jnp.asarray(value, dtype=...)) would compile a conversion for every shape."""
    return jnp.asarray(np.asarray(value, dtype=dtype))


def _as_float_array(name, value):
    try:
        array = np.asarray(value, dtype=np.float64)
    except (TypeError, ValueError) as err:
        raise ValueError(f"{name} must be numeric: {err}") from None
    bad = ~np.isfinite(array)
    if bad.any():
        where = np.argwhere(bad)[0]
        raise ValueError(f"{name} has non-finite entries (first at index {tuple(where.tolist())})")
    return array


def _check_shapes(arrays) -> int | None:
    lap = arrays["laplacian"]
    if lap.ndim not in (2, 3):
        raise ValueError(f"laplacian must have shape (N, N) or (B, N, N), got {lap.shape}")
    if lap.shape[-1] != lap.shape[-2]:
        raise ValueError(f"laplacian must be square, got shape {lap.shape}")
    n = lap.shape[-1]
    if n < 1:
        raise ValueError("laplacian must have at least one agent")
    batches = {"laplacian": lap.shape[0]} if lap.ndim == 3 else {}
    return _agent_arrays_batch(arrays, ("pinning", "x", "v"), n, "the laplacian", batches)


def _agent_arrays_batch(arrays, per_agent, n, source, batches) -> int | None:
    """Check the per-agent arrays `per_agent` ((N,) or (B, N), N from `source`) and the
    leader's states (scalars or (B,)); with the batch sizes found so far in `batches`,
    the one batch size of the inputs (None: unbatched), or a ValueError naming them."""
    for name in per_agent:
        a = arrays[name]
        if a.ndim not in (1, 2):
            raise ValueError(f"{name} must have shape (N,) or (B, N), got {a.shape}")
        if a.shape[-1] != n:
            raise ValueError(f"{name} has {a.shape[-1]} agents but {source} has {n}")
        if a.ndim == 2:
            batches[name] = a.shape[0]
    for name in ("leader_x", "leader_v"):
        a = arrays[name]
        if a.ndim not in (0, 1):
            raise ValueError(f"{name} must be a scalar or have shape (B,), got {a.shape}")
        if a.ndim == 1:
            batches[name] = a.shape[0]
    sizes = set(batches.values())
    if len(sizes) > 1:
        detail = ", ".join(f"{k} has {b}" for k, b in batches.items())
        raise ValueError(f"batch sizes differ: {detail}")
    return sizes.pop() if sizes else None


def _dynamics_leaves(dynamics, n, batch, dtype):
    """The dynamics' leaves in `dtype`, checked and broadcast to the batch.

    A parameter the model lists in `parameters` may hold one value per follower:
    (N,) for one scenario, (B, N) for a batch (where a 1-D value is one value per
    scenario). Every other leaf (the leader's parameters) is one value per scenario.
    """
    per_agent = set(getattr(type(dynamics), "parameters", ()))
    lead = () if batch is None else (batch,)

    def leaf(path, value):
        value = jnp.asarray(value, dtype=dtype)
        shape = jnp.shape(value)
        allowed = [(), lead]
        if _field(path) in per_agent:
            allowed.append(lead + (n,))
        if shape not in allowed:
            expected = " or ".join(str(s) for s in dict.fromkeys(allowed))
            raise ValueError(
                f"dynamics parameter {jax.tree_util.keystr(path)} has shape {shape}, expected "
                f"{expected}" + (" (with a batch, one value per scenario, or per scenario "
                                 "and follower)" if batch is not None and len(allowed) > 2 else "")
            )
        return value if shape else jnp.broadcast_to(value, lead)

    dyn = jax.tree_util.tree_map_with_path(leaf, dynamics)
    for name in sorted(per_agent):
        if jnp.ndim(getattr(dyn, name)) > len(lead) and getattr(dyn, "leader_" + name, None) is None:
            raise ValueError(
                f"{type(dynamics).__name__}.{name} has one value per follower; give the "
                f"leader's value as leader_{name}"
            )
    return dyn


def _field(path):
    return getattr(path[0], "name", None) if path else None


def check_graph(laplacian, pinning, *, eps=None, directed=False, reach=True, label=None):
    """Check Laplacians (N, N) or (B, N, N) and pinning (N,) or (B, N); raise ValueError.

    Checks, in order: symmetric (undirected only), no positive off-diagonal entry,
    rows sum to zero, follower graph connected (undirected), pinning nonnegative, at
    least one informed follower, and for a directed graph every follower reachable
    from the leader (leader -> pinned agents, then j -> i wherever L_ij < 0).
    `reach=False` leaves out the connectivity, informed-follower and reachability
    checks (one graph of a switching scenario). `label(b)`: the prefix naming graph
    b in messages (default "scenario b: " for a batch).
    Equalities are checked to 16 N eps relative to the largest entry, with eps the
    machine epsilon of the input's precision (float32 Laplacians built in JAX pass).
    """
    eps = _input_eps(laplacian) if eps is None else eps
    lap = np.asarray(laplacian, dtype=np.float64)
    pin = np.asarray(pinning, dtype=np.float64)
    batched = lap.ndim == 3
    lap3 = lap if batched else lap[None]
    pin2 = np.broadcast_to(pin if pin.ndim == 2 else pin[None], lap3.shape[:2])
    n = lap3.shape[-1]
    scale = np.maximum(1.0, np.abs(lap3).max(axis=(1, 2)))[:, None, None]
    tol = 16 * n * eps * scale

    def where(b):
        if label is not None:
            return label(b)
        return f"scenario {b}: " if batched else ""

    if not directed:
        asym = np.abs(lap3 - np.swapaxes(lap3, 1, 2)) > tol
        if asym.any():
            b, i, j = np.argwhere(asym)[0]
            raise ValueError(
                f"{where(b)}laplacian is not symmetric: entry ({i + 1}, {j + 1}) = "
                f"{lap3[b, i, j]:g} but ({j + 1}, {i + 1}) = {lap3[b, j, i]:g} "
                "(agents numbered from 1; pass directed=True for a directed graph)"
            )
    off = ~np.eye(n, dtype=bool)
    positive = (lap3 > tol) & off
    if positive.any():
        b, i, j = np.argwhere(positive)[0]
        raise ValueError(
            f"{where(b)}laplacian has a positive off-diagonal entry ({i + 1}, {j + 1}) = "
            f"{lap3[b, i, j]:g}; edge weights enter as -w_ij <= 0 (agents numbered from 1)"
        )
    rowsum = lap3.sum(axis=2)
    bad_rows = np.abs(rowsum) > tol[:, :, 0]
    if bad_rows.any():
        b, i = np.argwhere(bad_rows)[0]
        raise ValueError(
            f"{where(b)}row {i + 1} of the laplacian sums to {rowsum[b, i]:g}, not 0 "
            "(a Laplacian's rows sum to zero; agents numbered from 1)"
        )
    if not directed and reach:
        first = np.zeros(lap3.shape[:2], dtype=bool)
        first[:, 0] = True
        reached = _reachable(first, (lap3 < -tol).astype(np.float32))
        if not reached.all():
            b, missing = _first_unreached(reached)
            raise ValueError(
                f"{where(b)}follower graph is not connected: agents {(missing + 1).tolist()} "
                "cannot be reached from agent 1"
            )
    negative = pin2 < 0
    if negative.any():
        b, i = np.argwhere(negative)[0]
        raise ValueError(
            f"{where(b)}pinning weight of agent {i + 1} is negative ({pin2[b, i]:g})"
        )
    uninformed = ~(pin2 > 0).any(axis=1)
    if uninformed.any() and reach:
        b = int(np.argwhere(uninformed)[0, 0])
        raise ValueError(
            f"{where(b)}no follower is linked to the leader: every pinning weight is 0"
        )
    if directed and reach:
        # Information flows j -> i where L_ij < 0: the flow adjacency is L's transpose.
        flow = np.swapaxes(lap3 < -tol, 1, 2).astype(np.float32)
        reached = _reachable(pin2 > 0, flow)
        if not reached.all():
            b, missing = _first_unreached(reached)
            raise ValueError(
                f"{where(b)}agents {(missing + 1).tolist()} cannot be reached from the leader along "
                "directed links (leader -> pinned agents, then j -> i where L_ij < 0; "
                "agents numbered from 1)"
            )


def _input_eps(array) -> float:
    dtype = getattr(array, "dtype", None)
    if dtype is not None and np.issubdtype(dtype, np.floating) and np.finfo(dtype).bits < 64:
        return float(np.finfo(dtype).eps)
    return float(np.finfo(np.float64).eps)


def _first_unreached(reached):
    """(scenario, unreached agents indexed from 0) of the first graph of a (B, N)
    reached mask that leaves agents unreached."""
    b = int(np.argwhere(~reached.all(axis=1))[0, 0])
    return b, np.flatnonzero(~reached[b])


def _reachable(reached, adjacency):
    """Agents reachable from the `reached` ones (B, N) in each graph of a (B, N, N)
    0/1 adjacency (adjacency[b, i, j] = 1: a link from i to j).

    Breadth-first search over the whole batch at once: one batched product per
    hop, at most N hops, usually the graph's diameter.
    """
    reached = np.array(reached, dtype=bool)
    for _ in range(adjacency.shape[-1]):
        grown = reached | (np.matmul(reached[:, None, :].astype(np.float32), adjacency)[:, 0] > 0)
        if (grown == reached).all():
            break
        reached = grown
    return reached
