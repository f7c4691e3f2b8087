"""Sweep configs: TOML files read with `tomllib`, checked key by key.

Every problem (unknown key, wrong type, impossible value) raises `ConfigError`
(a ValueError) naming the file and the key, e.g.
``sweeps/x.toml: topology.agents must be a positive integer or a list of them, got 0``.
The format is documented in the README ("Sweep configs").
"""

from __future__ import annotations

import dataclasses
import math
import re

from ..problem import dynamics as dynamics_models
from .. import mechanisms
from ..core import plugins
from ..core._pytree import field_names
from ..problem.channel import FIELDS as channel_fields
from ..core.checks import is_not_numeric, whole_steps
from ..problem.graphs import PAPER_INITIAL_RANGE
from ..mechanisms import BaselineControlled
from ..problem.scenario import SWITCHING_ORDERS
from ..simulation.simulator import EVENTS, MAX_EVENTS_PER_STEP, METHODS, SETTLING_TOLERANCE
from ..simulation.time_grid import grid_steps
from ..problem.topologies import DIRECTED_FAMILIES, FAMILIES, USES_P, check_builder
from .reader import ConfigError, TableReader, read_toml

__all__ = ["ConfigError", "SweepConfig", "TopologySpec", "MechanismSpec", "ChannelSpec", "Draw", "load_config",
           "parse_config", "read_toml", "CHANNEL_FIELDS"]

PAPER_FAMILIES = ("paper:G1", "paper:G2")
DTYPES = ("float32", "float64")
DISTRIBUTIONS = ("uniform", "loguniform", "choice")
# The keys of a [channel] block (etc_jax.Channel's fields); columns channel_<key>.
CHANNEL_FIELDS = channel_fields


@dataclasses.dataclass(frozen=True)
class Draw:
    """A parameter drawn per replicate: uniform, loguniform or choice."""

    distribution: str
    values: tuple
    per_agent: bool = False  # one draw per agent (dynamics parameters; leader first)

    def bounds(self):
        return (min(self.values), max(self.values))

    def describe(self):
        out = {self.distribution: list(self.values)}
        if self.per_agent:
            out["per_agent"] = True
        return out


@dataclasses.dataclass(frozen=True)
class TopologySpec:
    family: str
    agents: tuple[int, ...]
    p: float = 0.5
    neighbours: int = 4
    weights: tuple[float, float] = (1.0, 5.0)
    informed: float = 1  # a count (integer) or a fraction of the agents (0 < f < 1)
    leader_weight: tuple[float, float] = (1.0, 5.0)
    label: str = ""
    directed: bool = False
    switching: tuple | None = None  # (graphs K, dwell in seconds, order), None: one fixed graph

    @property
    def is_paper(self):
        return self.family in PAPER_FAMILIES

    @property
    def is_plugin(self):
        """The family is a builder named by import path ("module:function")."""
        return plugins.is_import_path(self.family)

    def informed_count(self, agents: int) -> int:
        """Followers linked to the leader: the count, or the fraction rounded up."""
        if isinstance(self.informed, int):
            return self.informed
        return max(1, math.ceil(self.informed * agents))

    def name(self):
        if self.label:
            return self.label
        directed = ",directed" if self.directed else ""
        if self.switching is not None:
            graphs, dwell, order = self.switching
            directed += f",switching={graphs}x{dwell:g}s {order}"
        if self.family in USES_P:
            extra = f",k={self.neighbours}" if self.family == "small_world" else ""
            return f"{self.family}(p={self.p:g}{extra}{directed})"
        return f"{self.family}({directed[1:]})" if directed else self.family


@dataclasses.dataclass(frozen=True)
class MechanismSpec:
    kind: str
    label: str
    fixed: dict  # parameter -> value (numbers, strings)
    drawn: dict  # parameter -> Draw
    grid: dict  # parameter -> tuple of values; cartesian product

    @property
    def cls(self):
        return mechanisms.get(self.kind)

    def grid_points(self) -> list[dict]:
        return grid_product(self.grid)


@dataclasses.dataclass(frozen=True)
class ChannelSpec:
    """One [channel] block: fixed values, draws per replicate, and lists (a grid,
    their cartesian product)."""

    fixed: dict
    drawn: dict
    grid: dict

    def grid_points(self) -> list[dict]:
        return grid_product(self.grid, base=self.fixed)


@dataclasses.dataclass(frozen=True)
class SweepConfig:
    """A checked sweep config (`load_config`, `parse_config`); its keys are in docs/config.md."""

    name: str
    seed: int
    replicates: int
    T: float
    dt: tuple[float, ...]
    dtype: str
    chunk: int
    method: str
    tol: float
    topologies: tuple[TopologySpec, ...]
    initial_position: tuple[float, float]
    initial_velocity: tuple[float, float]
    dynamics_model: str
    dynamics_fixed: dict
    dynamics_drawn: dict
    mechanisms: tuple[MechanismSpec, ...]
    reference: str | None
    description: str = ""
    source: str = "<config>"
    channels: tuple = ()  # ChannelSpec blocks; () is the ideal channel (no channel columns)
    events: tuple[str, ...] = ("grid",)  # trigger modes, a grid axis like dt ("grid", "located")
    max_events_per_step: int = MAX_EVENTS_PER_STEP  # located events: the cap per grid step and scenario
    # method = "dopri5" only (None: `simulate`'s defaults): tolerances and the bound of
    # sub-steps per grid step (docs/integration.md)
    rtol: float | None = None
    atol: float | None = None
    max_substeps: int | None = None
    # The event log (docs/semantics/event-log.md): the first `keep_events` replicates
    # of every grid point keep their first `event_log_size` events (events.csv.gz); 0: none.
    keep_events: int = 0
    event_log_size: int = 4096

    def method_arguments(self) -> dict:
        """`simulate`'s method, rtol, atol and max_substeps as this config sets them."""
        extra = {k: getattr(self, k) for k in ("rtol", "atol", "max_substeps") if getattr(self, k) is not None}
        return dict(method=self.method, **extra)

    def channel_blocks(self) -> list:
        """(block index, its grid points) of every [channel] block; [None] without a channel."""
        if not self.channels:
            return [None]
        return [(i, tuple(spec.grid_points())) for i, spec in enumerate(self.channels)]

    def plugins(self) -> tuple[str, ...]:
        """Every import path the config names (mechanisms, dynamics, topologies)."""
        names = [m.kind for m in self.mechanisms] + [self.dynamics_model] + [t.family for t in self.topologies]
        return tuple(dict.fromkeys(n for n in names if plugins.is_import_path(n)))

    def with_overrides(self, **changes):
        return dataclasses.replace(self, **{k: v for k, v in changes.items() if v is not None})

    def as_dict(self):
        """A JSON-able description of the config as run."""
        def plain(value):
            if isinstance(value, Draw):
                return value.describe()
            if dataclasses.is_dataclass(value):
                return {f.name: plain(getattr(value, f.name)) for f in dataclasses.fields(value)}
            if isinstance(value, dict):
                return {k: plain(v) for k, v in value.items()}
            if isinstance(value, (list, tuple)):
                return [plain(v) for v in value]
            return value

        out = plain(self)
        out.pop("source")
        return out


def load_config(path) -> SweepConfig:
    """The checked `SweepConfig` of the TOML file at `path`; a `ConfigError` if it cannot run."""
    data, source = read_toml(path)
    return parse_config(data, source=source)


def parse_config(data: dict, source: str = "<config>") -> SweepConfig:
    """The checked `SweepConfig` of a config's table `data`; messages name `source`."""
    return _Parser(source).config(data)


def grid_product(grid: dict, base: dict | None = None) -> list[dict]:
    """The cartesian product of a grid {name: values}: one dict per combination, each
    `base`'s entries and one value per name, the first name varying slowest (the
    order of nested loops, as `itertools.product`); [base] for an empty grid. The
    one product of the configs: mechanism grids, channel grids, corners of draws."""
    points = [dict(base or {})]
    for name, values in grid.items():
        points = [{**pt, name: v} for pt in points for v in values]
    return points


def _corners(drawn: dict) -> list[dict]:
    """Every combination of the draws' bounds ({} without draws): where a check of
    the values drawn is made before anything runs."""
    return grid_product({name: draw.bounds() for name, draw in drawn.items()})


def check_default_gains(config: SweepConfig):
    """A ConfigError where a rule with the baseline controller and no `gain` can have
    no spectral default margin * 2 rho_f / lambda_min(...) (`BaselineControlled.check_scenario`)
    and the config alone shows it: dynamics whose rho_f is 0 or infinite at some
    corner of their draws, or switching digraphs. Found while binding, it was a
    traceback after other chunks had run. Not part of `parse_config`: the Lipschitz
    constants are JAX expressions, and parsing starts no JAX backend (so that
    `etc_jax.use_loop_kernels()` may still follow it); `run_sweep` and the command
    line call it before any chunk."""
    uses_default = [(i, spec) for i, spec in enumerate(config.mechanisms)
                    if issubclass(spec.cls, BaselineControlled) and spec.cls.bind is BaselineControlled.bind
                    and not {"gain"} & (set(spec.fixed) | set(spec.drawn) | set(spec.grid))]
    if not uses_default:
        return
    cls = dynamics_models.get(config.dynamics_model)
    rule = uses_default[0][1].cls
    problem = ""
    for corner in _corners(config.dynamics_drawn):
        problem = rule.default_gain_problem(cls(**{**config.dynamics_fixed, **corner}))
        if problem:
            if corner:
                problem += " (at " + ", ".join(f"dynamics.{n} = {v:g}" for n, v in corner.items()) + ")"
            break
    switching = [t.name() for t in config.topologies if t.directed and t.switching is not None]
    if not problem and switching:
        problem = f"topology {switching[0]}: {rule.default_gain_problem(directed_switching=True)}"
    if problem:
        i, spec = uses_default[0]
        raise ConfigError(f"{config.source}: mechanism[{i}].gain is required ({spec.kind}): {problem}; "
                          "set gain = a positive number")


class _Parser(TableReader):
    """The sections of a sweep config, each read and checked by one method."""

    # The top-level keys; each section below reads and checks some of them.
    TOP_KEYS = frozenset({"name", "description", "seed", "replicates", "T", "dt", "dtype", "chunk", "method",
                          "tol", "reference", "topology", "initial", "dynamics", "mechanism", "channel", "events",
                          "max_events_per_step", "rtol", "atol", "max_substeps", "keep_events",
                          "event_log_size"})

    def config(self, data):
        """The whole config, section after section (a later section may depend on an
        earlier one's values: the dt grid, the event modes), then assembled."""
        self.known("", data, self.TOP_KEYS)
        for required in ("name", "mechanism"):
            if required not in data:
                self.fail(required, "is required")
        name = self.name(data)
        T, dt = self.horizon(data)
        events, max_events = self.events(data)
        # Located events need no grid alignment (a period need not be a multiple of dt).
        mechs = self.mechanisms(data["mechanism"], dt if "grid" in events else ())
        reference = self.reference(data, mechs)
        topologies = self.topologies(data, dt)
        self.per_agent_values(mechs, topologies)
        self.distinct_names(topologies)
        initial = self.table("initial", data.get("initial", {}))
        self.known("initial", initial, {"position", "velocity"})
        model, dyn_fixed, dyn_drawn = self.dynamics(data.get("dynamics", {}))
        channels = self.channels(data, dt, events)
        method, dtype, control = self.integration(data)
        return SweepConfig(
            name=name,
            description=self.string("description", data.get("description", "")),
            seed=self.integer("seed", data.get("seed", 0), minimum=0),
            replicates=self.integer("replicates", data.get("replicates", 256), minimum=1),
            T=T,
            dt=dt,
            dtype=dtype,
            chunk=self.integer("chunk", data.get("chunk", 1024), minimum=1),
            method=method,
            tol=self.number("tol", data.get("tol", SETTLING_TOLERANCE), positive=True),
            topologies=topologies,
            initial_position=self.interval("initial.position", initial.get("position", list(PAPER_INITIAL_RANGE))),
            initial_velocity=self.interval("initial.velocity", initial.get("velocity", list(PAPER_INITIAL_RANGE))),
            dynamics_model=model,
            dynamics_fixed=dyn_fixed,
            dynamics_drawn=dyn_drawn,
            mechanisms=mechs,
            reference=reference,
            source=self.source,
            channels=channels,
            events=events,
            max_events_per_step=max_events,
            keep_events=self.integer("keep_events", data.get("keep_events", 0), minimum=0),
            event_log_size=self.integer("event_log_size", data.get("event_log_size", 4096), minimum=1),
            **control,
        )

    def name(self, data):
        name = self.string("name", data["name"])
        if not name or any(c in name for c in "/\\") or name.startswith("."):
            self.fail("name", f"must be a plain folder name, got {name!r}")
        return name

    def horizon(self, data):
        """(T, the dt grid): every dt at most T, and T a whole number of steps of each."""
        T = self.number("T", data.get("T", 30.0), positive=True)
        dt_raw = data.get("dt", 1e-3)
        dts = dt_raw if isinstance(dt_raw, list) else [dt_raw]
        if not dts:
            self.fail("dt", "must not be an empty list")
        dt = self.distinct("dt", tuple(self.number("dt", v, positive=True) for v in dts))
        for v in dt:
            if v > T:
                self.fail("dt", f"= {v} is larger than T = {T}")
            try:
                grid_steps(T, v)
            except ValueError as err:
                self.fail("T", f"is too long for dt = {v}: {err}")
        return T, dt

    def events(self, data):
        """(the event modes, each once; the located events' cap per grid step)."""
        events_raw = data.get("events", "grid")
        events_list = events_raw if isinstance(events_raw, list) else [events_raw]
        if not events_list:
            self.fail("events", "must not be an empty list")
        events = tuple(dict.fromkeys(self.string("events", v, EVENTS) for v in events_list))
        max_events = self.integer("max_events_per_step", data.get("max_events_per_step", MAX_EVENTS_PER_STEP),
                                  minimum=1)
        return events, max_events

    def reference(self, data, mechs):
        """The label summary.csv pairs every other mechanism with: the one named, else
        the first adaptive block, else None."""
        reference = data.get("reference")
        if reference is not None:
            return self.string("reference", reference, choices=[m.label for m in mechs])
        return next((m.label for m in mechs if m.kind == "adaptive"), None)

    def topologies(self, data, dt):
        if "topology" not in data:
            # No silent default graph: the results would be about a graph nobody chose.
            self.fail("topology", 'is required: a [topology] table or [[topology]] blocks (e.g. family = "paper:G1")')
        topo_raw = data["topology"]
        topo_list = topo_raw if isinstance(topo_raw, list) else [topo_raw]
        topologies = tuple(
            self.topology(f"topology[{i}]" if isinstance(topo_raw, list) else "topology", t, dt)
            for i, t in enumerate(topo_list)
        )
        return topologies

    def distinct_names(self, topologies):
        names = [t.name() for t in topologies]
        if len(set(names)) != len(names):
            self.fail("topology", f"has two blocks named alike ({names}); give them distinct labels")

    def per_agent_values(self, mechs, topologies):
        """A mechanism's list of values has one value per agent of every topology block."""
        for i, spec in enumerate(mechs):
            for param, value in spec.fixed.items():
                if isinstance(value, tuple):
                    for t in topologies:
                        if any(n != len(value) for n in t.agents):
                            self.fail(f"mechanism[{i}].{param}", f"has {len(value)} values, one per agent, but "
                                      f"topology {t.name()} has agents = {', '.join(map(str, t.agents))}")

    def channels(self, data, dt, events):
        channel_raw = data.get("channel", [])
        channel_list = channel_raw if isinstance(channel_raw, list) else [channel_raw]
        channels = tuple(
            self.channel(f"channel[{i}]" if isinstance(channel_raw, list) else "channel", c, dt)
            for i, c in enumerate(channel_list)
        )
        if "located" in events and channels:
            # Located events assume the ideal channel (simulate rejects the pair too).
            self.fail("events", "= 'located' cannot be combined with [channel] blocks; use events = 'grid' there")
        return channels

    def integration(self, data):
        """(method, dtype, the error control of method = "dopri5": rtol, atol, max_substeps)."""
        method = self.string("method", data.get("method", "rk4"), METHODS)
        dtype = self.string("dtype", data.get("dtype", "float32"), DTYPES)
        control = {}
        for key in ("rtol", "atol", "max_substeps"):
            if key not in data:
                continue
            if method != "dopri5":
                self.fail(key, f"is for method = 'dopri5' (error control); method = {method!r} has a fixed step")
            if key == "max_substeps":
                control[key] = self.integer(key, data[key], minimum=1)
            else:
                control[key] = self.number(key, data[key], positive=True)
        eps = {"float32": 2.0**-23, "float64": 2.0**-52}[dtype]
        if control.get("rtol", 1.0) < 4 * eps:
            self.fail("rtol", f"= {control['rtol']} is below 4 machine epsilons of {dtype} ({4 * eps:.3g})")
        return method, dtype, control

    def topology(self, key, raw, dts=()):
        raw = self.table(key, raw)
        allowed = {"family", "agents", "p", "neighbours", "weights", "informed", "leader_weight", "label",
                   "directed", "switching"}
        self.known(key, raw, allowed)
        family = self.string(f"{key}.family", raw.get("family", "paper:G1"))
        if not plugins.is_import_path(family) and family not in FAMILIES + PAPER_FAMILIES:
            self.fail(f"{key}.family", f"must be one of {', '.join(map(repr, FAMILIES + PAPER_FAMILIES))} "
                      f"or a builder named by import path ('my_module:my_builder'), got {family!r}")
        agents_raw = raw.get("agents", 6)
        agents_list = agents_raw if isinstance(agents_raw, list) else [agents_raw]
        if not agents_list or any(isinstance(a, bool) or not isinstance(a, int) or a < 1 for a in agents_list):
            self.fail(f"{key}.agents", f"must be a positive integer or a list of them, got {agents_raw!r}")
        if family in PAPER_FAMILIES:
            # The paper's graphs have six followers: another count would silently be six.
            if any(a != 6 for a in agents_list):
                self.fail(f"{key}.agents", f"must be 6 for {family} (the paper's graph has 6 followers), "
                          f"got {agents_raw!r}")
            agents_list = [6]
        spec = TopologySpec(
            family=family,
            agents=tuple(dict.fromkeys(agents_list)),
            p=self.number(f"{key}.p", raw.get("p", 0.5), nonnegative=True),
            neighbours=self.integer(f"{key}.neighbours", raw.get("neighbours", 4), minimum=2),
            weights=self.interval(f"{key}.weights", raw.get("weights", [1.0, 5.0])),
            informed=self.informed(f"{key}.informed", raw.get("informed", 1)),
            leader_weight=self.interval(f"{key}.leader_weight", raw.get("leader_weight", [1.0, 5.0])),
            label=self.string(f"{key}.label", raw.get("label", "")),
            directed=self.boolean(f"{key}.directed", raw.get("directed", False)),
            switching=self.switching(f"{key}.switching", raw["switching"], family, dts)
            if "switching" in raw else None,
        )
        if spec.directed and family not in DIRECTED_FAMILIES:
            self.fail(f"{key}.directed", f"is for the random families {', '.join(DIRECTED_FAMILIES)}, "
                                         f"not {family!r}")
        if not spec.is_paper:
            if spec.weights[0] <= 0:
                self.fail(f"{key}.weights", f"must be positive, got {list(spec.weights)}")
            if spec.leader_weight[0] <= 0:
                self.fail(f"{key}.leader_weight", f"must be positive, got {list(spec.leader_weight)}")
            for n in spec.agents:
                if spec.informed_count(n) > n:
                    self.fail(f"{key}.informed", f"= {spec.informed} is more than agents = {n}")
            if spec.is_plugin:
                for n in spec.agents:
                    try:
                        check_builder(family, n, spec.p, spec.neighbours)
                    except ValueError as err:
                        self.fail(f"{key}.family", str(err))
            if family == "geometric" and spec.p <= 0:
                self.fail(f"{key}.p", "(the radius) must be positive for family 'geometric'")
            if family in ("erdos_renyi", "small_world") and spec.p > 1:
                self.fail(f"{key}.p", f"is a probability for family {family!r}, got {spec.p}")
        return spec

    def switching(self, key, raw, family, dts):
        """{graphs = K, dwell = seconds, order = "cyclic" | "random"}: K graphs of the
        family per replicate; dwell a multiple of every dt."""
        raw = self.table(key, raw)
        self.known(key, raw, {"graphs", "dwell", "order"})
        if family in PAPER_FAMILIES:
            self.fail(key, f"draws K graphs of a random family; {family!r} is one fixed graph")
        for name in ("graphs", "dwell"):
            if name not in raw:
                self.fail(f"{key}.{name}", "is required")
        graphs = self.integer(f"{key}.graphs", raw["graphs"], minimum=2)
        dwell = self.number(f"{key}.dwell", raw["dwell"], positive=True)
        order = self.string(f"{key}.order", raw.get("order", "cyclic"), SWITCHING_ORDERS)
        for dt in dts:
            steps, whole = whole_steps(dwell, dt)
            if steps < 1 or not whole:  # as Scenario
                self.fail(f"{key}.dwell", f"= {dwell} is not a multiple of dt = {dt}")
        return (graphs, dwell, order)

    def informed(self, key, value):
        if isinstance(value, float) and not isinstance(value, bool):
            if not 0 < value < 1:
                self.fail(key, f"must be a count (integer >= 1) or a fraction in (0, 1), got {value!r}")
            return value
        return self.integer(key, value, minimum=1)

    def value_or_draw(self, key, value, per_agent=()):
        """A fixed value, or a table {uniform|loguniform|choice = [...]} drawn per replicate.

        For a name in `per_agent` the table may add `per_agent = true`: one draw
        per agent (the leader's first)."""
        if isinstance(value, dict) and "per_agent" in value:
            value = dict(value)
            flag = self.boolean(f"{key}.per_agent", value.pop("per_agent"))
            if flag and key.rsplit(".", 1)[-1] not in per_agent:
                choices = ", ".join(per_agent) if per_agent else "none"
                self.fail(f"{key}.per_agent", f"is not available here; parameters that may be drawn "
                                              f"per agent: {choices}")
            draw = self.value_or_draw(key, value) if value else None
            if not isinstance(draw, Draw):
                self.fail(key, f"must be a draw {{{' | '.join(DISTRIBUTIONS)} = [...]}} with per_agent, "
                               f"got {value!r}")
            return dataclasses.replace(draw, per_agent=flag)
        if isinstance(value, dict):
            if len(value) != 1 or next(iter(value)) not in DISTRIBUTIONS:
                self.fail(key, f"must be a value or one of {{{' | '.join(DISTRIBUTIONS)} = [...]}}, got {value!r}")
            dist, values = next(iter(value.items()))
            if dist == "choice":
                if not isinstance(values, list) or not values:
                    self.fail(f"{key}.choice", f"must be a non-empty list, got {values!r}")
                values = tuple(self.number(f"{key}.choice", v) for v in values)
            else:
                low, high = self.interval(f"{key}.{dist}", values)
                if dist == "loguniform" and low <= 0:
                    self.fail(f"{key}.loguniform", f"needs a positive range, got {values!r}")
                values = (low, high)
            return Draw(dist, values)
        if isinstance(value, (str, bool)):
            return value
        if isinstance(value, list):
            return tuple(self.number(key, v) for v in value)
        return self.number(key, value)

    def mechanisms(self, raw, dts=()):
        if isinstance(raw, dict):
            raw = [raw]
        if not isinstance(raw, list) or not raw:
            self.fail("mechanism", "must be one or more [[mechanism]] tables")
        specs = []
        for i, block in enumerate(raw):
            key = f"mechanism[{i}]"
            block = self.table(key, block)
            if "kind" not in block:
                self.fail(f"{key}.kind", "is required")
            kind = self.string(f"{key}.kind", block["kind"])
            try:
                cls = mechanisms.get(kind)
            except ValueError as err:
                self.fail(f"{key}.kind", str(err))
            label = self.string(f"{key}.label", block.get("label", kind))
            grid_raw = self.table(f"{key}.grid", block.get("grid", {}))
            grid = {}
            for name, values in grid_raw.items():
                if not isinstance(values, list) or not values:
                    self.fail(f"{key}.grid.{name}", f"must be a non-empty list, got {values!r}")
                grid[name] = self.distinct(f"{key}.grid.{name}", tuple(self.number(f"{key}.grid.{name}", v)
                                                                          for v in values))
            fixed, drawn = {}, {}
            for name, value in block.items():
                if name in ("kind", "label", "grid"):
                    continue
                if name in grid:
                    self.fail(f"{key}.{name}", "is set and is also a grid axis")
                parsed = self.value_or_draw(f"{key}.{name}", value)
                (drawn if isinstance(parsed, Draw) else fixed)[name] = parsed
            spec = MechanismSpec(kind=kind, label=label, fixed=fixed, drawn=drawn, grid=grid)
            self.try_mechanism(key, cls, spec, dts)
            specs.append(spec)
        labels = [s.label for s in specs]
        for label in labels:
            if labels.count(label) > 1:
                self.fail("mechanism", f"has two blocks labelled {label!r}; give each a distinct label")
        return tuple(specs)

    def try_mechanism(self, key, cls, spec, dts=()):
        """Build the mechanism at every grid point and draw bound, and check it against
        every step dt, so that a bad option or value fails now, naming the block, not
        halfway through a sweep."""
        statics = {f.name for f in dataclasses.fields(cls) if f.metadata.get("static", False)}
        for name, value in spec.fixed.items():
            if name not in statics and name in field_names(cls) and is_not_numeric(value):
                self.fail(f"{key}.{name}", f"must be a number or a list of numbers, got {value!r}")
            # A list is one value per agent, for a per-agent parameter only: given to the
            # class, a list of a scalar parameter is a batch of scenarios, which paired
            # the values with the chunk's replicates (or failed in the middle of a run).
            if isinstance(value, tuple) and name not in statics and not cls.param_ndim.get(name, 0):
                self.fail(f"{key}.{name}", f"must be a number, got the list {list(value)!r} (a list is for "
                          f"per-agent parameters; for several values, grid = {{ {name} = [...] }})")
        for name in spec.grid:
            if name in statics:
                self.fail(f"{key}.grid.{name}", "is a fixed option, not a number; use one block per value")
        for name in spec.drawn:
            if name in statics:
                self.fail(f"{key}.{name}", "is a fixed option and cannot be drawn")
        corners = _corners(spec.drawn)
        for point in spec.grid_points():
            for corner in corners:
                try:
                    mechanism = cls(**spec.fixed, **point, **corner)
                    for dt in dts:
                        mechanism.check_step(dt)
                except (TypeError, ValueError) as err:
                    self.fail(self.parameter_key(key, cls, spec, str(err)), f"({spec.kind}): {err}")

    @staticmethod
    def parameter_key(key, cls, spec, message):
        """The config key of the parameter a mechanism's message names
        ("Periodic.period must be ..." -> mechanism[0].grid.period), else the block."""
        match = re.match(rf"{cls.__name__}\.(\w+)", message)
        if match is None:
            return key
        name = match.group(1)
        return f"{key}.grid.{name}" if name in spec.grid else f"{key}.{name}"

    def channel(self, key, raw, dts):
        """A [channel] block: each key a number, a draw or a list (a grid axis); a
        delay (fixed, listed or a choice) must be a multiple of every dt."""
        from ..problem.channel import Channel

        raw = self.table(key, raw)
        self.known(key, raw, set(CHANNEL_FIELDS))
        fixed, drawn, grid = {}, {}, {}
        for name, value in raw.items():
            where = f"{key}.{name}"
            if isinstance(value, list) and not value:
                self.fail(where, "must not be an empty list")
            parsed = self.value_or_draw(where, value)
            if isinstance(parsed, (str, bool)):
                self.fail(where, f"must be a number, a draw or a list of numbers, got {value!r}")
            if isinstance(parsed, Draw):
                if name == "delay" and parsed.distribution != "choice":
                    self.fail(where, "can only be drawn with choice = [...] (a delay is a multiple of dt)")
                drawn[name] = parsed
            elif isinstance(parsed, tuple):
                grid[name] = self.distinct(where, parsed)
            else:
                fixed[name] = parsed
            values = parsed.values if isinstance(parsed, Draw) else parsed if isinstance(parsed, tuple) else (parsed,)
            bounds = (min(values), max(values))
            for v in bounds:
                try:
                    Channel(**{name: v})
                except ValueError as err:
                    self.fail(where, str(err))
            if name == "delay":
                for d in values:
                    for dt in dts:
                        if not whole_steps(d, dt)[1]:
                            self.fail(where, f"= {d} is not a multiple of dt = {dt}")
        return ChannelSpec(fixed=fixed, drawn=drawn, grid=grid)

    def dynamics(self, raw):
        raw = self.table("dynamics", raw)
        model = self.string("dynamics.model", raw.get("model", "pendulum"))
        known = dynamics_models.registry()
        if not plugins.is_import_path(model) and model not in known:
            self.fail("dynamics.model", f"must be one of {', '.join(map(repr, sorted(known)))} "
                      f"or a class named by import path ('my_module:MyModel'), got {model!r}")
        try:
            cls = dynamics_models.get(model)
        except ValueError as err:
            self.fail("dynamics.model", str(err))
        names = {f.name for f in dataclasses.fields(cls)}
        self.known("dynamics", raw, names | {"model"})
        fixed, drawn = {}, {}
        for name, value in raw.items():
            if name == "model":
                continue
            parsed = self.value_or_draw(f"dynamics.{name}", value, per_agent=cls.parameters)
            if isinstance(parsed, (str, tuple)):
                self.fail(f"dynamics.{name}", f"must be a number or a draw, got {value!r}")
            (drawn if isinstance(parsed, Draw) else fixed)[name] = parsed
        for corner in [{}] + [{n: d.bounds()[0]} for n, d in drawn.items()] + [{n: d.bounds()[1]} for n, d in drawn.items()]:
            try:
                cls(**{**fixed, **corner}).check()
            except (TypeError, ValueError) as err:
                self.fail("dynamics", str(err))
        return model, fixed, drawn
