"""Names a sweep config may write for a mechanism, a dynamics model or a topology family.

A `Registry` maps names to objects (classes, or builder functions). It is a value:
`register` returns a new registry with one more entry and changes nothing, so the
built-in names are exactly the ones their package lists explicitly, and a class
defined anywhere else (a test, a notebook) is never a name unless it is registered
in a registry that is then passed on. Anything outside the package is named by
import path instead, "module:attribute" (`etc_jax.core.plugins`), which `get` resolves
and checks like a registered name.

    MECHANISMS = Registry("mechanism kind", "kinds", is_mechanism, "a Mechanism subclass",
                          "my_module:MyRule").register("adaptive", AdaptiveETM)
    MECHANISMS.get("adaptive")                 # AdaptiveETM
    MECHANISMS.get("my_rules:RelativePosition")
    MECHANISMS.get("zhao")                     # ValueError: unknown mechanism kind 'zhao'; known kinds: ...
"""

from __future__ import annotations

import dataclasses
from types import MappingProxyType
from typing import Callable, Generic, Mapping, TypeVar

from . import plugins

__all__ = ["Registry", "subclass_of"]

T = TypeVar("T")


def subclass_of(base: type) -> Callable[[object], bool]:
    """A test for `Registry.accepts`: the object is a subclass of `base`."""
    return lambda obj: isinstance(obj, type) and issubclass(obj, base)


@dataclasses.dataclass(frozen=True)
class Registry(Generic[T]):
    """Registered names -> objects, plus objects named by import path.

    `noun` names one entry in messages ("mechanism kind"), `plural` several
    ("kinds"); `accepts` tells whether an object loaded by import path is one
    (`expected` says what it should be, "a Mechanism subclass"); `example` is an
    import path shown in the unknown-name message.
    """

    noun: str
    plural: str
    accepts: Callable[[object], bool]
    expected: str
    example: str
    entries: Mapping[str, T] = dataclasses.field(default_factory=lambda: MappingProxyType({}))

    def register(self, name: str, obj: T) -> Registry[T]:
        """A registry with `obj` under `name` added; a ValueError if the name is taken
        by another object or `obj` is not what this registry holds."""
        if not isinstance(name, str) or not name or plugins.is_import_path(name):
            raise ValueError(f"a {self.noun} must be a non-empty name without ':', got {name!r}")
        if not self.accepts(obj):
            raise ValueError(f"{self.noun} {name!r}: {obj!r} is not {self.expected}")
        known = self.entries.get(name)
        if known is not None and known is not obj:
            raise ValueError(f"{self.noun} {name!r} is already registered by {_qualified(known)}")
        return dataclasses.replace(self, entries=MappingProxyType({**self.entries, name: obj}))

    def register_all(self, entries: Mapping[str, T]) -> Registry[T]:
        """A registry with every name -> object of `entries` added (`register` each)."""
        registry = self
        for name, obj in entries.items():
            registry = registry.register(name, obj)
        return registry

    def get(self, name: str) -> T:
        """The object registered under `name`, or named by import path "module:attribute";
        a one-line ValueError otherwise."""
        if plugins.is_import_path(name):
            obj = plugins.load(name)
            if not self.accepts(obj):
                raise ValueError(f"{name!r} is not {self.expected} (got {obj!r})")
            return obj
        if name not in self.entries:
            raise ValueError(f"unknown {self.noun} {name!r}; known {self.plural}: {', '.join(sorted(self.entries))} "
                             f"(or name one by import path, {self.example!r})")
        return self.entries[name]

    def names(self) -> tuple[str, ...]:
        """The registered names, in the order they were registered."""
        return tuple(self.entries)

    def __contains__(self, name) -> bool:
        return name in self.entries

    def as_dict(self) -> dict[str, T]:
        """A copy of the registered names -> objects."""
        return dict(self.entries)


def _qualified(obj) -> str:
    return f"{getattr(obj, '__module__', '?')}.{getattr(obj, '__qualname__', repr(obj))}"
