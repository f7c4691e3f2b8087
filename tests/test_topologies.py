"""Random topology families: connected, informed, weighted as asked; counted
against closed forms (edges of a ring, a tree, a complete graph, a lattice)."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import etc_jax as ej
from etc_jax.problem import topologies as tp

KEYS = jax.vmap(jax.random.key)(jnp.arange(16))


def draw(family, n, **kwargs):
    kwargs = {"weights": (1.0, 5.0), "leader_weight": (2.0, 3.0), **kwargs}
    topo = tp.random_topologies(KEYS, family, n, **kwargs)
    return jax.tree_util.tree_map(np.asarray, topo)


def edges(topo):
    return np.triu(topo.adjacency, 1).sum(axis=(1, 2))


@pytest.mark.parametrize("family", tp.FAMILIES)
def test_every_family_gives_valid_connected_informed_graphs(family):
    topo = draw(family, 9, p=0.35, informed=2)
    lap = topo.laplacian.astype(np.float64)
    ej.check_graph(lap - np.einsum("bi,ij->bij", lap.sum(2), np.eye(9)), topo.pinning)
    assert np.all((topo.pinning > 0).sum(axis=1) == 2)
    pin = topo.pinning[topo.pinning > 0]
    assert np.all((pin >= 2.0) & (pin <= 3.0))
    weights = -lap[:, ~np.eye(9, dtype=bool)]
    weights = weights[weights > 0]
    assert np.all((weights >= 1.0 - 1e-6) & (weights <= 5.0 + 1e-6))
    # Same keys, same graphs.
    np.testing.assert_array_equal(draw(family, 9, p=0.35, informed=2).laplacian, topo.laplacian)


@pytest.mark.parametrize("family,expected", [("ring", 9), ("path", 8), ("star", 8), ("random_tree", 8)])
def test_edge_counts_of_deterministic_shapes(family, expected):
    topo = draw(family, 9)
    assert np.all(edges(topo) == expected)
    assert not topo.repaired.any()


def test_star_centre_is_agent_one():
    topo = draw("star", 7)
    assert np.all(topo.adjacency[:, 0, 1:] == 1) and np.all(topo.adjacency[:, 1:, 1:] == 0)


def test_extreme_probabilities_have_closed_forms():
    n = 8
    complete = draw("erdos_renyi", n, p=1.0)
    assert np.all(edges(complete) == n * (n - 1) // 2)
    geometric = draw("geometric", n, p=2.0)  # every pair of the unit square is within 2
    assert np.all(edges(geometric) == n * (n - 1) // 2)
    lattice = draw("small_world", n, p=0.0, neighbours=4)
    assert np.all(edges(lattice) == n * 4 // 2)


def test_empty_graphs_are_repaired_into_connected_ones():
    topo = draw("erdos_renyi", 7, p=0.0)
    assert topo.repaired.all() and np.all(topo.redraws == tp.REDRAWS)
    # Every agent but one anchor becomes its own component's root, linked to the anchor.
    assert np.all(edges(topo) == 6)
    assert all(bool(tp.is_connected(jnp.asarray(a))) for a in topo.adjacency)


def test_sparse_graphs_are_redrawn_until_connected():
    topo = draw("erdos_renyi", 10, p=0.2)
    assert (topo.redraws > 0).any() and (topo.redraws < tp.REDRAWS).any()
    assert all(bool(tp.is_connected(jnp.asarray(a))) for a in topo.adjacency)
