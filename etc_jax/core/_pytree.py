"""Frozen dataclasses that are also JAX pytrees.

Parameters (mechanisms, dynamics, scenarios) are small frozen dataclasses whose
numeric fields are pytree leaves, so that a grid over a parameter is just a batch
axis, and whose option fields (strings, flags) are static and part of the jit
cache key.

Trade-off taken: `jax.tree_util.register_dataclass` rebuilds objects through
`__init__`, which would run our input checks on tracers and on the placeholder
objects JAX puts in trees. We register by hand and rebuild with `object.__new__`,
so `__init__` (and its checks) runs only when a user constructs an object.

`Mechanism` and `Dynamics` subclasses get this treatment from their base class
(`__init_subclass__`), so a user never needs the decorator; applying it to a class
that already has it is a no-op, so decorated classes keep working.
"""

from __future__ import annotations

import dataclasses
import functools

import jax
import jax.numpy as jnp
import numpy as np

from .checks import is_not_numeric

__all__ = ["pytree_dataclass", "static_field", "concrete", "on_host", "array_module", "field_names",
           "is_static", "check_numeric"]

# Set in the class's own namespace once it is a registered pytree dataclass.
_MARK = "__etc_jax_pytree__"


def static_field(default=dataclasses.MISSING, **kwargs):
    """A dataclass field that is static (hashable, part of the jit cache key)."""
    metadata = dict(kwargs.pop("metadata", {}), static=True)
    return dataclasses.field(default=default, metadata=metadata, **kwargs)


def field_names(cls) -> tuple[str, ...]:
    return tuple(f.name for f in dataclasses.fields(cls))


def is_static(field) -> bool:
    return field.metadata.get("static", False)


def pytree_dataclass(cls=None, *, kw_only=False):
    """Make `cls` a frozen dataclass and register it as a pytree.

    Unknown keyword arguments raise `ValueError` naming the option and listing the
    valid ones, instead of the `TypeError` a plain dataclass gives. Idempotent: a
    class that is already one is returned unchanged. The types of the fields are
    checked by `check_numeric`, which the public bases (`Mechanism`, `Dynamics`)
    call at construction.
    """
    if cls is None:
        return functools.partial(pytree_dataclass, kw_only=kw_only)
    if cls.__dict__.get(_MARK, False):
        return cls
    cls = dataclasses.dataclass(frozen=True, kw_only=kw_only)(cls)
    setattr(cls, _MARK, True)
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

    @functools.wraps(original_init)
    def __init__(self, *args, **kwargs):
        unknown = sorted(set(kwargs) - names)
        if unknown:
            valid = f"valid options are: {', '.join(sorted(names))}" if names else "it takes no options"
            raise ValueError(f"{cls.__name__} has no option {unknown[0]!r}; {valid}")
        original_init(self, *args, **kwargs)

    cls.__init__ = __init__
    return cls


def check_numeric(obj):
    """Every numeric (non-static) field of `obj` a number, an array or None.

    Lists and tuples become float arrays (as pytree nodes they would not be leaves).
    Anything else (a string, a boolean, a dict, a list holding a string) raises a
    one-line ValueError naming the class and the field, at construction, instead of
    an error inside a trace or a silent 0 or 1. Static fields must be hashable
    (they are part of the jit cache key).
    """
    name_of = type(obj).__name__
    for field in dataclasses.fields(obj):
        value = getattr(obj, field.name)
        if is_static(field):
            try:
                hash(value)
            except TypeError:
                raise ValueError(
                    f"{name_of}.{field.name} is a fixed option and must be hashable "
                    f"(a string, number or flag), got {value!r}"
                ) from None
            continue
        if value is None or isinstance(value, jax.Array):  # tracers are jax.Arrays
            continue
        if is_not_numeric(value):
            pass  # the error below
        elif isinstance(value, (list, tuple)):
            try:
                value = np.asarray(value, dtype=float)
            except (TypeError, ValueError):
                value = None
            if value is not None:
                object.__setattr__(obj, field.name, value)
                continue
        elif isinstance(value, (int, float, np.number)):
            continue
        elif isinstance(value, np.ndarray) and value.dtype.kind in "iuf":
            continue
        raise ValueError(
            f"{name_of}.{field.name} must be a number or an array of numbers, "
            f"got {getattr(obj, field.name)!r}"
        )


def on_host(tree):
    """`tree` with each concrete array leaf as a numpy array; tracers (inside jit)
    stay as they are.

    Why: padding, slicing and comparing a batch's arrays is bookkeeping on small
    host data. Done with jax.numpy outside jit, each such op compiles a program of
    its own for every shape it meets (10-40 ms each on XLA:CPU, a dozen per new
    shape of a `simulate` call); numpy compiles nothing. On CPU the conversion is a
    view; on an accelerator it is one transfer of the inputs or results.
    """
    return jax.tree_util.tree_map(lambda a: a if isinstance(a, jax.core.Tracer) else np.asarray(a), tree)


def array_module(*values):
    """numpy for concrete values, jax.numpy when any is a tracer (see `on_host`)."""
    return jnp if any(isinstance(v, jax.core.Tracer) for v in values) else np


def concrete(value):
    """`value` as a numpy array, or None when it is a tracer (inside jit)."""
    if value is None:
        return None
    try:
        return np.asarray(value)
    except (jax.errors.TracerArrayConversionError, jax.errors.ConcretizationTypeError):
        return None
