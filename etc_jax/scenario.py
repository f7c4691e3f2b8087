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

from ._pytree import pytree_dataclass, static_field
from .dynamics import Pendulum, check_dynamics

__all__ = ["Scenario", "check_graph", "default_float"]


def default_float():
    """float32, or float64 when jax's x64 mode is on."""
    return jnp.result_type(float)


@pytree_dataclass
class Scenario:
    """One scenario, or a batch of them along a leading axis of every leaf.

    Shapes (B is the optional batch axis): laplacian (B, N, N), pinning (B, N),
    x and v (B, N), leader_x and leader_v (B,), dynamics leaves (B,), or (B, N)
    for a model's parameter with one value per follower.

    `directed`: the Laplacian may be non-symmetric (L_ij < 0: agent i receives
    from j). `default_gain_problem`: why the baseline controller's spectral default
    gain is not available for these dynamics ("" when it is), found on concrete
    values by `from_arrays`, so that a rule asking for that gain inside a trace can
    say so before anything runs.
    """

    laplacian: Any
    pinning: Any
    x: Any
    v: Any
    leader_x: Any
    leader_v: Any
    dynamics: Any = Pendulum()
    directed: bool = static_field(False)
    default_gain_problem: str = static_field("")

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
    def from_arrays(cls, *, laplacian, pinning, x, v, leader_x, leader_v, dynamics=None,
                    directed=False):
        """Check the inputs and build a Scenario in the default float dtype.

        Any input may carry one leading batch axis; unbatched inputs are shared by
        every scenario of the batch. `directed=True` accepts a non-symmetric
        Laplacian (L_ij < 0: agent i receives from j) and requires every follower
        to be reachable from the leader along directed links instead of a
        connected graph (`check_graph`).
        """
        if not isinstance(directed, (bool, np.bool_)):
            raise ValueError(f"directed must be True or False, got {directed!r}")
        directed = bool(directed)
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
        check_graph(arrays["laplacian"], arrays["pinning"], eps=eps, directed=directed)

        dtype = default_float()
        n = arrays["laplacian"].shape[-1]
        per_scenario = {"laplacian": (n, n), "pinning": (n,), "x": (n,), "v": (n,),
                        "leader_x": (), "leader_v": ()}
        lead = () if batch is None else (batch,)
        out = {
            name: jnp.asarray(np.broadcast_to(value, lead + per_scenario[name]), dtype=dtype)
            for name, value in arrays.items()
        }
        dyn = _dynamics_leaves(dynamics, n, batch, dtype)
        return cls(dynamics=dyn, directed=directed,
                   default_gain_problem=_default_gain_problem(dyn, batch), **out)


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


def _default_gain_problem(dynamics, batch) -> str:
    """Why margin * 2 rho_f / lambda_min(...) cannot serve as a default gain for
    these dynamics: rho_f = 0 (an open loop) or no global Lipschitz constant;
    "" when it can. Evaluated once on concrete values, per scenario."""
    if batch is not None and jax.tree_util.tree_leaves(dynamics):
        rho = jax.vmap(lambda d: d.lipschitz)(dynamics)
    else:
        rho = dynamics.lipschitz
    rho = np.broadcast_to(np.asarray(rho, dtype=np.float64), (1,) if batch is None else (batch,))
    model = type(dynamics).__name__

    def where(b):
        return f" in scenario {b}" if batch is not None else ""

    if not np.all(np.isfinite(rho)):
        b = int(np.argwhere(~np.isfinite(rho))[0, 0])
        return (f"{model}'s f has no global Lipschitz constant{where(b)}, so the spectral default "
                "gain margin * 2 rho_f / lambda_min(...) is not defined")
    if np.any(rho <= 0):
        b = int(np.argwhere(rho <= 0)[0, 0])
        return (f"the Lipschitz constant rho_f of {model}'s f is {rho[b]:g}{where(b)}, so the "
                "spectral default gain margin * 2 rho_f / lambda_min(...) would be 0 (an open loop)")
    return ""


def check_graph(laplacian, pinning, *, eps=None, directed=False):
    """Check Laplacians (N, N) or (B, N, N) and pinning (N,) or (B, N); raise ValueError.

    Checks, in order: symmetric (undirected only), no positive off-diagonal entry,
    rows sum to zero, follower graph connected (undirected), pinning nonnegative, at
    least one informed follower, and for a directed graph every follower reachable
    from the leader (leader -> pinned agents, then j -> i wherever L_ij < 0).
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
    if not directed:
        first = np.zeros(lap3.shape[:2], dtype=bool)
        first[:, 0] = True
        reached = _reachable(first, (lap3 < -tol).astype(np.float32))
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
    if directed:
        # Information flows j -> i where L_ij < 0: the flow adjacency is L's transpose.
        flow = np.swapaxes(lap3 < -tol, 1, 2).astype(np.float32)
        reached = _reachable(pin2 > 0, flow)
        if not reached.all():
            b = int(np.argwhere(~reached.all(axis=1))[0, 0])
            missing = np.flatnonzero(~reached[b]) + 1
            raise ValueError(
                f"{where(b)}agents {missing.tolist()} cannot be reached from the leader along "
                "directed links (leader -> pinned agents, then j -> i where L_ij < 0; "
                "agents numbered from 1)"
            )


def _input_eps(array) -> float:
    dtype = getattr(array, "dtype", None)
    if dtype is not None and np.issubdtype(dtype, np.floating) and np.finfo(dtype).bits < 64:
        return float(np.finfo(dtype).eps)
    return float(np.finfo(np.float64).eps)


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
