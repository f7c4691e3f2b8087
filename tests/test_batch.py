"""Batches: a batch equals the loop over its scenarios; a diverging scenario stays
alone, and a batch stops once all of it has diverged; calling again with new values
of the same shapes does not recompile."""

from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import etc_jax as ej
from etc_jax.simulation import simulator as simulate_module
from etc_jax.execution._batch_last import vmap_last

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


def _fields(result):
    return {jax.tree_util.keystr(path): np.asarray(leaf)
            for path, leaf in jax.tree_util.tree_flatten_with_path(result)[0]}


@pytest.mark.parametrize("events", ["grid", "located"])
def test_a_batch_stops_when_all_diverged_and_no_number_changes(events):
    """Once every scenario of a batch has diverged the run stops (a diverged step
    changes nothing). Reference: the same diverging scenarios beside one that never
    diverges, which keeps the loop running to T; every result field, bit for bit."""
    arrays = batch_of(3, seed=4)
    mech = ej.Continuous if events == "grid" else ej.ConstantThresholdETM
    # The first two diverge after 8-22 steps, having broadcast first.
    gains = np.array([300.0, 200.0, 5.0 if events == "grid" else 1.0])
    kwargs = dict(T=2.0, dt=DT, events=events)
    full = ej.simulate(ej.Scenario.from_arrays(**arrays), mech(gain=gains), **kwargs)
    assert list(np.asarray(full.diverged)) == [True, True, False]
    early = ej.simulate(ej.Scenario.from_arrays(**{k: a[:2] for k, a in arrays.items()}), mech(gain=gains[:2]),
                        **kwargs)
    alone = ej.simulate(single(arrays, 1), mech(gain=gains[1]), **kwargs)
    full, early, alone = _fields(full), _fields(early), _fields(alone)
    assert full.keys() == early.keys() == alone.keys()
    for name in full:
        np.testing.assert_array_equal(early[name], full[name][:2], err_msg=name)
        np.testing.assert_array_equal(alone[name], full[name][1], err_msg=name)


def test_run_steps_stops_when_every_scenario_has_diverged():
    """`_run_steps` with a counting step: lanes that diverge after 3 and 5 steps stop
    the batch's loop after 5 (every lane steps 5 times); with a lane that never
    diverges, all 100 steps; alone, its own 3. The step counter ends at 100."""
    class Ode(NamedTuple):
        x: Any

    class Carry(NamedTuple):
        step: Any
        diverged: Any
        ode: Any
        executed: Any
        limit: Any

    def step(c):
        c = c._replace(step=c.step + 1, executed=c.executed + 1)
        return c._replace(diverged=c.diverged | (c.executed >= c.limit)), jnp.zeros(c.ode.x.shape, jnp.int32)

    def run(limit):
        carry = Carry(jnp.zeros((), jnp.int32), jnp.zeros((), bool), Ode(jnp.zeros(2)),
                      jnp.zeros((), jnp.int32), limit)
        out, _ = simulate_module._run_steps(step, carry, 100)
        return out.executed, out.step

    assert [int(a) for a in run(jnp.int32(3))] == [3, 100]
    for batched in (jax.vmap(run), vmap_last(run, 2)):
        executed, steps = batched(jnp.asarray([3, 5], jnp.int32))
        assert list(np.asarray(executed)) == [5, 5] and list(np.asarray(steps)) == [100, 100]
        executed, _ = batched(jnp.asarray([3, 10**6], jnp.int32))
        assert list(np.asarray(executed)) == [100, 100]
