"""The plan of a sweep and the scenarios of its replicates.

A sweep is a list of groups, one per (topology block, agent count, dt, event
mode, channel block, mechanism block). A group's units are (mechanism grid point, channel grid
point, replicate) triples, replicate fastest; its units are cut into chunks of
`chunk` scenarios, each one compiled call (a channel grid is a batch axis, so a
channel block compiles once per mechanism).

Common random numbers: replicate r's scenario (topology, initial state, drawn
dynamics) comes from `fold_in(key(seed), r)` alone, so it is the same for every
mechanism, grid point and event mode and whatever the chunk size; differences
between mechanisms (and between grid and located events) are paired. A drawn mechanism parameter comes from the same key and
the parameter's name, so two mechanisms that draw `gain` draw the same values.
The channel (delays, dropouts, noise) of replicate r draws from
`fold_in(fold_in(key(seed), r), 4)` and its drawn parameters from stream 5, so
every mechanism meets the same channel on the same replicate.
A switching topology's graph j of replicate r is drawn from the topology stream
salted with j (graph 0 from the topology stream itself: the graph a fixed
topology block would draw), its random order from stream 6.
"""

from __future__ import annotations

import dataclasses
import functools
import zlib

import jax
import jax.numpy as jnp
import numpy as np

from ..problem import dynamics as dynamics_models
from ..execution import sharding
from ..problem import topologies
from ..problem.graphs import draw_initial_state, paper_graph
from ..problem.scenario import Scenario
from ..simulation.simulator import TEMPORARIES_PER_AGENT
from ..problem.topologies import edge_list_width, prefers_edge_list, random_topologies
from .config import Draw, MechanismSpec, SweepConfig, TopologySpec

__all__ = ["Group", "plan", "chunk_ranges", "group_chunk", "call_key", "pack_calls", "chunk_bytes_per_scenario",
           "sample_scenarios", "sample_parts", "draw_parameters", "draw_dynamics",
           "build_mechanism", "mechanism_parameters", "build_channel"]

# Independent random streams of one replicate.
_TOPOLOGY, _INITIAL, _MECHANISM, _DYNAMICS, _CHANNEL, _CHANNEL_PARAMETERS, _SWITCHING = 0, 1, 2, 3, 4, 5, 6


@dataclasses.dataclass(frozen=True)
class Group:
    index: int
    topology: TopologySpec
    agents: int
    dt: float
    mechanism: MechanismSpec
    points: tuple  # grid points (dicts)
    channel: tuple | None = None  # (channel block index, its grid points), None: ideal
    events: str = "grid"  # when triggers are checked (`simulate(events=...)`)

    @property
    def channel_count(self):
        return 1 if self.channel is None else len(self.channel[1])

    def units(self, replicates):
        return len(self.points) * self.channel_count * replicates

    def unit_indices(self, units, replicates):
        """(mechanism grid point, channel grid point, replicate) of each unit."""
        combo, replicate = np.divmod(units, replicates)
        point, channel = np.divmod(combo, self.channel_count)
        return point, channel, replicate


def plan(config: SweepConfig) -> list[Group]:
    groups = []
    for topology in config.topologies:
        for agents in topology.agents:
            for dt in config.dt:
                for events in config.events:
                    for channel in config.channel_blocks():
                        for mech in config.mechanisms:
                            groups.append(Group(len(groups), topology, agents, dt, mech,
                                                tuple(mech.grid_points()), channel, events))
    return groups


def chunk_ranges(n_units, chunk):
    return [(start, min(start + chunk, n_units)) for start in range(0, n_units, chunk)]


def call_key(config: SweepConfig, group: Group):
    """What a chunk of `group` must share with another group's chunk to run in the
    same call (`pack_calls`), or None where it runs alone.

    Chunks of groups that differ only in their topology block (the same agent
    count, dt, event mode and mechanism block, and so the same program) are run
    together: fixed, dense graphs only (fewer than `topologies.EDGE_LIST_MIN_AGENTS` agents,
    no switching) on the ideal channel, where the scenarios of every such block
    have one form. A scenario's numbers do not depend on the call it is in (every
    sum runs in index order; README, "How a batch is executed never changes a
    number"), so this changes the number of calls and nothing else.
    """
    topology = group.topology
    if (group.channel is not None or topology.switching is not None
            or group.agents >= topologies.EDGE_LIST_MIN_AGENTS):
        return None
    return (group.agents, group.dt, group.events, config.mechanisms.index(group.mechanism), topology.directed)


def pack_calls(keys, units, limits):
    """The calls of a list of chunks: `keys[i]` the `call_key` of chunk i (None: it
    runs alone), `units[i]` its units, `limits[key]` the most units of a call of that
    key. Chunks of one key are taken in order into the open call of their key while
    it has room, else into a new one; returns lists of chunk indices, in the order
    of their first chunk."""
    calls, open_call = [], {}
    for i, key in enumerate(keys):
        current = None if key is None else open_call.get(key)
        if current is not None and sum(units[j] for j in current) + units[i] <= limits[key]:
            current.append(i)
            continue
        current = [i]
        calls.append(current)
        if key is not None:
            open_call[key] = current
    return calls


# Bytes per scenario and entry of its N x N Laplacian that building a chunk keeps
# alive at once on the host: the drawn graph (float32, in JAX), its float64 copy
# with rows summed to zero, the checks of `Scenario.from_arrays` (float64 copies
# and masks), H for the eigenvalues and their workspace. Measured with tracemalloc
# at N = 64 and 200: ~35 bytes of numpy arrays per entry, plus JAX's buffers;
# 64 is a round bound above both.
_HOST_BYTES_PER_ENTRY = 64


def chunk_bytes_per_scenario(agents: int, itemsize: int) -> int:
    """A generous estimate of the memory one scenario of a sweep chunk needs: the
    host arrays that draw and check its graph (every random family is drawn as an
    N x N Laplacian, also those simulated as edge lists) and the simulator's state
    (as `simulate` estimates it for a Laplacian per scenario)."""
    entries = agents * agents
    return _HOST_BYTES_PER_ENTRY * entries + (3 * entries + TEMPORARIES_PER_AGENT * agents) * itemsize


def group_chunk(config: SweepConfig, group: Group, budget: int | None = None, units: int | None = None) -> int:
    """Scenarios per chunk of `group`: the configured `chunk`, or fewer where that
    many scenarios of this size would not fit `budget` (bytes; default
    `sharding.memory_budget()`, the environment variable ETC_JAX_MEMORY_BUDGET).

    The largest chunk <= config.chunk that fits, rounded down to a multiple of
    `sharding.LANES` when it is at least that (the simulator pads a batch to whole
    multiples), and never below 1. Results do not depend on it (a scenario's row is
    the same whatever the chunk); the chunk files are named by their unit range,
    so a rerun with another budget computes the ranges it has not got and never
    reads a file as another range.

    `units`: the units the chunk may hold at most, instead of the group's own (a
    call of chunks of several groups, `call_key`).
    """
    budget = sharding.memory_budget() if budget is None else budget
    itemsize = 8 if config.dtype == "float64" else 4
    fits = max(1, budget // chunk_bytes_per_scenario(group.agents, itemsize))
    chunk = min(config.chunk, group.units(config.replicates) if units is None else units, fits)
    if chunk < config.chunk and chunk >= sharding.LANES:
        chunk = chunk // sharding.LANES * sharding.LANES
    return max(1, chunk)


@jax.jit
def _replicate_keys(seed, replicates, stream):
    base = jax.random.key(seed)
    return jax.vmap(lambda r: jax.random.fold_in(jax.random.fold_in(base, r), stream))(replicates)


def replicate_keys(seed, replicates, stream):
    """The key of each replicate's `stream`: fold_in(fold_in(key(seed), r), stream)."""
    return _replicate_keys(seed, jnp.asarray(replicates, jnp.uint32), stream)


@functools.partial(jax.jit, static_argnames=("agents",))
def _initial_states(keys, agents, position, velocity):
    return jax.vmap(lambda k: draw_initial_state(k, agents, position, velocity))(keys)


@jax.jit
def _salted(keys, salt):
    return jax.vmap(lambda k: jax.random.fold_in(k, salt))(keys)


def _named_keys(seed, replicates, stream, name):
    return _salted(replicate_keys(seed, replicates, stream), jnp.uint32(zlib.crc32(name.encode())))


@functools.partial(jax.jit, static_argnames=("distribution", "values", "shape"))
def _draw_batch(keys, distribution, values, shape):
    def one(key):
        if distribution == "uniform":
            return jax.random.uniform(key, shape, jnp.float32, *values)
        if distribution == "loguniform":
            low, high = np.log(values)
            return jnp.exp(jax.random.uniform(key, shape, jnp.float32, low, high))
        choices = jnp.asarray(values, jnp.float32)
        return choices[jax.random.randint(key, shape, 0, len(values))]
    return jax.vmap(one)(keys)


def _draw(keys, draw: Draw, shape=()):
    """One draw per key, in float32 (one seed, one value in both precisions)."""
    return np.asarray(_draw_batch(keys, draw.distribution, draw.values, tuple(shape)))


def draw_parameters(seed, replicates, drawn: dict, stream, shapes=None):
    shapes = shapes or {}
    return {
        name: _draw(_named_keys(seed, replicates, stream, name), draw, shapes.get(name, ()))
        for name, draw in drawn.items()
    }


def sample_scenarios(config: SweepConfig, topology: TopologySpec, agents: int, replicates):
    """The scenarios of `replicates` (an int array) and facts about their graphs.

    Returns (Scenario batch, info) where info holds numpy arrays: edges, informed,
    lambda_min_H, lambda_max_H, redraws, repaired per scenario; degree, weighted_degree,
    leader_weight per agent; the drawn dynamics parameters ("dynamics"); and for a
    switching topology its columns ("switching": switching_graphs, switching_dwell).
    With switching, the graph facts are graph 0's, except redraws (summed over the
    K graphs) and repaired (any of them).
    """
    return sample_parts(config, [(topology, replicates)], agents)


def sample_parts(config: SweepConfig, parts, agents: int):
    """`sample_scenarios` for several (topology, replicates) parts of `agents`
    agents at once: one Scenario batch, the parts one after another, and one info
    whose arrays are the parts' concatenated. Each part is drawn exactly as it
    would be alone (its own draw batch, `_distinct`), so a scenario is the same in
    any call. A switching topology comes alone (its Scenario has another form).
    """
    if len(parts) > 1 and any(t.switching is not None for t, _ in parts):
        raise ValueError("sample_parts: a switching topology is sampled alone")
    drawn = [_draw_part(config, topology, agents, np.asarray(replicates)) for topology, replicates in parts]
    topology = parts[0][0]

    def joined(name):
        return np.concatenate([d[name] for d in drawn])

    laplacian, pinning, all_laplacians = joined("laplacian"), joined("pinning"), joined("all_laplacians")
    x, v, x0, v0 = joined("x"), joined("v"), joined("x0"), joined("v0")
    dynamics_drawn = {name: np.concatenate([d["dynamics"][name] for d in drawn]) for name in drawn[0]["dynamics"]}
    dynamics = dynamics_models.get(config.dynamics_model)(**config.dynamics_fixed, **dynamics_drawn)
    b = len(x)
    switching = {}
    if topology.switching is None:
        sc = Scenario.from_arrays(laplacian=laplacian, pinning=pinning, x=x, v=v, leader_x=x0, leader_v=v0,
                                  dynamics=dynamics, directed=topology.directed)
    else:
        k_graphs, dwell, order = topology.switching
        replicates = np.asarray(parts[0][1])
        sc = Scenario.from_arrays(laplacian=all_laplacians, pinning=drawn[0]["all_pinnings"], x=x, v=v,
                                  leader_x=x0, leader_v=v0, dynamics=dynamics, directed=topology.directed,
                                  dwell=dwell, order=order,
                                  key=replicate_keys(config.seed, replicates, _SWITCHING) if order == "random"
                                  else None)
        switching = {"switching_graphs": np.full(b, float(k_graphs)), "switching_dwell": np.full(b, dwell)}

    off_diagonal = laplacian * (1 - np.eye(agents))
    max_degree = int((all_laplacians * (1 - np.eye(agents)) < 0).sum(axis=-1).max())
    if not all(t.is_paper for t, _ in parts) and prefers_edge_list(agents, max_degree):
        # Same stored values, cheaper to apply at this size. Slots rounded up (by at
        # most 1.5x), so that chunks of other graphs rarely need a new compilation.
        sc = sc.with_edge_list(width=edge_list_width(max_degree))
    h = laplacian + np.einsum("bi,ij->bij", pinning, np.eye(agents))
    if topology.directed:
        # H is not symmetric: the smallest real part and the largest modulus.
        eigenvalues = np.linalg.eigvals(h)
        lambda_min, lambda_max = eigenvalues.real.min(axis=1), np.abs(eigenvalues).max(axis=1)
    else:
        spectrum = np.linalg.eigvalsh(h)  # ascending
        lambda_min, lambda_max = spectrum[:, 0], spectrum[:, -1]
    links = (off_diagonal < 0).sum(axis=(1, 2))
    info = {
        "edges": links if topology.directed else links // 2,
        "informed": (pinning > 0).sum(axis=1),
        "lambda_min_H": lambda_min,
        "lambda_max_H": lambda_max,
        "redraws": joined("redraws"),
        "repaired": joined("repaired"),
        "degree": (off_diagonal < 0).sum(axis=2),
        "weighted_degree": np.diagonal(laplacian, axis1=1, axis2=2).copy(),
        "leader_weight": pinning.copy(),
        "dynamics": dynamics_drawn,
        "switching": switching,
    }
    return sc, info


def _draw_part(config: SweepConfig, topology: TopologySpec, agents: int, replicates):
    """One part's draws (numpy): graph 0 (laplacian, pinning), every graph of a
    switching topology (all_laplacians, all_pinnings: (B, K, ...); graph 0's
    otherwise), redraws, repaired, initial states and drawn dynamics parameters."""
    b = len(replicates)
    drawn_replicates, inverse = _distinct(replicates, config.replicates)
    if topology.is_paper:
        lap, pin = paper_graph(topology.family.split(":")[1])
        laplacian = np.broadcast_to(lap, (b,) + lap.shape)
        pinning = np.broadcast_to(pin, (b,) + pin.shape)
        all_laplacians, all_pinnings = laplacian, pinning
        redraws = np.zeros(b, int)
        repaired = np.zeros(b, bool)
    else:
        keys = replicate_keys(config.seed, drawn_replicates, _TOPOLOGY)
        graphs = 1 if topology.switching is None else topology.switching[0]
        drawn = [tuple(a[inverse] for a in _random_graphs(keys if j == 0 else _salted(keys, jnp.uint32(j)),
                                                          topology, agents))
                 for j in range(graphs)]
        laplacian, pinning = drawn[0][0], drawn[0][1]
        if topology.switching is None:
            all_laplacians, all_pinnings = laplacian, pinning
        else:
            all_laplacians = np.stack([d[0] for d in drawn], axis=1)  # (B, K, N, N)
            all_pinnings = np.stack([d[1] for d in drawn], axis=1)
        redraws = sum(d[2] for d in drawn)
        repaired = np.any([d[3] for d in drawn], axis=0)
    x, v, x0, v0 = (np.asarray(a)[inverse] for a in _initial_states(
        replicate_keys(config.seed, drawn_replicates, _INITIAL), agents,
        config.initial_position, config.initial_velocity))
    return dict(laplacian=laplacian, pinning=pinning, all_laplacians=all_laplacians, all_pinnings=all_pinnings,
                redraws=np.asarray(redraws), repaired=np.asarray(repaired), x=x, v=v, x0=x0, v0=v0,
                dynamics=draw_dynamics(config, replicates, agents))


def _distinct(replicates, total):
    """(replicates to draw, index of each of `replicates` among them).

    A grid block's chunk holds each replicate once per grid point (and a last
    chunk is padded with copies of its last unit): each is drawn once. The draws
    are made for a batch of min(len(replicates), total) replicates, the distinct
    ones padded with copies of the last, so that the chunks of a sweep keep one
    shape (one compiled draw) whatever their grid. A replicate's draw depends on
    its own key only.
    """
    distinct, inverse = np.unique(replicates, return_inverse=True)
    size = max(len(distinct), min(len(replicates), total))
    padded = np.concatenate([distinct, np.full(size - len(distinct), distinct[-1], distinct.dtype)])
    return padded, inverse


def _random_graphs(keys, topology: TopologySpec, agents):
    """(laplacian (B, N, N), pinning (B, N), redraws, repaired) of one graph per key."""
    topo = random_topologies(
        keys, topology.family, agents,
        p=topology.p, neighbours=topology.neighbours, weights=topology.weights,
        informed=topology.informed_count(agents), leader_weight=topology.leader_weight,
        directed=topology.directed,
    )
    laplacian = np.asarray(topo.laplacian, np.float64)
    # Rows were summed in float32; make them sum to zero in float64 too.
    laplacian = laplacian - np.einsum("bi,ij->bij", laplacian.sum(axis=2), np.eye(agents))
    return laplacian, np.asarray(topo.pinning, np.float64), np.asarray(topo.redraws), np.asarray(topo.repaired)


def draw_dynamics(config: SweepConfig, replicates, agents):
    """The drawn dynamics parameters of `replicates`, by field name.

    A draw with `per_agent` is made for agents + 1 agents from the parameter's
    key, the leader first (as for initial states): the followers get values 1..N,
    the leader `leader_<name>` the first, unless the config sets `leader_<name>`.
    """
    per_agent = {name for name, d in config.dynamics_drawn.items() if d.per_agent}
    shapes = {name: (agents + 1,) for name in per_agent}
    drawn = draw_parameters(config.seed, replicates, config.dynamics_drawn, _DYNAMICS, shapes)
    for name in sorted(per_agent):
        values = drawn.pop(name)
        drawn[name] = values[:, 1:]
        leader = f"leader_{name}"
        if leader not in config.dynamics_fixed and leader not in config.dynamics_drawn:
            drawn[leader] = values[:, 0]
    return drawn


def build_mechanism(config: SweepConfig, group: Group, point_index, replicates):
    """The group's mechanism for a chunk: grid values and draws, one per unit.
    Returns (mechanism, its per-unit parameters by name)."""
    params = mechanism_parameters(config, group, point_index, replicates)
    return group.mechanism.cls(**group.mechanism.fixed, **params), params


def mechanism_parameters(config: SweepConfig, group: Group, point_index, replicates) -> dict:
    """The per-unit parameters of the group's mechanism (grid values and draws),
    numpy arrays with the unit axis first."""
    spec = group.mechanism
    point_index = np.asarray(point_index)
    per_agent = getattr(spec.cls, "param_ndim", {})
    grid = {
        name: np.asarray([group.points[i][name] for i in point_index], float) for name in spec.grid
    }
    shapes = {name: (group.agents,) * per_agent.get(name, 0) for name in spec.drawn}
    drawn = {name: np.asarray(value) for name, value in
             draw_parameters(config.seed, replicates, spec.drawn, _MECHANISM, shapes).items()}
    return {**grid, **drawn}


def build_channel(config: SweepConfig, group: Group, channel_index, replicates):
    """(Channel or None, per-replicate keys or None, column values) for a chunk:
    unit u at the group's channel grid point channel_index[u].

    Drawn channel parameters come from the replicate's stream 5 and the name, the
    channel's random numbers from its stream 4: both independent of the mechanism.
    """
    if group.channel is None:
        return None, None, {}
    from ..problem.channel import Channel

    block, points = group.channel
    spec = config.channels[block]
    drawn = draw_parameters(config.seed, replicates, spec.drawn, _CHANNEL_PARAMETERS)
    grid = {name: np.asarray([points[i][name] for i in channel_index], np.float64) for name in points[0]}
    values = {**grid, **drawn}
    if "delay" in values:
        # Drawn values are float32: back onto the grid of dt (the config checked they lie on it).
        values["delay"] = np.round(np.asarray(values["delay"], np.float64) / group.dt) * group.dt
    channel = Channel(**{name: np.asarray(v, np.float64) for name, v in values.items()})
    keys = replicate_keys(config.seed, replicates, _CHANNEL)
    b = len(replicates)
    columns = {f"channel_{name}": np.broadcast_to(np.asarray(getattr(channel, name), float), (b,))
               for name in ("delay", "dropout", "quantisation", "noise")}
    return channel, keys, columns
