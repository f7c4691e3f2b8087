"""The scoring protocol: which rule runs on which replicates, at which parameters.

A rule (`Entry`) is scored on a case at its given parameters, or, with tuning,
at the value of its trade-off parameter (`Mechanism.tradeoff`) chosen on the
case's tuning replicates: among `TUNE_POINTS` values spread over the declared
range, the one with the fewest broadcasts (median broadcasts per agent per
second over settled, unflagged runs) whose settled share is at least
`TUNE_SHARE`; where none qualifies the rule is scored at its given parameters
and the case says so. The scored replicates are then run afresh: they come
from the case's `seed`, the tuning replicates from its `tuning_seed`, which a
battery may not set equal (`battery.Case`), so tuning never sees a scored
replicate (each replicate's draws are keyed by (seed, replicate)).
"""

from __future__ import annotations

import dataclasses
import functools
import json
import math
from pathlib import Path

import numpy as np
import pandas as pd

from .. import mechanisms
from ..core import plugins
from ..sweep.config import ConfigError, read_toml
from ..sweep.runner import run_sweep
from .battery import Case

__all__ = ["Entry", "CaseResult", "TUNE_POINTS", "TUNE_SHARE", "parse_entry", "builtin_entries", "builtin_kinds", "tune_values",
           "choose", "score_case"]

TUNE_POINTS = 6  # trade-off values tried per case
TUNE_SHARE = 0.95  # the settled share a tuned value must keep on the tuning replicates


@dataclasses.dataclass(frozen=True)
class Entry:
    """A rule to score: its kind (built-in or "module:Class"), label and given parameters."""

    kind: str
    label: str
    parameters: tuple = ()  # (name, value) pairs

    @property
    def cls(self):
        return mechanisms.get(self.kind)

    @property
    def tradeoff(self):
        return getattr(self.cls, "tradeoff", None)

    def describe(self) -> str:
        return ",".join(f"{k}={_text(v)}" for k, v in self.parameters) or "defaults"

    def table(self, case: Case, override: dict | None = None) -> dict:
        """The [[mechanism]] table on `case`: the case's defaults for fields the rule
        has and the entry does not set, then the entry's parameters, then `override`."""
        fields = {f.name for f in dataclasses.fields(self.cls)}
        given = dict(self.parameters)
        defaults = {k: v for k, v in case.mechanism_defaults if k in fields and k not in given}
        table = {"kind": self.kind, "label": self.label, **defaults, **given}
        for name, value in (override or {}).items():
            table.pop(name, None)
            table[name] = value
        return table


def _text(value) -> str:
    return f"{value:g}" if isinstance(value, float) else str(value)


def _value(text: str):
    text = text.strip()
    for convert in (int, float):
        try:
            return convert(text)
        except ValueError:
            pass
    if text.lower() in ("true", "false"):
        return text.lower() == "true"
    return text


def _parameters(where: str, text: str) -> tuple:
    out = []
    for part in filter(None, text.split(",")):
        name, sep, value = part.partition("=")
        if not sep or not name.strip():
            raise ValueError(f"{where}: parameters are name=value separated by commas, got {part!r}")
        out.append((name.strip(), _value(value)))
    return tuple(out)


def parse_entry(text: str) -> list[Entry]:
    """The rules a command-line argument names: a built-in kind with parameters
    ("constant_threshold:rho=0.05,margin=2"), a plugin ("my_rules:MyRule", with
    ":sigma=0.1" after it for parameters), or a TOML file whose [[mechanism]]
    blocks are the rules (as in a sweep config; fixed values only)."""
    if text.endswith(".toml"):
        data, source = read_toml(text)
        blocks = data.get("mechanism")
        blocks = [blocks] if isinstance(blocks, dict) else blocks
        if not isinstance(blocks, list) or not blocks:
            raise ConfigError(f"{source}: mechanism must be one or more [[mechanism]] tables")
        out = []
        for i, block in enumerate(blocks):
            if not isinstance(block, dict) or "kind" not in block:
                raise ConfigError(f"{source}: mechanism[{i}].kind is required")
            extra = {k: v for k, v in block.items() if k not in ("kind", "label")}
            for name, value in extra.items():
                if isinstance(value, dict):
                    raise ConfigError(f"{source}: mechanism[{i}].{name}: a scored rule has fixed parameters, "
                                      f"not draws or grids")
            _check_kind(f"{source}: mechanism[{i}].kind", block["kind"])
            out.append(Entry(block["kind"], str(block.get("label", block["kind"])), tuple(extra.items())))
        return out
    head, sep, rest = text.partition(":")
    if head in mechanisms.registry():
        kind, params = head, rest
    elif sep:
        # module:Class[:parameters]
        attribute, _, params = rest.partition(":")
        kind = f"{head}:{attribute}"
    else:
        raise ValueError(f"{text!r}: not a built-in kind ({', '.join(sorted(mechanisms.registry()))}), "
                         "a plugin 'module:Class' nor a .toml file")
    _check_kind(text, kind)
    parameters = _parameters(text, params)
    label = kind.rsplit(":", 1)[-1] if plugins.is_import_path(kind) else kind
    if parameters:
        label += "(" + ",".join(f"{k}={_text(v)}" for k, v in parameters) + ")"
    return [Entry(kind, label, parameters)]


def _check_kind(where, kind):
    try:
        mechanisms.get(kind)
    except ValueError as err:
        raise ValueError(f"{where}: {err}") from None


def builtin_kinds() -> list[str]:
    """The kinds of the package's own rules (the registry also holds imported plugins' kinds)."""
    return sorted(kind for kind, cls in mechanisms.registry().items() if cls.__module__.startswith("etc_jax."))


def builtin_entries() -> list[Entry]:
    """Every built-in rule at its defaults."""
    return [Entry(kind, kind) for kind in builtin_kinds()]


def tune_values(tradeoff, points: int = TUNE_POINTS) -> list[float]:
    """`points` values spread over the trade-off's range (log or linear spacing), ends included."""
    if tradeoff.scale == "log":
        values = np.geomspace(tradeoff.low, tradeoff.high, points)
    else:
        values = np.linspace(tradeoff.low, tradeoff.high, points)
    return [float(f"{v:.4g}") for v in values]


def _usable(entry: Entry, case: Case, name: str, values) -> list[float]:
    """The values the rule accepts at the case's step: a value it rejects (a period
    that is no multiple of dt on grid events) is moved to the nearest multiple of
    dt, or dropped where that is rejected too."""
    dt = case.table.get("dt", 1e-3)
    dt = dt[0] if isinstance(dt, list) else dt
    events = case.table.get("events", "grid")
    grid = "grid" in ([events] if isinstance(events, str) else events)
    fixed = {k: v for k, v in entry.table(case).items() if k not in ("kind", "label", name)}
    out = []
    for value in values:
        for candidate in (value, max(1, round(value / dt)) * dt):
            candidate = float(f"{candidate:.6g}")
            try:
                mechanism = entry.cls(**fixed, **{name: candidate})
                if grid:
                    mechanism.check_step(dt)
            except (TypeError, ValueError):
                continue
            if candidate not in out:
                out.append(candidate)
            break
    return out


def choose(runs: pd.DataFrame, name: str, share: float = TUNE_SHARE):
    """(the chosen value, per value (settled share, median broadcast rate)) from tuning runs
    with a column `name`: the fewest broadcasts among values whose settled share is at
    least `share`, None where none is."""
    table = {}
    for value, group in runs.groupby(name):
        settled = group["settled"].astype(bool)
        good = group[settled & ~group["zeno_suspected"].astype(bool)]["broadcast_rate"]
        table[float(value)] = (float(settled.mean()), float(good.median()) if len(good) else math.nan)
    qualifying = [(r, v) for v, (s, r) in table.items() if s >= share and math.isfinite(r)]
    chosen = min(qualifying)[1] if qualifying else None
    return chosen, table


@dataclasses.dataclass
class CaseResult:
    """A rule on one case: its scored runs, the parameters they ran at, and the tuning."""

    entry: Entry
    case: Case
    runs: pd.DataFrame
    parameters: str  # as scored, e.g. "rho=0.0631 (tuned)"
    tuning: dict | None  # None without tuning; else the tuning record (values, chosen, seeds)


def _sweep(config, folder: Path, *, executor, progress, reuse):
    """The runs of `config`: its sweep in `folder` (chunks kept, so a rerun of the same
    package resumes), or with `reuse` the runs.csv an earlier sweep of the same config
    left there, whatever package made it (to rebuild tables and reports)."""
    if reuse and (folder / "runs.csv").is_file() and (folder / "meta.json").is_file():
        earlier = json.loads((folder / "meta.json").read_text())["config"]
        if json.dumps(earlier, sort_keys=True, default=str) == json.dumps(
                json.loads(json.dumps(config.as_dict(), default=str)), sort_keys=True, default=str):
            return pd.read_csv(folder / "runs.csv")
    return run_sweep(config, folder, progress=progress, executor=executor, figures=False).runs


def score_case(entry: Entry, case: Case, *, work: Path, quick=False, tune=False, executor=None,
               progress=False, reuse=False) -> CaseResult:
    """Run `entry` on `case` (tuning first where asked and declared) and return its scored runs.

    Sweeps run in folders under `work` (`_sweep`)."""
    work = Path(work)
    sweep = functools.partial(_sweep, executor=executor, progress=progress, reuse=reuse)
    override, tuning = {}, None
    tradeoff = entry.tradeoff if tune else None
    if tradeoff is not None:
        values = _usable(entry, case, tradeoff.name, tune_values(tradeoff))
        table = entry.table(case)
        table.pop(tradeoff.name, None)
        table["grid"] = {tradeoff.name: values}
        config = case.config([table], replicates=case.tuning_count(quick), tuning=True)
        chosen, per_value = choose(sweep(config, work / "tuning"), tradeoff.name)
        # runs.csv holds the values as the config's dtype rounded them: back to the grid's.
        nearest = lambda v: min(values, key=lambda g: abs(g - v))  # noqa: E731
        per_value = {nearest(v): row for v, row in per_value.items()}
        chosen = None if chosen is None else nearest(chosen)
        tuning = {"parameter": tradeoff.name, "values": per_value, "chosen": chosen,
                  "seed": config.seed, "replicates": config.replicates, "share": TUNE_SHARE}
        if chosen is not None:
            override = {tradeoff.name: chosen}
    elif tune:
        tuning = {"parameter": None}
    config = case.config([entry.table(case, override)], replicates=case.scored_replicates(quick))
    if tuning is not None:
        tuning["scored_seed"] = config.seed
    runs = sweep(config, work / "scored")
    if override:
        parameters = ",".join(f"{k}={_text(v)}" for k, v in override.items()) + " (tuned)"
    elif tuning is not None and tuning.get("parameter"):
        parameters = entry.describe() + " (tuning: none qualified)"
    elif tuning is not None:
        parameters = entry.describe() + " (no trade-off declared)"
    else:
        parameters = entry.describe()
    return CaseResult(entry, case, runs, parameters, tuning)
