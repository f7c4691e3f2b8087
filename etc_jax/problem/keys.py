"""The one rule for per-scenario random keys: scenario r of a batch draws from
fold_in(key, r) (a single scenario is r = 0), whatever draws (the channel's
dropouts and noise, a switching scenario's random order); each user folds in a
stream of its own on top.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

__all__ = ["scenario_keys"]


def scenario_keys(key, batch):
    """(batch, 2) uint32 key data of scenario r = 0..batch-1: fold_in(key, r) for one
    key, or the keys themselves for a batch of them (one per scenario)."""
    key = jnp.asarray(key) if not isinstance(key, jax.Array) else key
    if jnp.issubdtype(key.dtype, jax.dtypes.prng_key):
        data = jax.random.key_data(key)
    elif key.dtype == jnp.uint32 and key.ndim >= 1 and key.shape[-1] == 2:
        data = key
    else:
        raise ValueError(f"key must be a jax.random.key (or a batch of them), got dtype {key.dtype} "
                         f"and shape {key.shape}")
    if data.ndim == 1:
        base = jax.random.wrap_key_data(data)
        return jax.random.key_data(jax.vmap(lambda r: jax.random.fold_in(base, r))(jnp.arange(batch)))
    if data.ndim != 2 or data.shape[0] != batch:
        raise ValueError(f"key must be one key or one per scenario ({batch}), got {data.shape[:-1]} keys")
    return data
