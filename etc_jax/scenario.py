"""The Scenario pytree and every check on its inputs. Nothing is simulated here.

A Scenario holds one problem instance (or a batch of them along a leading axis):
the followers' weighted Laplacian L, the leader's pinning weights k, the initial
positions and velocities of followers and leader, and the self-dynamics.

`Scenario.from_arrays` is the checked way in: every problem raises a ValueError
that names it (which input, which scenario of a batch, which row), before anything
is compiled. Agents are numbered from 1 in messages, as in the paper; arrays are
indexed from 0.
"""

from __future__ import annotations

from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from ._pytree import pytree_dataclass
from .dynamics import Pendulum, check_dynamics

__all__ = ["Scenario", "check_graph", "default_float"]


def default_float():
    """float32, or float64 when jax's x64 mode is on."""
    return jnp.result_type(float)


@pytree_dataclass
class Scenario:
    """One scenario, or a batch of them along a leading axis of every leaf.

    Shapes (B is the optional batch axis): laplacian (B, N, N), pinning (B, N),
    x and v (B, N), leader_x and leader_v (B,), dynamics leaves () or (B,).
    """

    laplacian: Any
    pinning: Any
    x: Any
    v: Any
    leader_x: Any
    leader_v: Any
    dynamics: Any = Pendulum()

    @property
    def n_agents(self) -> int:
        return self.laplacian.shape[-1]

    @property
    def batch_size(self) -> int | None:
        """Number of scenarios in the batch, or None for a single scenario."""
        return self.laplacian.shape[0] if self.laplacian.ndim == 3 else None

    @property
    def dtype(self):
        return self.x.dtype

    @property
    def H(self):
        """H = L + diag(k): the matrix of leader-following consensus."""
        return self.laplacian + self.pinning[..., :, None] * jnp.eye(self.n_agents, dtype=self.dtype)

    @property
    def laplacian_diagonal(self):
        """(N,) the diagonal L_ii: agent i's weighted in-degree."""
        return jnp.diagonal(self.laplacian, axis1=-2, axis2=-1)

    def apply_laplacian(self, own, received=None):
        """L_ii own_i + sum_{j != i} L_ij received_j for every agent i.

        The one place the Laplacian is applied: mechanisms call this and never read
        `laplacian` themselves. `own` is what each agent holds of its own value,
        `received` what it holds of its neighbours' (their last broadcasts as they
        arrived); with `received=None` both are the same array and this is L @ own.
        """
        if received is None:
            return self.laplacian @ own
        return self.laplacian_diagonal * (own - received) + self.laplacian @ received

    def take(self, index) -> "Scenario":
        """Scenario `index` of a batch (all leaves indexed along axis 0)."""
        if self.batch_size is None:
            raise ValueError("take() needs a batched scenario")
        return jax.tree_util.tree_map(lambda a: a[index], self)

    @classmethod
    def from_arrays(cls, *, laplacian, pinning, x, v, leader_x, leader_v, dynamics=None):
        """Check the inputs and build a Scenario in the default float dtype.

        Any input may carry one leading batch axis; unbatched inputs are shared by
        every scenario of the batch.
        """
        dynamics = Pendulum() if dynamics is None else dynamics
        check_dynamics(dynamics)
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
        check_graph(arrays["laplacian"], arrays["pinning"], eps=eps)

        dtype = default_float()
        n = arrays["laplacian"].shape[-1]
        per_scenario = {"laplacian": (n, n), "pinning": (n,), "x": (n,), "v": (n,),
                        "leader_x": (), "leader_v": ()}
        lead = () if batch is None else (batch,)
        out = {
            name: jnp.asarray(np.broadcast_to(value, lead + per_scenario[name]), dtype=dtype)
            for name, value in arrays.items()
        }
        dyn = jax.tree_util.tree_map(
            lambda leaf: jnp.broadcast_to(jnp.asarray(leaf, dtype=dtype), lead)
            if batch is not None
            else jnp.asarray(leaf, dtype=dtype),
            dynamics,
        )
        _check_dynamics_batch(dyn, batch)
        return cls(dynamics=dyn, **out)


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
    for name in ("pinning", "x", "v"):
        a = arrays[name]
        if a.ndim not in (1, 2):
            raise ValueError(f"{name} must have shape (N,) or (B, N), got {a.shape}")
        if a.shape[-1] != n:
            raise ValueError(f"{name} has {a.shape[-1]} agents but the laplacian has {n}")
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


def _check_dynamics_batch(dynamics, batch):
    for path, leaf in jax.tree_util.tree_leaves_with_path(dynamics):
        expected = () if batch is None else (batch,)
        if jnp.shape(leaf) != expected:
            raise ValueError(
                f"dynamics parameter {jax.tree_util.keystr(path)} has shape "
                f"{jnp.shape(leaf)}, expected {expected}"
            )


def check_graph(laplacian, pinning, *, eps=None):
    """Check Laplacians (N, N) or (B, N, N) and pinning (N,) or (B, N); raise ValueError.

    Checks, in order: symmetric, no positive off-diagonal entry, rows sum to zero,
    follower graph connected, pinning nonnegative, at least one informed follower.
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
        return f"scenario {b}: " if batched else ""

    asym = np.abs(lap3 - np.swapaxes(lap3, 1, 2)) > tol
    if asym.any():
        b, i, j = np.argwhere(asym)[0]
        raise ValueError(
            f"{where(b)}laplacian is not symmetric: entry ({i + 1}, {j + 1}) = "
            f"{lap3[b, i, j]:g} but ({j + 1}, {i + 1}) = {lap3[b, j, i]:g} "
            "(agents numbered from 1)"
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
    reached = _reachable_from_first((lap3 < -tol).astype(np.float32))
    if not reached.all():
        b = int(np.argwhere(~reached.all(axis=1))[0, 0])
        missing = np.flatnonzero(~reached[b]) + 1
        raise ValueError(
            f"{where(b)}follower graph is not connected: agents {missing.tolist()} "
            "cannot be reached from agent 1"
        )
    negative = pin2 < 0
    if negative.any():
        b, i = np.argwhere(negative)[0]
        raise ValueError(
            f"{where(b)}pinning weight of agent {i + 1} is negative ({pin2[b, i]:g})"
        )
    uninformed = ~(pin2 > 0).any(axis=1)
    if uninformed.any():
        b = int(np.argwhere(uninformed)[0, 0])
        raise ValueError(
            f"{where(b)}no follower is linked to the leader: every pinning weight is 0"
        )


def _input_eps(array) -> float:
    dtype = getattr(array, "dtype", None)
    if dtype is not None and np.issubdtype(dtype, np.floating) and np.finfo(dtype).bits < 64:
        return float(np.finfo(dtype).eps)
    return float(np.finfo(np.float64).eps)


def _reachable_from_first(adjacency):
    """Agents reachable from agent 1 in each graph of a (B, N, N) 0/1 adjacency.

    Breadth-first search over the whole batch at once: one batched product per
    hop, at most N hops, usually the graph's diameter.
    """
    reached = np.zeros(adjacency.shape[:2], dtype=bool)
    reached[:, 0] = True
    for _ in range(adjacency.shape[-1]):
        grown = reached | (np.matmul(reached[:, None, :].astype(np.float32), adjacency)[:, 0] > 0)
        if (grown == reached).all():
            break
        reached = grown
    return reached
