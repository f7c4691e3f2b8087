"""The event log (`simulate(record_events=K)`, `etc_jax.simulation.event_log`) against
independent references: the plain-numpy simulator's broadcasts step by step
(benchmarks/numpy_sim.py) on the grid, the scipy continuous-time reference's event
times (located_reference.py) for located events, and the channel's own draws
recomputed from the key. Short horizons, small batches: each case compiles one
small program."""

import jax
import numpy as np
import pytest

import etc_jax as ej
import located_reference as R
from benchmarks import numpy_sim
from reference import spectral_gain

T, DT = 0.3, 1e-3


def _batch(n, seed):
    rng = np.random.default_rng(seed)
    lap, pin = ej.paper_graph("G1")
    return dict(laplacian=lap, pinning=pin, x=rng.uniform(-1, 1, (n, 6)), v=rng.uniform(-1, 1, (n, 6)),
                leader_x=rng.uniform(-1, 1, n), leader_v=rng.uniform(-1, 1, n))


def _scenario(arrays, r=None):
    pick = (lambda a: np.asarray(a)[r]) if r is not None else np.asarray
    return ej.Scenario.from_arrays(
        laplacian=arrays["laplacian"], pinning=arrays["pinning"],
        **{name: pick(arrays[name]) for name in ("x", "v", "leader_x", "leader_v")})


def test_grid_log_is_the_hand_stepped_runs_broadcasts_and_a_batch_changes_none():
    arrays = _batch(4, seed=3)
    mech = ej.ConstantThresholdETM(rho=0.1)
    res = ej.simulate(_scenario(arrays), mech, T=T, dt=DT, record_events=4000)
    ref = numpy_sim.simulate(**arrays, mechanism="constant_threshold", T=T, dt=DT, events=True)
    table = res.events
    assert (table["kind"] == "broadcast").all()
    assert len(table) > 4 * 6 * 2  # events after t = 0 too
    # Every broadcast at the grid time of the step at whose start it happens, t = 0 included.
    ours = sorted(zip(table["scenario"], table["agent"], np.round(table["time"] / DT).astype(int)))
    assert sorted(ref["events"]) == ours
    np.testing.assert_array_equal(table["time"], np.round(table["time"] / DT) * DT)
    assert np.all(res.event_log.dropped == 0) and not res.event_log.full.any()
    np.testing.assert_array_equal(res.event_log.count, np.asarray(res.triggers).sum(axis=1))

    # Scenario 2 alone, with a log of 10: the first 10 of its events in the batch,
    # the rest counted and warned about; beside a trajectory sampled every step.
    with pytest.warns(ej.simulation.simulator.EventLogFull, match="1 scenario"):
        alone = ej.simulate(_scenario(arrays, 2), mech, T=T, dt=DT, record_events=10, record_every=1)
    tr = alone.trajectory
    steps, agents = np.nonzero(np.asarray(tr.broadcasts)[1:])  # broadcasts in [t_j, t_{j+1})
    np.testing.assert_allclose(alone.event_log.time, np.asarray(tr.time)[steps[:10]], rtol=0, atol=1e-12)
    np.testing.assert_array_equal(alone.event_log.agent, agents[:10])
    log = res.event_log
    assert int(alone.event_log.count) == 10 and bool(alone.event_log.full)
    assert int(alone.event_log.dropped) == int(log.count[2]) - 10
    np.testing.assert_array_equal(alone.event_log.time, log.time[2, :10])
    np.testing.assert_array_equal(alone.event_log.agent, log.agent[2, :10])
    np.testing.assert_array_equal(alone.triggers, np.asarray(res.triggers)[2])


def test_located_times_match_the_continuous_time_reference():
    sc = ej.paper_scenario("G1", 0)
    L, k = np.asarray(sc.laplacian), np.asarray(sc.pinning)
    a = spectral_gain(L, k)
    T_located, dt = 0.5, 1e-3
    ref = R.simulate(R.exponential(L, k, a, 0.01, 0.1, 0.5), np.asarray(sc.x), np.asarray(sc.v),
                     float(sc.leader_x), float(sc.leader_v), T_located, rtol=1e-12, atol=1e-12)
    res = ej.simulate(sc, ej.ExponentialETM(c0=0.01, c1=0.1, rate=0.5, gain=a), T=T_located, dt=dt,
                      events="located", record_events=500)
    table = res.events
    np.testing.assert_array_equal(np.asarray(res.triggers), ref.counts)
    assert ref.counts.sum() > 2 * sc.n_agents
    for agent, times in enumerate(ref.times):
        ours = np.sort(table.loc[table["agent"] == agent, "time"].to_numpy())
        assert len(ours) == len(times)
        # Within 1e-6 s, a thousandth of the step: located, not rounded to the grid.
        np.testing.assert_allclose(ours, times, rtol=0, atol=1e-3 * dt)
    off_grid = np.abs(table["time"] / dt - np.round(table["time"] / dt)) > 1e-3
    assert off_grid.sum() > 0

    # In a batch of three whose located instants go through the work queue (a
    # queue of 2 places), scenario 0's log is the one it has alone.
    others = [ej.paper_scenario("G1", seed) for seed in (0, 1, 2)]
    batch = ej.Scenario.from_arrays(laplacian=L, pinning=k, **{
        name: np.stack([np.asarray(getattr(o, name)) for o in others]) for name in ("x", "v", "leader_x", "leader_v")})
    queued = ej.simulate(batch, ej.ExponentialETM(c0=0.01, c1=0.1, rate=0.5, gain=a), T=T_located, dt=dt,
                         events="located", record_events=500,
                         options=ej.ExecutionOptions(located_queue=2, located_small_queue=0))
    n = int(res.event_log.count)
    assert int(queued.event_log.count[0]) == n
    np.testing.assert_array_equal(queued.event_log.agent[0, :n], res.event_log.agent[:n])
    np.testing.assert_allclose(queued.event_log.time[0, :n], res.event_log.time[:n], rtol=0, atol=1e-12)


def test_channel_losses_and_delayed_deliveries():
    sc = ej.paper_scenario("G1", 1)
    delay_steps, p = 3, 0.4
    key = jax.random.key(7)
    channel = ej.Channel(delay=delay_steps * DT, dropout=p)
    res = ej.simulate(sc, ej.ConstantThresholdETM(rho=0.1), T=T, dt=DT, channel=channel, key=key,
                      record_events=4000)
    table = res.events
    kinds = {kind: table[table["kind"] == kind] for kind in ej.simulation.event_log.KINDS}
    np.testing.assert_array_equal(kinds["broadcast"].groupby("agent").size().to_numpy(), res.triggers)
    lost_per_agent = kinds["lost"].groupby("agent").size().reindex(range(6), fill_value=0).to_numpy()
    np.testing.assert_array_equal(lost_per_agent, res.lost)
    assert 0 < int(np.sum(res.lost)) < np.sum(res.triggers) - 6
    # The channel's draws recomputed: broadcast at step k > 0 is lost where u(k, i) < p.
    key_r = jax.random.fold_in(key, 0)
    lost = set(zip(kinds["lost"]["agent"], np.round(kinds["lost"]["time"] / DT).astype(int)))
    delivered = set(zip(kinds["delivered"]["agent"], np.round(kinds["delivered"]["time"] / DT).astype(int)))
    n_steps = round(T / DT)
    for i, t in zip(kinds["broadcast"]["agent"], kinds["broadcast"]["time"]):
        step = round(t / DT)
        u = jax.random.uniform(jax.random.fold_in(jax.random.fold_in(key_r, step), 0), (6,), jnp_float())[i]
        if step > 0 and float(u) < p:
            assert (i, step) in lost and (i, step + delay_steps) not in delivered
        else:
            assert (i, step) not in lost
            arrives = 0 if step == 0 else step + delay_steps
            assert ((i, arrives) in delivered) == (arrives < n_steps)


def jnp_float():
    return jax.numpy.float64 if jax.config.jax_enable_x64 else jax.numpy.float32


@pytest.mark.parametrize("value", [0, -3, 2.5, True, "10"])
def test_bad_record_events(value):
    sc = ej.paper_scenario("G1", 0)
    with pytest.raises(ValueError, match="record_events must be None or a positive int"):
        ej.simulate(sc, ej.AdaptiveETM(), T=0.01, dt=1e-3, record_events=value)


def test_events_without_a_log_is_an_error():
    res = ej.simulate(ej.paper_scenario("G1", 0), ej.AdaptiveETM(), T=0.002, dt=1e-3)
    assert res.event_log is None
    with pytest.raises(ValueError, match="no event log"):
        res.events


def test_plots_of_the_log():
    import matplotlib
    matplotlib.use("Agg")
    sc = ej.paper_scenario("G1", 0)
    res = ej.simulate(sc, ej.ConstantThresholdETM(rho=0.1), T=T, dt=DT, record_events=2000)
    ax = ej.plots.event_raster(res, scenario=0)
    labels = [t.get_text() for t in ax.get_yticklabels()]
    assert labels == [f"{i + 1} ({c})" for i, c in enumerate(np.asarray(res.triggers))]
    gaps = ej.plots.inter_event_gaps(res)
    assert len(gaps) == int(np.sum(res.triggers)) - 6 and gaps.min() >= DT * (1 - 1e-9)
    np.testing.assert_allclose(gaps.min(), float(res.min_inter_event))
    ax = ej.plots.inter_event_histogram(res, DT, cap=32)
    assert ax.get_xscale() == "log"
    assert [line.get_xdata()[0] for line in ax.get_lines()] == [DT, DT / 32]


def test_keep_events_in_a_sweep(tmp_path, no_sweep_figures):
    import pandas as pd
    from etc_jax.sweep import parse_config, run_sweep

    config = parse_config({
        "name": "events", "seed": 1, "replicates": 3, "T": 0.05, "dt": 0.01, "keep_events": 2,
        "topology": {"family": "paper:G1"},
        "mechanism": [{"kind": "constant_threshold", "grid": {"rho": [0.0, 0.3]}}],
    }, source="events.toml")
    out = run_sweep(config, tmp_path / "events", progress=False).out_dir
    events = pd.read_csv(out / "events.csv.gz")
    runs = pd.read_csv(out / "runs.csv")
    assert sorted(events["replicate"].unique()) == [0, 1]
    assert set(events["kind"]) == {"broadcast"} and (events["dropped"] == 0).all()
    counts = events.groupby(["rho", "replicate"]).size()
    kept = runs[runs["replicate"] < 2].set_index(["rho", "replicate"])["triggers_total"]
    pd.testing.assert_series_equal(counts.sort_index(), kept.sort_index(), check_names=False)


def test_a_run_without_events_has_an_empty_log():
    # The open loop never broadcasts: its log has no entry, counts nothing and
    # drops nothing (a scenario with no record at all once failed to expand).
    sc = ej.paper_scenario("G1", seed=0)
    res = ej.simulate(sc, ej.OpenLoop(), T=0.02, dt=1e-3, record_events=8, devices=1)
    assert len(res.events) == 0 and int(res.event_log.dropped) == 0 and int(np.sum(res.triggers)) == 0
