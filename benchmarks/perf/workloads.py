"""The workloads of the performance tables: the target one (the paper's graphs,
N = 6, B = 4096, RK4, dt = 1e-3), sparse graphs as edge lists, and the stiff
scenarios of the integration table; plus the constants every table shares."""

from __future__ import annotations

from pathlib import Path

import numpy as np


# The repository: workers run from it, its commit is recorded in every row.
ROOT = Path(__file__).resolve().parents[2]
DT = 1e-3
MAIN_BATCH, MAIN_AGENTS = 4096, 6
MECHANISMS = ("adaptive", "constant_threshold")
RHO = 0.1
# The located-events table (`--only located`): the exponential rule's parameters
# and the relative baseline's rho where it chatters.
EXPONENTIAL = dict(c0=0.01, c1=0.1, rate=0.5)
CHATTERING_RHO = 0.05
# The smallest share (`etc_jax.execution.sharding.LANES`), what a call of one scenario
# computed before shares had one size per workload; rows with it beside the
# default show what a small call costs now.
SMALLEST_SHARE = 16
# How many of the workload's scenarios scipy's solve_ivp runs in that table.
SCIPY_SCENARIOS = 16


# -- the workload ------------------------------------------------------------------------
def workload(batch, agents, graph="per_scenario", seed=0):
    """Arrays of the benchmark's scenarios (numpy, float64): the paper's G1/G2 for six
    agents, otherwise a ring lattice (two neighbours each side) with N/4 random
    chords per graph; leader link to agent 1 (weight 2)."""
    rng = np.random.default_rng(seed)
    count = 1 if graph == "shared" else batch
    if agents == 6:
        from etc_jax.problem.graphs import G1, G2, PAPER_PINNING
        laps = np.stack([(G1, G2)[i % 2] for i in range(count)])
        pins = np.stack([PAPER_PINNING[("G1", "G2")[i % 2]] for i in range(count)])
    else:
        laps = np.stack([_ring_with_chords(agents, rng) for _ in range(count)])
        pins = np.zeros((count, agents))
        pins[:, 0] = 2.0
    arrays = dict(laplacian=laps, pinning=pins)
    if graph == "shared":
        arrays = dict(laplacian=laps[0], pinning=pins[0])
    arrays.update(x=rng.uniform(-1, 1, (batch, agents)), v=rng.uniform(-1, 1, (batch, agents)),
                  leader_x=rng.uniform(-1, 1, batch), leader_v=rng.uniform(-1, 1, batch))
    return arrays


def _ring_with_chords(n, rng):
    a = np.zeros((n, n))
    for i in range(n):
        for d in (1, 2):
            a[i, (i + d) % n] = a[(i + d) % n, i] = 1.0
    for _ in range(n // 4):
        i, j = rng.integers(n, size=2)
        if i != j:
            a[i, j] = a[j, i] = 1.0
    return np.diag(a.sum(axis=1)) - a


# -- the sparse workload (Scenario.from_edges) --------------------------------------------
SPARSE_FAMILIES = ("ring_chords", "erdos_renyi")
SPARSE_MEAN_DEGREE = 6


def sparse_edges(family, n, rng, mean_degree=SPARSE_MEAN_DEGREE):
    """(E, 2) edges of a connected graph on n agents, numbered from 0, never an N x N array.

    ring_chords: the ring lattice of `workload` (two neighbours each side) with n/4
    random chords (duplicates and self loops dropped). erdos_renyi: n * mean_degree / 2
    distinct uniform pairs (a G(n, m) graph of mean degree ~6), each component other
    than agent 0's linked to a uniform agent of agent 0's (scipy's connected components).
    """
    import scipy.sparse as sp
    from scipy.sparse import csgraph

    if family == "ring_chords":
        i = np.arange(n)
        pairs = [np.stack([i, (i + d) % n], 1) for d in (1, 2)] + [rng.integers(n, size=(n // 4, 2))]
    elif family == "erdos_renyi":
        pairs = [rng.integers(n, size=(int(1.1 * n * mean_degree / 2), 2))]
    else:
        raise ValueError(f"unknown sparse family {family!r}; choose one of {SPARSE_FAMILIES}")
    e = np.concatenate(pairs)
    e = np.unique(np.sort(e[e[:, 0] != e[:, 1]], axis=1), axis=0)
    if family == "erdos_renyi":
        e = e[rng.permutation(len(e))[: n * mean_degree // 2]]
        graph = sp.coo_matrix((np.ones(len(e)), (e[:, 0], e[:, 1])), shape=(n, n))
        _, label = csgraph.connected_components(graph, directed=False)
        main = np.flatnonzero(label == label[0])
        roots = [np.flatnonzero(label == c)[0] for c in np.unique(label) if c != label[0]]
        links = np.stack([roots, rng.choice(main, len(roots))], 1) if roots else np.zeros((0, 2), int)
        e = np.concatenate([e, links])
    return e


def _with_more_edges(edges, count, n, rng):
    """`edges` with distinct uniform random edges added until there are `count`."""
    have = set(map(tuple, np.sort(edges, axis=1).tolist()))
    extra = []
    while len(have) < count:
        i, j = sorted(rng.integers(n, size=2).tolist())
        if i != j and (i, j) not in have:
            have.add((i, j))
            extra.append((i, j))
    return np.concatenate([edges, np.array(extra, int).reshape(-1, 2)])


def sparse_workload(batch, agents, family, graph="shared", seed=0, mean_degree=SPARSE_MEAN_DEGREE):
    """Arrays for `Scenario.from_edges`: one graph shared by the batch (or one per
    scenario, E made equal by adding random edges up to the largest), unit weights, leader link to
    agent 0 (weight 2), initial states uniform in [-1, 1]."""
    rng = np.random.default_rng(seed)
    count = 1 if graph == "shared" else batch
    graphs = [sparse_edges(family, agents, rng, mean_degree) for _ in range(count)]
    e = max(len(g) for g in graphs)
    edges = np.stack([_with_more_edges(g, e, agents, rng) for g in graphs]) if count > 1 else graphs[0]
    pinning = np.zeros(agents)
    pinning[0] = 2.0
    return dict(edges=edges, weights=np.ones(edges.shape[:-1]), pinning=pinning,
                x=rng.uniform(-1, 1, (batch, agents)), v=rng.uniform(-1, 1, (batch, agents)),
                leader_x=rng.uniform(-1, 1, batch), leader_v=rng.uniform(-1, 1, batch))


def stiff_scenarios(batch):
    """The stiff case: replicates 0..batch-1 of 50-agent Erdos-Renyi graphs (p = 0.3,
    weights and leader weights in [1, 5], 10 % informed), seed 77, float64, drawn
    as a sweep draws them."""
    from etc_jax.sweep.config import parse_config
    from etc_jax.sweep.plan import sample_scenarios

    config = parse_config(dict(name="stiff", seed=77, replicates=batch, T=0.5, dt=DT, dtype="float64",
                               topology=dict(family="erdos_renyi", agents=50, p=0.3, weights=[1.0, 5.0],
                                             informed=0.1, leader_weight=[1.0, 5.0]),
                               mechanism=[dict(kind="adaptive")]))
    return sample_scenarios(config, config.topologies[0], 50, np.arange(batch))[0]
