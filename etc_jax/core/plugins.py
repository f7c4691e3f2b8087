"""Plugins named by import path: "module:attribute".

A sweep config may name a mechanism, a dynamics model or a topology builder that
lives outside the package, e.g. ``kind = "my_rules:RelativePosition"``. The module
is imported with `importlib.import_module` (so it must be importable: installed,
or on `sys.path`, which for a command run as ``python -m ...`` includes the
working directory) and the attribute is read from it. Importing a module runs
its code: a config that names a plugin runs that plugin.

Every failure is a ValueError that says what was asked for and why it failed;
the sweep config adds the file and the key.
"""

from __future__ import annotations

import importlib
import inspect
from pathlib import Path

__all__ = ["is_import_path", "load", "source_file"]


def is_import_path(name) -> bool:
    """Whether `name` has the form "module:attribute"."""
    return isinstance(name, str) and ":" in name and not name.startswith("paper:")


def load(path: str):
    """The object named by "module:attribute" (dots allowed on both sides)."""
    module_name, _, attribute = path.partition(":")
    if not module_name or not attribute:
        raise ValueError(f"{path!r} is not an import path of the form 'module:name'")
    try:
        module = importlib.import_module(module_name)
    except ImportError as err:
        raise ValueError(f"{path!r}: cannot import module {module_name!r} ({err})") from None
    except Exception as err:  # noqa: BLE001 - the plugin's own error (e.g. a rule without a trigger)
        raise ValueError(f"{path!r}: importing module {module_name!r} failed: "
                         f"{type(err).__name__}: {err}") from None
    obj = module
    for part in attribute.split("."):
        if not hasattr(obj, part):
            raise ValueError(f"{path!r}: module {module_name!r} has no attribute {attribute!r}")
        obj = getattr(obj, part)
    return obj


def source_file(obj) -> Path | None:
    """The file that defines `obj` (a class or function), or None if it has none."""
    try:
        name = inspect.getsourcefile(obj)
    except TypeError:
        return None
    return Path(name).resolve() if name else None
