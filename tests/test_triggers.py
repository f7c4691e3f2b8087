"""Trigger semantics on constructed cases."""

from typing import Any

import jax.numpy as jnp
import numpy as np

import etc_jax as ej
from etc_jax.core._pytree import pytree_dataclass
from etc_jax.mechanisms import _baseline
from etc_jax.mechanisms.base import Mechanism

DT = 1e-3


@pytree_dataclass
class Schedule(Mechanism):
    """Test-only rule: agent i fires at the grid steps listed in row i of `steps`
    (padded with -1), with the baseline controller."""

    param_ndim = {"steps": 2}

    steps: Any = None
    gain: Any = 2.0

    def broadcast(self, x, v):
        return _baseline.PositionVelocity(x, v)

    def trigger_function(self, sc, s, since):
        k = jnp.round(s.t / DT)
        return jnp.where(jnp.any(self.steps == k, axis=-1), 1.0, -1.0)

    def derivatives(self, sc, s):
        return _baseline.control(sc, s, self.gain), ()


def test_everyone_fires_at_t0_and_only_once_with_an_enormous_threshold():
    sc = ej.paper_scenario("G1", seed=0)
    first = ej.simulate(sc, ej.ConstantThresholdETM(rho=0.5), T=DT, dt=DT)
    np.testing.assert_array_equal(np.asarray(first.triggers), np.ones(6))
    for mech in (ej.ConstantThresholdETM(rho=1e12), ej.AdaptiveETM(d0=1e12)):
        res = ej.simulate(sc, mech, T=2.0, dt=DT)
        np.testing.assert_array_equal(np.asarray(res.triggers), np.ones(6))
        assert np.isinf(res.min_inter_event)
        assert int(res.resolution_limited.sum()) == 0


def test_min_inter_event_is_never_below_dt():
    sc = ej.paper_scenario("G2", seed=4)
    res = ej.simulate(sc, ej.ConstantThresholdETM(rho=np.array([0.0, 0.02, 0.1, 0.3])), T=1.0, dt=DT)
    assert np.all(np.asarray(res.min_inter_event) >= DT * (1 - 1e-12))
    assert float(res.min_inter_event[0]) == DT  # rho = 0: every step


def test_resolution_limited_count_on_a_constructed_schedule():
    L = np.array([[1.0, -1.0, 0.0], [-1.0, 2.0, -1.0], [0.0, -1.0, 1.0]])
    sc = ej.Scenario.from_arrays(laplacian=L, pinning=[1.0, 0, 0], x=[0.1, 0.2, 0.3],
                                 v=[0.0, 0.0, 0.0], leader_x=0.0, leader_v=0.0)
    # Agent 1: steps 0 1 2 5 6 10 -> gaps 1 1 3 1 4: three resolution-limited, min gap 1.
    # Agent 2: steps 0 4 8 -> gaps 4 4. Agent 3: step 0 only.
    steps = np.array([[0, 1, 2, 5, 6, 10], [0, 4, 8, -1, -1, -1], [0, -1, -1, -1, -1, -1]])
    res = ej.simulate(sc, Schedule(steps=steps), T=20 * DT, dt=DT)
    np.testing.assert_array_equal(np.asarray(res.triggers), [6, 3, 1])
    np.testing.assert_array_equal(np.asarray(res.resolution_limited), [3, 0, 0])
    np.testing.assert_allclose(float(res.min_inter_event), DT)

    no_neighbours_fast = np.array([[0, 3, 9], [0, 4, 8], [0, -1, -1]])
    res = ej.simulate(sc, Schedule(steps=no_neighbours_fast), T=20 * DT, dt=DT)
    np.testing.assert_array_equal(np.asarray(res.resolution_limited), [0, 0, 0])
    np.testing.assert_allclose(float(res.min_inter_event), 3 * DT)


def test_continuous_is_resolution_limited_at_every_step():
    sc = ej.paper_scenario("G1", seed=0)
    n = 50
    res = ej.simulate(sc, ej.Continuous(), T=n * DT, dt=DT)
    np.testing.assert_array_equal(np.asarray(res.triggers), np.full(6, n))
    np.testing.assert_array_equal(np.asarray(res.resolution_limited), np.full(6, n - 1))


def test_trajectory_records_broadcasts_and_states():
    sc = ej.paper_scenario("G1", seed=0)
    res = ej.simulate(sc, ej.AdaptiveETM(), T=0.105, dt=DT, record_every=10)
    tr = res.trajectory
    # Samples at 0, 10 dt, ..., 100 dt and the final 105 dt.
    np.testing.assert_allclose(np.asarray(tr.time), np.r_[np.arange(11) * 10 * DT, 0.105])
    assert tr.x.shape == (12, 6) and tr.mechanism.c.shape == (12, 6)
    np.testing.assert_array_equal(np.asarray(tr.broadcasts).sum(axis=0), np.asarray(res.triggers))
    np.testing.assert_allclose(np.asarray(tr.x[-1]), np.asarray(res.final_state.x))
    np.testing.assert_allclose(np.asarray(tr.x[0]), np.asarray(sc.x))
    np.testing.assert_allclose(float(tr.error[-1]), float(res.final_error))
    plain = ej.simulate(sc, ej.AdaptiveETM(), T=0.105, dt=DT)
    np.testing.assert_array_equal(np.asarray(plain.triggers), np.asarray(res.triggers))
    np.testing.assert_allclose(np.asarray(plain.final_state.x), np.asarray(res.final_state.x), rtol=1e-13)


def test_settling_time_is_the_first_grid_time_after_which_error_stays_below_tol():
    sc = ej.paper_scenario("G1", seed=0)
    res = ej.simulate(sc, ej.Continuous(), T=8.0, dt=DT, record_every=1)
    err = np.asarray(res.trajectory.error)
    tol = 1e-2
    above = np.flatnonzero(err > tol)
    expected = (above[-1] + 1) * DT
    np.testing.assert_allclose(float(res.settling_time), expected, rtol=1e-12)
    np.testing.assert_allclose(float(res.max_error), err.max(), rtol=1e-12)
    unsettled = ej.simulate(sc, ej.Continuous(), T=1.0, dt=DT)
    assert not bool(unsettled.settled) and np.isnan(unsettled.settling_time)
