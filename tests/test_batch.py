"""Batches: a batch equals the loop over its scenarios; a diverging scenario stays
alone; calling again with new values of the same shapes does not recompile."""

import jax
import numpy as np
import pytest

import etc_jax as ej
from etc_jax import simulator as simulate_module

T, DT = 0.4, 2e-3


def batch_of(n, seed=0):
    rng = np.random.default_rng(seed)
    graphs = [ej.paper_graph("G1" if i % 2 == 0 else "G2") for i in range(n)]
    return dict(
        laplacian=np.stack([g[0] for g in graphs]),
        pinning=np.stack([g[1] for g in graphs]),
        x=rng.uniform(-1, 1, (n, 6)),
        v=rng.uniform(-1, 1, (n, 6)),
        leader_x=rng.uniform(-1, 1, n),
        leader_v=rng.uniform(-1, 1, n),
    )


def single(arrays, i):
    return ej.Scenario.from_arrays(**{k: a[i] for k, a in arrays.items()})


def assert_same(batched, i, alone):
    for field in ("triggers", "resolution_limited", "settled", "diverged"):
        np.testing.assert_array_equal(np.asarray(getattr(batched, field))[i], np.asarray(getattr(alone, field)),
                                      err_msg=field)
    for field in ("settling_time", "final_error", "max_error", "min_inter_event", "control_energy", "gain"):
        np.testing.assert_allclose(np.asarray(getattr(batched, field))[i], np.asarray(getattr(alone, field)),
                                   rtol=1e-12, atol=0, equal_nan=True, err_msg=field)
    for a, b in zip(jax.tree_util.tree_leaves(batched.final_state), jax.tree_util.tree_leaves(alone.final_state)):
        np.testing.assert_allclose(np.asarray(a)[i], np.asarray(b), rtol=1e-12, atol=1e-15)


@pytest.mark.parametrize(
    "make",
    [
        lambda rho: ej.AdaptiveETM(d0=0.02 + rho),
        lambda rho: ej.ConstantThresholdETM(rho=rho),
    ],
    ids=["adaptive", "constant_threshold"],
)
def test_batch_equals_loop(make):
    arrays = batch_of(8)
    rhos = np.linspace(0.0, 0.35, 8)
    batched = ej.simulate(ej.Scenario.from_arrays(**arrays), make(rhos), T=T, dt=DT)
    assert batched.triggers.shape == (8, 6)
    assert batched.settling_time.shape == (8,)
    for i in range(8):
        assert_same(batched, i, ej.simulate(single(arrays, i), make(rhos[i]), T=T, dt=DT))


def test_mechanism_grid_broadcasts_an_unbatched_scenario():
    sc = ej.paper_scenario("G1", seed=0)
    rhos = np.array([0.0, 0.1, 0.5])
    grid = ej.simulate(sc, ej.ConstantThresholdETM(rho=rhos), T=T, dt=DT)
    assert grid.triggers.shape == (3, 6)
    for i, rho in enumerate(rhos):
        alone = ej.simulate(sc, ej.ConstantThresholdETM(rho=rho), T=T, dt=DT)
        np.testing.assert_array_equal(np.asarray(grid.triggers)[i], np.asarray(alone.triggers))


def test_diverging_scenario_is_flagged_and_isolated():
    arrays = batch_of(4, seed=1)
    # RK4 is stable for |lambda dt| < 2.8; a gain of 1e5 puts scenario 2 far outside.
    gains = np.array([5.0, 8.0, 1e5, 12.0])
    batched = ej.simulate(ej.Scenario.from_arrays(**arrays), ej.Continuous(gain=gains), T=T, dt=DT)
    diverged = np.asarray(batched.diverged)
    np.testing.assert_array_equal(diverged, [False, False, True, False])
    assert np.isinf(batched.final_error[2]) and np.isnan(batched.settling_time[2])
    assert not batched.settled[2]
    assert np.isfinite(batched.diverged_time[2]) and batched.diverged_time[2] < T
    # It stopped advancing: its frozen state is finite.
    assert all(np.all(np.isfinite(np.asarray(a)[2])) for a in jax.tree_util.tree_leaves(batched.final_state))
    # It stopped broadcasting too: fewer broadcasts than steps.
    assert int(batched.triggers[2].max()) < round(T / DT)
    for i in (0, 1, 3):
        assert_same(batched, i, ej.simulate(single(arrays, i), ej.Continuous(gain=gains[i]), T=T, dt=DT))


def test_same_shapes_do_not_recompile():
    arrays = batch_of(4, seed=2)
    sc = ej.Scenario.from_arrays(**arrays)
    ej.simulate(sc, ej.ConstantThresholdETM(rho=np.full(4, 0.1)), T=T, dt=DT)
    before = simulate_module._run_batch._cache_size()
    other = ej.Scenario.from_arrays(**batch_of(4, seed=3))
    ej.simulate(other, ej.ConstantThresholdETM(rho=np.full(4, 0.3), margin=2.0), T=T, dt=DT)
    ej.simulate(sc, ej.ConstantThresholdETM(rho=np.full(4, 0.7)), T=T, dt=1.25 * DT * 0.8)
    assert simulate_module._run_batch._cache_size() == before


def test_new_batch_sizes_of_the_same_chunks_compile_nothing_and_results_are_numpy(caplog):
    """Padding, slicing and joining a batch is done on the host, and mechanisms are
    bound per chunk: batch sizes not seen before that run in chunks of a size seen
    before (16) compile nothing, not one small program per array op."""
    rng = np.random.default_rng(4)
    n = 9  # a size no other test of this file uses
    lap = 2.0 * np.eye(n) - np.roll(np.eye(n), 1, 0) - np.roll(np.eye(n), -1, 0)  # a ring
    pin = np.zeros(n)
    pin[0] = 1.0

    def batch(b):
        return ej.Scenario.from_arrays(laplacian=lap, pinning=pin, x=rng.uniform(-1, 1, (b, n)),
                                       v=rng.uniform(-1, 1, (b, n)), leader_x=rng.uniform(-1, 1, b),
                                       leader_v=rng.uniform(-1, 1, b))

    first = ej.simulate(batch(3), ej.AdaptiveETM(), T=T, dt=DT)
    seven, twenty_one = batch(7), batch(21)
    caplog.set_level("WARNING")
    with jax.log_compiles():
        padded = ej.simulate(seven, ej.AdaptiveETM(), T=T, dt=DT)
        # Two chunks of 16 on one device, the second one padded.
        chunked = ej.simulate(twenty_one, ej.AdaptiveETM(), T=T, dt=DT, max_batch=16, devices=1)
    compiled = [r.getMessage().split(" with ")[0] for r in caplog.records if r.getMessage().startswith("Compiling")]
    assert compiled == [], compiled
    for result in (first, padded, chunked):
        assert all(isinstance(a, np.ndarray) for a in jax.tree_util.tree_leaves(result))
    assert padded.triggers.shape == (7, n) and chunked.triggers.shape == (21, n)
    # Scenario 20 of the chunked batch is row 4 of its padded second chunk: it equals
    # the same scenario run in a batch of its own.
    last = {name: np.asarray(getattr(twenty_one, name))[20:] for name in ("x", "v", "leader_x", "leader_v")}
    alone = ej.simulate(ej.Scenario.from_arrays(laplacian=lap, pinning=pin, **last), ej.AdaptiveETM(), T=T, dt=DT)
    for a, b in zip(jax.tree_util.tree_leaves(chunked), jax.tree_util.tree_leaves(alone)):
        np.testing.assert_array_equal(a[20], b[0])
