"""The checked constructors behind `Scenario.from_arrays` and `Scenario.from_edges`.

Each returns the Scenario's fields (a dict for `Scenario(**fields)`), so that this
module needs no Scenario; states and dynamics go through `states.states`.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

from ..keys import scenario_keys
from .checks import check_graph, input_eps
from .edges import EdgeLaplacian, check_edges, neighbour_lists
from .states import agent_arrays_batch, checked_dynamics, default_float, device_array, float_arrays, states
from .switching import SWITCHING_ORDERS, SWITCHING_STREAM, Switching

__all__ = ["dense_fields", "switching_fields", "edge_fields"]


def dense_fields(*, laplacian, pinning, x, v, leader_x, leader_v, dynamics=None, directed=False, dwell=None,
                 order="cyclic", key=None) -> dict:
    """The fields of `Scenario.from_arrays` (see there), or a ValueError."""
    if not isinstance(directed, (bool, np.bool_)):
        raise ValueError(f"directed must be True or False, got {directed!r}")
    directed = bool(directed)
    dynamics = checked_dynamics(dynamics)
    if dwell is not None:
        return switching_fields(laplacian=laplacian, pinning=pinning, x=x, v=v, leader_x=leader_x,
                                leader_v=leader_v, dynamics=dynamics, directed=directed, dwell=dwell,
                                order=order, key=key)
    if order != "cyclic" or key is not None:
        raise ValueError("order and key are for a switching scenario: give dwell= as well")
    eps = input_eps(laplacian)
    arrays = float_arrays(laplacian=laplacian, pinning=pinning, x=x, v=v, leader_x=leader_x, leader_v=leader_v)
    batch = _check_shapes(arrays)
    check_graph(arrays["laplacian"], arrays["pinning"], eps=eps, directed=directed)
    n = arrays["laplacian"].shape[-1]
    return dict(states(arrays, dynamics, n, batch, also={"laplacian": (n, n), "pinning": (n,)}),
                directed=directed)


def switching_fields(*, laplacian, pinning, x, v, leader_x, leader_v, dynamics, directed, dwell, order,
                     key) -> dict:
    """`dense_fields` with K graphs (`dwell` given; see `Scenario.from_arrays`)."""
    if order not in SWITCHING_ORDERS:
        raise ValueError(f"order={order!r} is not an option; choose one of {SWITCHING_ORDERS}")
    eps = input_eps(laplacian)
    arrays = float_arrays(laplacian=laplacian, pinning=pinning, x=x, v=v, leader_x=leader_x, leader_v=leader_v,
                          dwell=dwell)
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
    batch = agent_arrays_batch(arrays, ("x", "v"), n, "the laplacian", batches)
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

    fields = states(arrays, dynamics, n, batch)
    dtype = default_float()
    laps = tuple(jnp.asarray(lap4[:, j].reshape(lead + (n, n)), dtype=dtype) for j in range(k_graphs))
    pins = tuple(jnp.asarray(pin3[:, j].reshape(lead + (n,)), dtype=dtype) for j in range(k_graphs))
    switching = Switching(laplacians=laps, pinnings=pins,
                          dwell=device_array(np.broadcast_to(dw, lead), dtype),
                          key=jnp.asarray(keys, jnp.uint32), order=order)
    return dict(fields, laplacian=laps[0], pinning=pins[0], switching=switching, directed=directed)


def edge_fields(*, edges, weights, pinning, x, v, leader_x, leader_v, directed=False, dynamics=None) -> dict:
    """The fields of `Scenario.from_edges` (see there), or a ValueError."""
    dynamics = checked_dynamics(dynamics)
    edge_array = _as_edge_array(edges)
    arrays = float_arrays(weights=weights, pinning=pinning, x=x, v=v, leader_x=leader_x, leader_v=leader_v)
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
    neighbours, nweights, diagonal = neighbour_lists(edge3, w2, n, bool(directed))

    fields = states(arrays, dynamics, n, batch, also={"pinning": (n,)})
    dtype = default_float()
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
    return dict(fields, laplacian=laplacian, directed=bool(directed))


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
    return agent_arrays_batch(arrays, ("pinning", "x", "v"), n, "the laplacian", batches)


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
    return agent_arrays_batch(arrays, ("x", "v"), n, "pinning", batches)
