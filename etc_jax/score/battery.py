"""The battery: a versioned folder of cases, each a sweep config without mechanisms.

A battery folder (``sweeps/battery/v1``) holds ``battery.toml`` (its `version`,
`description` and the `hash` of its cases) and one TOML file per case: a sweep
config (docs/config.md) with no ``[[mechanism]]`` block and a ``[score]`` table:

    [score]
    replicates = 32          # scored replicates (full battery)
    quick_replicates = 8     # scored replicates with --quick (and tuning ones)
    tuning_replicates = 16   # replicates that choose a trade-off value (--tune)
    tuning_seed = 1110       # their seed; never the case's `seed`
    margin = "delay"         # optional: the channel field whose margin this case gives
    mechanism = { gain = 2.0 }  # optional: defaults for rules that have these fields

The battery's hash covers every case's parsed table (comments do not count) and
the metric names (`metrics.METRICS`), so that a changed case, seed or metric
gives another hash; `load_battery` refuses a folder whose hash is not the one
its ``battery.toml`` records, so that a change cannot keep the old version.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import tomllib
from pathlib import Path

from ..sweep.config import CHANNEL_FIELDS, ConfigError, SweepConfig, parse_config
from ..sweep.shipped import battery_root
from .metrics import METRICS

__all__ = ["Battery", "Case", "RELEASED", "battery_root", "load_battery", "battery_hash", "shipped_batteries"]


# The hash each released version of a shipped battery has: a shipped battery whose
# cases changed while its version stayed fails to load, even where its
# battery.toml records the new hash. A new version adds its line here.
RELEASED = {1: "3b52b37fc5867263"}
_SCORE_KEYS = {"replicates", "quick_replicates", "tuning_replicates", "tuning_seed", "margin", "mechanism"}


@dataclasses.dataclass(frozen=True)
class Case:
    """One case of a battery: its sweep table (without mechanisms) and how it is scored."""

    name: str
    description: str
    table: dict  # the sweep config's table, [score] removed
    replicates: int
    quick_replicates: int
    tuning_replicates: int
    seed: int
    tuning_seed: int
    margin: str | None = None  # a channel field (delay, dropout) whose robustness margin this case gives
    mechanism_defaults: tuple = ()  # (name, value) pairs given to rules that have the field

    @property
    def T(self) -> float:
        return float(self.table.get("T", 30.0))

    @property
    def events(self) -> str:
        events = self.table.get("events", "grid")
        return events if isinstance(events, str) else "+".join(events)

    def scored_replicates(self, quick: bool) -> int:
        return self.quick_replicates if quick else self.replicates

    def tuning_count(self, quick: bool) -> int:
        return self.quick_replicates if quick else self.tuning_replicates

    def config(self, mechanisms: list[dict], *, replicates: int, tuning: bool = False) -> SweepConfig:
        """The sweep config of this case for `mechanisms` ([[mechanism]] tables): the
        scored replicates (seed `seed`) or, with `tuning`, the tuning ones (seed
        `tuning_seed`)."""
        table = {**self.table, "mechanism": mechanisms, "replicates": replicates,
                 "seed": self.tuning_seed if tuning else self.seed,
                 "name": f"{self.name}-tuning" if tuning else self.name}
        return parse_config(table, source=f"battery case {self.name}")


@dataclasses.dataclass(frozen=True)
class Battery:
    """A checked battery: its folder name, version, cases (in file-name order) and hash."""

    name: str
    version: int
    description: str
    cases: tuple[Case, ...]
    hash: str
    source: str
    partial: bool = False  # some of the version's cases left out (`subset`)

    def subset(self, names) -> "Battery":
        """The battery with the cases `names` only (same version and hash, `partial` set)."""
        cases = tuple(self.case(n) for n in dict.fromkeys(names))
        return dataclasses.replace(self, cases=cases, partial=len(cases) < len(self.cases))

    def case(self, name: str) -> Case:
        """The case called `name`."""
        for case in self.cases:
            if case.name == name:
                return case
        raise ValueError(f"battery {self.name} has no case {name!r}; its cases: "
                         + ", ".join(c.name for c in self.cases))


def shipped_batteries() -> list[str]:
    """The names of the batteries shipped in sweeps/battery/ (e.g. ["v1"])."""
    root = battery_root()
    if not root.is_dir():
        return []
    return sorted(p.name for p in root.iterdir() if (p / "battery.toml").is_file())


def battery_hash(cases) -> str:
    """sha256 (16 hex digits) of the cases' tables, in name order, and the metric names."""
    content = {"cases": {c.name: {"table": c.table, "score": _score_table(c)} for c in sorted(cases, key=lambda c: c.name)},
               "metrics": list(METRICS)}
    return hashlib.sha256(json.dumps(content, sort_keys=True).encode()).hexdigest()[:16]


def _score_table(case: Case) -> dict:
    return {"replicates": case.replicates, "quick_replicates": case.quick_replicates,
            "tuning_replicates": case.tuning_replicates, "tuning_seed": case.tuning_seed,
            "margin": case.margin, "mechanism": dict(case.mechanism_defaults)}


def _read(path: Path) -> dict:
    try:
        with open(path, "rb") as f:
            return tomllib.load(f)
    except tomllib.TOMLDecodeError as err:
        raise ConfigError(f"{path}: not valid TOML: {err}") from None


def _positive_int(path, key, value):
    if isinstance(value, bool) or not isinstance(value, int) or value < 1:
        raise ConfigError(f"{path}: score.{key} must be a positive integer, got {value!r}")
    return value


def _case(path: Path) -> Case:
    data = _read(path)
    if "mechanism" in data:
        raise ConfigError(f"{path}: a battery case has no [[mechanism]] blocks (the scored rule is added)")
    if "score" not in data or not isinstance(data["score"], dict):
        raise ConfigError(f"{path}: score is required: a [score] table (replicates, quick_replicates, "
                          "tuning_replicates, tuning_seed)")
    score = data.pop("score")
    unknown = set(score) - _SCORE_KEYS
    if unknown:
        raise ConfigError(f"{path}: score.{sorted(unknown)[0]} is not a known key; known keys here: "
                          + ", ".join(sorted(_SCORE_KEYS)))
    for key in ("replicates", "quick_replicates", "tuning_replicates", "tuning_seed"):
        if key not in score:
            raise ConfigError(f"{path}: score.{key} is required")
    name = data.get("name")
    if name != path.stem:
        raise ConfigError(f"{path}: name must be the file's name {path.stem!r}, got {name!r}")
    seed = data.get("seed", 0)
    tuning_seed = score["tuning_seed"]
    if isinstance(tuning_seed, bool) or not isinstance(tuning_seed, int) or tuning_seed < 0:
        raise ConfigError(f"{path}: score.tuning_seed must be a nonnegative integer, got {tuning_seed!r}")
    if tuning_seed == seed:
        # Tuning replicates must never be the scored ones (docs/benchmark.md, "Protocol").
        raise ConfigError(f"{path}: score.tuning_seed = {tuning_seed} is the case's seed; "
                          "tuning replicates must differ from the scored ones")
    margin = score.get("margin")
    if margin is not None and margin not in CHANNEL_FIELDS:
        raise ConfigError(f"{path}: score.margin must be one of {', '.join(CHANNEL_FIELDS)}, got {margin!r}")
    defaults = score.get("mechanism", {})
    if not isinstance(defaults, dict):
        raise ConfigError(f"{path}: score.mechanism must be a table of defaults, got {defaults!r}")
    case = Case(name=name, description=str(data.get("description", "")), table=data,
                replicates=_positive_int(path, "replicates", score["replicates"]),
                quick_replicates=_positive_int(path, "quick_replicates", score["quick_replicates"]),
                tuning_replicates=_positive_int(path, "tuning_replicates", score["tuning_replicates"]),
                seed=seed, tuning_seed=tuning_seed, margin=margin,
                mechanism_defaults=tuple(sorted(defaults.items())))
    if margin is not None and not any(margin in block for block in _channels(data)):
        raise ConfigError(f"{path}: score.margin = {margin!r} but no [channel] block varies {margin}")
    # The case must parse as a sweep config with a rule added (a bad key fails now).
    case.config([{"kind": "open_loop"}], replicates=1)
    return case


def _channels(data):
    raw = data.get("channel", [])
    return raw if isinstance(raw, list) else [raw]


def load_battery(name_or_path="v1") -> Battery:
    """The battery named `name_or_path` (a shipped one, e.g. "v1", or a folder), checked:
    every case parses, and the hash of its cases is the one battery.toml records."""
    folder = Path(name_or_path)
    if not (folder / "battery.toml").is_file():
        shipped = battery_root() / str(name_or_path)
        if not (shipped / "battery.toml").is_file():
            raise ValueError(f"battery {str(name_or_path)!r}: not a folder with battery.toml nor a shipped "
                             f"battery ({', '.join(shipped_batteries()) or 'none found'})")
        folder = shipped
    head = _read(folder / "battery.toml")
    unknown = set(head) - {"version", "description", "hash"}
    if unknown:
        raise ConfigError(f"{folder / 'battery.toml'}: {sorted(unknown)[0]} is not a known key; "
                          "known keys here: description, hash, version")
    version = head.get("version")
    if isinstance(version, bool) or not isinstance(version, int) or version < 1:
        raise ConfigError(f"{folder / 'battery.toml'}: version must be a positive integer, got {version!r}")
    cases = tuple(_case(p) for p in sorted(folder.glob("*.toml")) if p.name != "battery.toml")
    if not cases:
        raise ConfigError(f"{folder}: a battery needs at least one case file beside battery.toml")
    digest = battery_hash(cases)
    recorded = head.get("hash")
    if recorded != digest:
        raise ConfigError(f"{folder / 'battery.toml'}: the cases' hash is {digest} but version {version} records "
                          f"{recorded!r}: a changed case, seed or metric needs a new version; bump version and "
                          f"set hash = \"{digest}\"")
    if folder.resolve().parent == battery_root().resolve():
        if folder.name != f"v{version}":
            raise ConfigError(f"{folder / 'battery.toml'}: a shipped battery's folder is v<version>, "
                              f"got {folder.name!r} for version {version}")
        if RELEASED.get(version) != digest:
            raise ConfigError(f"{folder / 'battery.toml'}: version {version} was released with hash "
                              f"{RELEASED.get(version)!r}, its cases now hash to {digest}: a changed battery is "
                              "a new version (a new folder and a line in etc_jax.score.battery.RELEASED)")
    return Battery(name=folder.name, version=version, description=str(head.get("description", "")),
                   cases=cases, hash=digest, source=str(folder))


def unchecked_hash(name_or_path) -> str:
    """The hash of a battery folder's cases as they are (what battery.toml should record)."""
    folder = Path(name_or_path)
    if not (folder / "battery.toml").is_file():
        folder = battery_root() / str(name_or_path)
    return battery_hash(tuple(_case(p) for p in sorted(folder.glob("*.toml")) if p.name != "battery.toml"))
