"""The inputs every constructor shares: numeric arrays, batch sizes, states and dynamics."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

from ..dynamics import Pendulum, check_dynamics

__all__ = ["default_float", "device_array", "as_float_array", "float_arrays", "checked_dynamics",
           "agent_arrays_batch", "dynamics_leaves", "states"]


def default_float():
    """float32, or float64 when jax's x64 mode is on."""
    return jnp.result_type(float)


def states(arrays, dynamics, n, batch, also=None) -> dict:
    """The Scenario fields every constructor builds the same way: x and v (N,), leader_x
    and leader_v (), and the arrays named in `also` ({name: per-scenario shape}, e.g.
    pinning (N,)), taken from the checked float64 `arrays`, broadcast to the batch
    (a leading axis of `batch`; none for None) and cast to the default float on the
    host; and `dynamics` with its leaves checked, cast and broadcast (`dynamics_leaves`)."""
    dtype = default_float()
    lead = () if batch is None else (batch,)
    shapes = {"x": (n,), "v": (n,), "leader_x": (), "leader_v": (), **(also or {})}
    fields = {name: device_array(np.broadcast_to(arrays[name], lead + shape), dtype)
              for name, shape in shapes.items()}
    fields["dynamics"] = dynamics_leaves(dynamics, n, batch, dtype)
    return fields


def checked_dynamics(dynamics):
    """`dynamics`, or the default `Pendulum()` for None, after `check_dynamics`."""
    dynamics = Pendulum() if dynamics is None else dynamics
    check_dynamics(dynamics)
    return dynamics


def float_arrays(**named) -> dict:
    """Each named input as a finite float64 numpy array (`as_float_array`), in order."""
    return {name: as_float_array(name, value) for name, value in named.items()}


def device_array(value, dtype):
    """A numpy array as a JAX array of `dtype`, cast on the host: casting a JAX array
    (jnp.asarray(value, dtype=...)) would compile a conversion for every shape."""
    return jnp.asarray(np.asarray(value, dtype=dtype))


def as_float_array(name, value):
    """`value` as a float64 numpy array, or a ValueError naming `name` (not numeric, or
    a non-finite entry and where)."""
    try:
        array = np.asarray(value, dtype=np.float64)
    except (TypeError, ValueError) as err:
        raise ValueError(f"{name} must be numeric: {err}") from None
    bad = ~np.isfinite(array)
    if bad.any():
        where = np.argwhere(bad)[0]
        raise ValueError(f"{name} has non-finite entries (first at index {tuple(where.tolist())})")
    return array


def agent_arrays_batch(arrays, per_agent, n, source, batches) -> int | None:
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


def dynamics_leaves(dynamics, n, batch, dtype):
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

