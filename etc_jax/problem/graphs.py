"""The paper's graphs, and drawing initial states from a seed.

The random topology families of the sweep runner live in `etc_jax.problem.topologies`.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

from .scenario import Scenario

__all__ = [
    "G1",
    "G2",
    "G2_PRINTED",
    "PAPER_PINNING",
    "paper_graph",
    "paper_scenario",
    "draw_initial_state",
]

# The paper, Section 5. Printed as "eigenmatrices"; they are the followers' Laplacians.
G1 = np.array(
    [
        [6, -1, -2, -1, -2, 0],
        [-1, 8, -3, 0, 0, -4],
        [-2, -3, 5, 0, 0, 0],
        [-1, 0, 0, 4, -3, 0],
        [-2, 0, 0, -3, 6, -1],
        [0, -4, 0, 0, -1, 5],
    ],
    dtype=float,
)
"""The paper's graph G1: the followers' Laplacian (6 x 6), as printed."""

# As printed in the paper: entry (5, 5) is 5, so row 5 sums to 1. The input checks
# must reject it; G2 below is the corrected Laplacian (entry (5, 5) = 4).
G2_PRINTED = np.array(
    [
        [2, -1, -1, 0, 0, 0],
        [-1, 5, -3, -1, 0, 0],
        [-1, -3, 6, -1, -1, 0],
        [0, -1, -1, 3, 0, -1],
        [0, 0, -1, 0, 5, -3],
        [0, 0, 0, -1, -3, 4],
    ],
    dtype=float,
)
"""The paper's G2 as printed: row 5 sums to 1, so the input checks reject it."""
G2 = G2_PRINTED.copy()
"""The paper's graph G2, corrected: entry (5, 5) = 4, so every row sums to 0."""
G2[4, 4] = 4.0

# The paper prints five-entry pinning matrices for six agents; docs/model.md fixes
# them to these.
PAPER_PINNING = {
    "G1": np.array([2.0, 0, 0, 0, 0, 0]),
    "G2": np.array([0, 0, 5.0, 0, 0, 0]),
}
"""The pinning gains k of the paper's example, by graph name ("G1", "G2")."""
_GRAPHS = {"G1": G1, "G2": G2}

# The paper draws initial positions and velocities uniformly in [-1, 1].
PAPER_INITIAL_RANGE = (-1.0, 1.0)


def paper_graph(name: str):
    """(laplacian, pinning) of the paper's graph "G1" or "G2" (corrected)."""
    if name not in _GRAPHS:
        raise ValueError(f"unknown paper graph {name!r}; choose one of {sorted(_GRAPHS)}")
    return _GRAPHS[name].copy(), PAPER_PINNING[name].copy()


def draw_initial_state(key, n_agents, position=PAPER_INITIAL_RANGE, velocity=PAPER_INITIAL_RANGE):
    """Follower and leader positions and velocities, uniform in the given ranges.

    Returns (x, v, leader_x, leader_v). The leader's state is drawn together with
    the followers' as agent 0. Draws are made in float32 whatever the precision,
    so that one seed names the same scenario in float32 and in float64.
    """
    kx, kv = jax.random.split(key)
    pos = jax.random.uniform(kx, (n_agents + 1,), jnp.float32, position[0], position[1])
    vel = jax.random.uniform(kv, (n_agents + 1,), jnp.float32, velocity[0], velocity[1])
    return pos[1:], vel[1:], pos[0], vel[0]


def paper_scenario(name: str = "G1", seed: int = 0, dynamics=None) -> Scenario:
    """The paper's example on graph "G1" or "G2", initial states drawn from `seed`."""
    laplacian, pinning = paper_graph(name)
    x, v, x0, v0 = draw_initial_state(jax.random.key(seed), laplacian.shape[0])
    return Scenario.from_arrays(
        laplacian=laplacian,
        pinning=pinning,
        x=np.asarray(x),
        v=np.asarray(v),
        leader_x=np.asarray(x0),
        leader_v=np.asarray(v0),
        dynamics=dynamics,
    )
