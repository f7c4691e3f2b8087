"""Reading a TOML config's values with one-line errors.

`read_toml` reads the file; `TableReader` checks its values key by key. Every
problem raises `ConfigError` (a ValueError) naming the file and the key.
"""

from __future__ import annotations

import math
import tomllib
from pathlib import Path

__all__ = ["ConfigError", "TableReader", "read_toml"]


class ConfigError(ValueError):
    """A config that cannot run: one line naming the file and the key."""


def read_toml(path) -> tuple[dict, str]:
    """The file's TOML table and the name messages give it; a clear error if unreadable."""
    path = _shown(Path(path))
    try:
        with open(path, "rb") as f:
            data = tomllib.load(f)
    except FileNotFoundError:
        raise ConfigError(f"{path}: no such config file") from None
    except tomllib.TOMLDecodeError as err:
        raise ConfigError(f"{path}: not valid TOML: {err}") from None
    return data, str(path)


def _shown(path: Path) -> Path:
    """The path relative to the working directory when it lies below it.

    Messages and meta.json then say `sweeps/default.toml`, not a path that only
    exists on the machine that ran it.
    """
    try:
        return path.resolve().relative_to(Path.cwd().resolve())
    except ValueError:
        return path


class TableReader:
    """Reads the values of a TOML table key by key; every reader returns the value
    checked (and, for numbers, as a float) or raises `ConfigError` naming `source`
    and the key, e.g. ``sweeps/x.toml: tune.steps must be at least 1, got 0``.

    The sweep config's parser is one; a tool with a table of its own in a sweep
    config (`etc_jax.tune.load_tune_config`, the [tune] table) reads it with one.
    """

    def __init__(self, source: str):
        self.source = source

    def fail(self, key, message):
        """Raise the `ConfigError` "<source>: <key> <message>"."""
        raise ConfigError(f"{self.source}: {key} {message}")

    def number(self, key, value, *, positive=False, nonnegative=False):
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            self.fail(key, f"must be a number, got {value!r}")
        if not math.isfinite(value):
            self.fail(key, f"must be finite, got {value!r}")
        if positive and value <= 0:
            self.fail(key, f"must be positive, got {value!r}")
        if nonnegative and value < 0:
            self.fail(key, f"must be nonnegative, got {value!r}")
        return float(value)

    def integer(self, key, value, *, minimum=None):
        if isinstance(value, bool) or not isinstance(value, int):
            self.fail(key, f"must be an integer, got {value!r}")
        if minimum is not None and value < minimum:
            self.fail(key, f"must be at least {minimum}, got {value!r}")
        return value

    def string(self, key, value, choices=None):
        if not isinstance(value, str):
            self.fail(key, f"must be a string, got {value!r}")
        if choices is not None and value not in choices:
            self.fail(key, f"must be one of {', '.join(map(repr, choices))}, got {value!r}")
        return value

    def distinct(self, key, values):
        """`values` (a grid axis) with no value twice: a repeated grid point would run the
        same replicates twice and count each of them twice in summary.csv."""
        seen = set()
        for v in values:
            if v in seen:
                self.fail(key, f"has {v!r} twice; a grid axis lists each value once")
            seen.add(v)
        return values

    def boolean(self, key, value):
        if not isinstance(value, bool):
            self.fail(key, f"must be true or false, got {value!r}")
        return value

    def interval(self, key, value):
        if not (isinstance(value, list) and len(value) == 2):
            self.fail(key, f"must be a range [low, high], got {value!r}")
        low, high = (self.number(key, v) for v in value)
        if low > high:
            self.fail(key, f"must have low <= high, got {value!r}")
        return (low, high)

    def table(self, key, value):
        if not isinstance(value, dict):
            self.fail(key, f"must be a table, got {value!r}")
        return value

    def known(self, key, table, allowed):
        for name in table:
            if name not in allowed:
                where = f"{key}.{name}" if key else name
                self.fail(where, f"is not a known key; known keys here: {', '.join(sorted(allowed))}")
