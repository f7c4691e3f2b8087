"""The trigger's documented edges, against hand computations: the located cascade
(a broadcast that makes a neighbour's trigger cross zero at the same instant) and
the hard gate at exactly zero ("agent i fires where E_i >= 0").

Both cases are built so that the answer is known in closed form: double
integrators (x'' = u) on a hand-made digraph, where the control is constant
between broadcasts or a linear ODE solved by a matrix exponential, and agents at
rest on the leader, where every relative trigger function is exactly 0.
"""

import numpy as np
import pytest
from scipy.linalg import expm
from scipy.optimize import brentq

import etc_jax as ej

# -- the cascade -------------------------------------------------------------------------
#
# The leader rests at 0. Agent 1 hears the leader only (pinned, k_1 = 1); agents 2
# and 3 hear agent 1 only (L_21 = L_31 = -1). The constant-threshold rule with gain
# a, rho = 0.01 and weights (1, 8) on the position and velocity errors:
#   E_i = (xh_i - x_i)^2 + (vh_i - v_i)^2 - rho (zx_i^2 + 8 zv_i^2),
#   zx_1 = xh_1, zv_1 = vh_1 (L's first row is 0),  zx_j = xh_j - xh_1, zv_j = vh_j - vh_1,
#   u_1 = -a (x_1 + v_1),  u_j = -a ((xh_j + vh_j) - (xh_1 + vh_1)).
# Agent 1 moves by x'' = -a (x + v) from (1, 0) and broadcasts at t* ~ 0.1054, where
# its own E_1 crosses zero. Agent 2 starts (close to) where agent 1 is at t*: before
# t* its threshold is rho |(0.995, -0.1) - (1, 0)|^2_w, far above its own error, and
# after agent 1's broadcast its threshold is ~0 while its error is not: E_2 jumps
# from below zero to above it at t*, and agent 2 must broadcast at that instant (the
# cascade). Agent 3's E_3 stays below zero through the broadcast: it must not fire.

A, RHO, WEIGHTS = 1.0, 0.01, (1.0, 8.0)
LAPLACIAN = np.array([[0.0, 0.0, 0.0], [-1.0, 1.0, 0.0], [-1.0, 0.0, 1.0]])
PINNING = np.array([1.0, 0.0, 0.0])
X0, V0 = np.array([1.0, 0.995, 1.05]), np.array([0.0, -0.1, -0.05])
DT, T = 0.01, 0.12  # t* is in grid step 10, [0.10, 0.11); T ends before anybody's next root


def _agent1(t):
    """Agent 1's (x, v) at t: x'' = -a (x + v) from (1, 0), the leader's term alone."""
    return expm(np.array([[0.0, 1.0], [-A, -A]]) * t) @ np.array([X0[0], V0[0]])


def _follower(start, held, held1, t):
    """(x, v) of agent 2 or 3 at time t after `start` = its (x, v) at its last
    change of control: the control is constant, -a ((xh + vh) - (xh_1 + vh_1))."""
    u = -A * ((held[0] + held[1]) - (held1[0] + held1[1]))
    return np.array([start[0] + start[1] * t + u * t * t / 2, start[1] + u * t])


def _trigger(state, held, z):
    """E = |held - state|^2 - rho (zx^2 + 8 zv^2) for one agent."""
    e = held - state
    return e @ e - RHO * (WEIGHTS[0] * z[0] ** 2 + WEIGHTS[1] * z[1] ** 2)


def _hand():
    """The run by hand: t*, each agent's triggers before and after it, the state at T."""
    s0 = [np.array([X0[i], V0[i]]) for i in range(3)]
    e1 = lambda t: _trigger(_agent1(t), s0[0], s0[0])  # noqa: E731
    grid = np.linspace(1e-6, T, 1201)
    values = np.array([e1(t) for t in grid])
    first = int(np.argmax(values >= 0))
    assert first > 0 and values[:first].max() < 0
    t_star = brentq(e1, grid[first - 1], grid[first], xtol=1e-15, rtol=1e-15)
    h1 = _agent1(t_star)
    before = {j: _trigger(_follower(s0[j], s0[j], s0[0], t_star), s0[j], s0[j] - s0[0]) for j in (1, 2)}
    after = {j: _trigger(_follower(s0[j], s0[j], s0[0], t_star), s0[j], s0[j] - h1) for j in (1, 2)}
    # Nobody else fires before t*: the followers' E on (0, t*] with the t = 0 values.
    early = np.linspace(1e-6, t_star, 400)
    quiet_before = max(_trigger(_follower(s0[j], s0[j], s0[0], t), s0[j], s0[j] - s0[0])
                       for j in (1, 2) for t in early)
    # After t*: agent 1 holds h1, agent 2 holds its state at t*, agent 3 its t = 0 values.
    h2 = _follower(s0[1], s0[1], s0[0], t_star)
    s3 = _follower(s0[2], s0[2], s0[0], t_star)
    late = np.linspace(t_star + 1e-6, T, 400)
    quiet_after = max(max(_trigger(_agent1(t), h1, h1),
                          _trigger(_follower(h2, h2, h1, t - t_star), h2, h2 - h1),
                          _trigger(_follower(s3, s0[2], h1, t - t_star), s0[2], s0[2] - h1)) for t in late)
    end = np.array([_agent1(T), _follower(h2, h2, h1, T - t_star), _follower(s3, s0[2], h1, T - t_star)])
    return dict(t_star=t_star, before=before, after=after, quiet_before=quiet_before,
                quiet_after=quiet_after, end=end)


def test_a_broadcast_that_lifts_a_neighbours_trigger_over_zero_fires_it_at_the_same_instant():
    hand = _hand()
    t_star = hand["t_star"]
    assert 0.10 < t_star < 0.11
    # The construction: agent 2's E jumps over zero at t*, agent 3's stays below, with
    # margins far above any rounding or integration error.
    assert hand["before"][1] < -2e-4 and hand["after"][1] > 2e-4
    assert hand["before"][2] < -1e-4 and hand["after"][2] < -1e-4
    assert hand["quiet_before"] < -1e-5 and hand["quiet_after"] < -1e-6
    sc = ej.Scenario.from_arrays(laplacian=LAPLACIAN, pinning=PINNING, x=X0, v=V0, leader_x=0.0, leader_v=0.0,
                                 directed=True, dynamics=ej.DoubleIntegrator())
    mech = ej.ConstantThresholdETM(rho=RHO, gain=A, position_weight=WEIGHTS[0], velocity_weight=WEIGHTS[1])
    # A cap of one located instant per step: agent 1's root is the only one in step 10,
    # and the cascade at it is not a located instant. Agent 2 firing at an instant of
    # its own (a cascade cut short) would need a second one.
    res = ej.simulate(sc, mech, T=T, dt=DT, events="located", max_events_per_step=1, record_every=1)
    np.testing.assert_array_equal(res.triggers, [2, 2, 1])
    assert int(res.event_overflow) == 0 and not bool(res.zeno_suspected)
    # broadcasts[j] counts the broadcasts in grid step j - 1: t = 0, then step 10.
    steps = [np.flatnonzero(res.trajectory.broadcasts[:, i]) - 1 for i in range(3)]
    assert [s.tolist() for s in steps] == [[0, 10], [0, 10], [0]]
    # Both broadcast at t* (the smallest gap of each is its time since t = 0).
    np.testing.assert_allclose(res.min_inter_event, t_star, rtol=1e-9)
    # The state at T is the hand computation's: agent 2's control changed at t*.
    np.testing.assert_allclose(np.stack([res.final_state.x, res.final_state.v], axis=1), hand["end"],
                               rtol=0, atol=1e-10)


# -- the hard gate at exactly zero -----------------------------------------------------------
#
# Followers at rest on the leader at the pendulum's equilibrium: every state stays 0
# exactly, so every held value equals the state and every relative error is 0, and
# the relative rules' trigger functions are exactly 0 at every grid time. "Agent i
# fires where E_i >= 0": every agent broadcasts at every step.


def _at_rest(batch):
    L, k = ej.paper_graph("G1")
    zeros = np.zeros((batch, 6))
    return ej.Scenario.from_arrays(laplacian=L, pinning=k, x=zeros, v=zeros, leader_x=np.zeros(batch),
                                   leader_v=np.zeros(batch))


@pytest.mark.parametrize("mechanism", [
    ej.ConstantThresholdETM(rho=[0.0, 0.5]),
    ej.ConstantThresholdETM(rho=[0.0, 0.5], form="degree_normalised"),
    ej.AdaptiveETM(),
], ids=["relative", "degree_normalised", "adaptive"])
def test_a_trigger_at_exactly_zero_fires_at_every_step(mechanism):
    steps = 25
    res = ej.simulate(_at_rest(2), mechanism, T=steps * 0.01, dt=0.01)
    np.testing.assert_array_equal(np.asarray(res.final_state.x), 0.0)  # nothing moved: E stayed 0
    np.testing.assert_array_equal(res.triggers, steps)
    np.testing.assert_array_equal(res.resolution_limited, steps - 1)
    np.testing.assert_allclose(res.min_inter_event, 0.01, rtol=1e-12)
