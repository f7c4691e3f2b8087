"""The checks of a dense Laplacian and its pinning (`check_graph`), and reachability."""

from __future__ import annotations

import numpy as np

__all__ = ["check_graph", "input_eps", "first_unreached", "reachable"]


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
    eps = input_eps(laplacian) if eps is None else eps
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
        reached = reachable(first, (lap3 < -tol).astype(np.float32))
        if not reached.all():
            b, missing = first_unreached(reached)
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
        reached = reachable(pin2 > 0, flow)
        if not reached.all():
            b, missing = first_unreached(reached)
            raise ValueError(
                f"{where(b)}agents {(missing + 1).tolist()} cannot be reached from the leader along "
                "directed links (leader -> pinned agents, then j -> i where L_ij < 0; "
                "agents numbered from 1)"
            )


def input_eps(array) -> float:
    """The machine epsilon of `array`'s precision: its own below 64 bits, float64's otherwise."""
    dtype = getattr(array, "dtype", None)
    if dtype is not None and np.issubdtype(dtype, np.floating) and np.finfo(dtype).bits < 64:
        return float(np.finfo(dtype).eps)
    return float(np.finfo(np.float64).eps)


def first_unreached(reached):
    """(scenario, unreached agents indexed from 0) of the first graph of a (B, N)
    reached mask that leaves agents unreached."""
    b = int(np.argwhere(~reached.all(axis=1))[0, 0])
    return b, np.flatnonzero(~reached[b])


def reachable(reached, adjacency):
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
