"""Frozen dataclasses that are also JAX pytrees.

Parameters (mechanisms, dynamics, scenarios) are small frozen dataclasses whose
numeric fields are pytree leaves, so that a grid over a parameter is just a batch
axis, and whose option fields (strings, flags) are static and part of the jit
cache key.

Trade-off taken: `jax.tree_util.register_dataclass` rebuilds objects through
`__init__`, which would run our input checks on tracers and on the placeholder
objects JAX puts in trees. We register by hand and rebuild with `object.__new__`,
so `__init__` (and its checks) runs only when a user constructs an object.
"""

from __future__ import annotations

import dataclasses
import functools

import jax
import numpy as np

from .checks import check_numeric

__all__ = ["pytree_dataclass", "static_field", "concrete", "field_names"]


def static_field(default=dataclasses.MISSING, **kwargs):
    """A dataclass field that is static (hashable, part of the jit cache key)."""
    metadata = dict(kwargs.pop("metadata", {}), static=True)
    return dataclasses.field(default=default, metadata=metadata, **kwargs)


def field_names(cls) -> tuple[str, ...]:
    return tuple(f.name for f in dataclasses.fields(cls))


def pytree_dataclass(cls):
    """Make `cls` a frozen dataclass and register it as a pytree.

    Unknown keyword arguments raise `ValueError` naming the option and listing the
    valid ones, instead of the `TypeError` a plain dataclass gives; a numeric field
    (a leaf) given a string or a boolean raises `ValueError` naming the field
    (`etc_jax.checks`), before the class's own checks run.
    """
    cls = dataclasses.dataclass(frozen=True)(cls)
    fields = dataclasses.fields(cls)
    data = tuple(f.name for f in fields if not f.metadata.get("static", False))
    meta = tuple(f.name for f in fields if f.metadata.get("static", False))

    def flatten_with_keys(obj):
        children = [(jax.tree_util.GetAttrKey(n), getattr(obj, n)) for n in data]
        return children, tuple(getattr(obj, n) for n in meta)

    def flatten(obj):
        return [getattr(obj, n) for n in data], tuple(getattr(obj, n) for n in meta)

    def unflatten(aux, children):
        obj = object.__new__(cls)
        for name, value in zip(data, children):
            object.__setattr__(obj, name, value)
        for name, value in zip(meta, aux):
            object.__setattr__(obj, name, value)
        return obj

    jax.tree_util.register_pytree_with_keys(cls, flatten_with_keys, unflatten, flatten)

    original_init = cls.__init__
    names = {f.name for f in fields}
    by_name = {f.name: f for f in fields}

    @functools.wraps(original_init)
    def __init__(self, *args, **kwargs):
        unknown = sorted(set(kwargs) - names)
        if unknown:
            raise ValueError(
                f"{cls.__name__} has no option {unknown[0]!r}; "
                f"valid options are: {', '.join(sorted(names))}"
            )
        for field, value in [*zip(fields, args), *((by_name[k], v) for k, v in kwargs.items())]:
            if field.name in data:
                check_numeric(cls.__name__, field.name, value)
        original_init(self, *args, **kwargs)

    cls.__init__ = __init__
    return cls


def concrete(value):
    """`value` as a numpy array, or None when it is a tracer (inside jit)."""
    if value is None:
        return None
    try:
        return np.asarray(value)
    except (jax.errors.TracerArrayConversionError, jax.errors.ConcretizationTypeError):
        return None
