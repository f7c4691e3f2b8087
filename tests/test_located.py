"""Located events (`simulate(events="located")`) against an independent
continuous-time reference (`located_reference.py`: scipy DOP853, terminal events,
restarts and the cascade check), and their invariants.

Horizons are short (under a second of simulated time): the event sequences of
these systems become sensitive after a few seconds, and each reference is first
checked against itself at a looser tolerance (its conditioning).
"""

import jax
import numpy as np
import pytest
from scipy.integrate import solve_ivp

import etc_jax as ej
from etc_jax.problem import graphs, topologies
import located_reference as R
from reference import baseline_rhs, spectral_gain

VMAP = ej.ExecutionOptions(batch_last=False)


def _graph(name, seed):
    if name in ("G1", "G2"):
        return ej.paper_scenario(name, seed)
    topo = topologies.random_topology(jax.random.key(seed), "erdos_renyi", 8, p=0.5)
    x, v, x0, v0 = graphs.draw_initial_state(jax.random.key(seed + 100), 8)
    return ej.Scenario.from_arrays(laplacian=np.asarray(topo.laplacian), pinning=np.asarray(topo.pinning),
                                   x=np.asarray(x), v=np.asarray(v), leader_x=float(x0), leader_v=float(v0))


def _rule(name, sc):
    L, k = np.asarray(sc.laplacian), np.asarray(sc.pinning)
    a = spectral_gain(L, k)
    if name == "exponential":
        return R.exponential(L, k, a, 0.01, 0.1, 0.5), ej.ExponentialETM(c0=0.01, c1=0.1, rate=0.5, gain=a)
    if name == "constant_threshold":
        return R.constant_threshold(L, k, a, 0.5), ej.ConstantThresholdETM(rho=0.5, gain=a)
    return R.adaptive(L, k), ej.AdaptiveETM()


def _reference(rule, sc, T, tol=1e-12):
    return R.simulate(rule, np.asarray(sc.x), np.asarray(sc.v), float(sc.leader_x), float(sc.leader_v), T,
                      rtol=tol, atol=tol)


def _state_error(res, ref):
    return max(np.abs(np.asarray(res.final_state.x) - ref.y["x"]).max(),
               np.abs(np.asarray(res.final_state.v) - ref.y["v"]).max())


@pytest.mark.parametrize("rule,graph,seed,T", [
    ("exponential", "G1", 0, 0.5),
    ("exponential", "G2", 0, 0.5),
    ("exponential", "random", 1, 0.4),
    ("constant_threshold", "G2", 0, 0.3),
    ("adaptive", "G1", 3, 0.6),
    ("adaptive", "G2", 11, 0.3),
])
def test_counts_and_states_match_the_continuous_time_reference(rule, graph, seed, T):
    sc = _graph(graph, seed)
    ref_rule, mech = _rule(rule, sc)
    ref = _reference(ref_rule, sc, T)
    loose = _reference(ref_rule, sc, T, tol=1e-11)
    # The reference is well conditioned over this horizon: the same events at two
    # tolerances, states agreeing far below what is asserted.
    np.testing.assert_array_equal(ref.counts, loose.counts)
    assert max(np.abs(ref.y["x"] - loose.y["x"]).max(), np.abs(ref.y["v"] - loose.y["v"]).max()) < 1e-8
    assert ref.counts.sum() > sc.n_agents  # some events besides t = 0
    # The adaptive ETM's fast initial transient (beta = 30, gamma = 35, large early
    # c_i q_i) wants a finer step for 1e-7: its RK4 error at t = 1 ms is 2e-8 at
    # dt = 2.5e-4 already, with or without events.
    dt = 1.25e-4 if rule == "adaptive" else 5e-4
    res = ej.simulate(sc, mech, T=T, dt=dt, events="located", options=VMAP)
    np.testing.assert_array_equal(np.asarray(res.triggers), ref.counts)
    assert _state_error(res, ref) < 1e-7
    assert not bool(res.zeno_suspected) and int(res.event_overflow) == 0
    gaps = [np.diff(t) for t in ref.times if len(t) > 1]
    np.testing.assert_allclose(float(res.min_inter_event), min(g.min() for g in gaps), rtol=1e-6)


def _slope(dts, errors):
    return np.polyfit(np.log(dts), np.log(errors), 1)[0]


def test_state_error_falls_like_dt4_located():
    sc = _graph("G1", 0)
    ref_rule, mech = _rule("exponential", sc)
    T = 0.5
    ref = _reference(ref_rule, sc, T, tol=1e-13)
    dts = [1e-3, 5e-4, 2.5e-4]
    errors, grid_errors = [], []
    for dt in dts:
        res = ej.simulate(sc, mech, T=T, dt=dt, events="located", options=VMAP)
        np.testing.assert_array_equal(np.asarray(res.triggers), ref.counts)
        errors.append(_state_error(res, ref))
        grid_errors.append(_state_error(ej.simulate(sc, mech, T=T, dt=dt, options=VMAP), ref))
    assert _slope(dts, errors) > 3.5, errors
    # On the grid each event waits for the next grid time: errors of order dt
    # times the jump of the control at an event, here far above the located ones
    # (and not even monotone in dt, as the event sequence changes with dt).
    assert min(grid_errors) > 1e4 * max(errors), (grid_errors, errors)


def test_zeno_adaptive_on_g2_is_flagged_and_finishes():
    # From these initial states agent 1 accumulates events near t = 0.0177 s in
    # continuous time: the reference makes thousands of events there.
    sc = ej.paper_scenario("G2", 0)
    ref_rule, mech = _rule("adaptive", sc)
    ref = R.simulate(ref_rule, np.asarray(sc.x), np.asarray(sc.v), float(sc.leader_x), float(sc.leader_v),
                     0.05, max_events=2000)
    assert not ref.complete and ref.counts[0] > 1000
    res = ej.simulate(sc, mech, T=0.05, dt=1e-3, events="located", max_events_per_step=8, options=VMAP)
    assert bool(res.zeno_suspected) and int(res.event_overflow) > 0
    # One step caps at 8 located instants (and a cascade of at most N per instant).
    assert int(np.asarray(res.triggers).sum()) <= 6 + 50 * (8 + 1) * 6


def test_continuous_is_the_plain_ode():
    sc = _graph("G1", 0)
    L, k = np.asarray(sc.laplacian), np.asarray(sc.pinning)
    a = spectral_gain(L, k)
    n, T = sc.n_agents, 0.5

    def f(t, z):
        y = dict(x=z[:n], v=z[n:2 * n], x0=z[2 * n], v0=z[2 * n + 1])
        r = baseline_rhs(L, k, a, y, dict(x=y["x"], v=y["v"]))
        return np.concatenate([r["x"], r["v"], [r["x0"], r["v0"]]])

    z0 = np.concatenate([sc.x, sc.v, [float(sc.leader_x), float(sc.leader_v)]])
    sol = solve_ivp(f, (0, T), z0, method="DOP853", rtol=1e-12, atol=1e-12)
    res = ej.simulate(sc, ej.Continuous(gain=a), T=T, dt=1e-3, events="located", options=VMAP)
    assert np.abs(np.asarray(res.final_state.x) - sol.y[:n, -1]).max() < 1e-9
    assert np.abs(np.asarray(res.final_state.v) - sol.y[n:2 * n, -1]).max() < 1e-9
    # One broadcast per agent and grid step, as on the grid.
    np.testing.assert_array_equal(np.asarray(res.triggers), 500)


@pytest.mark.parametrize("dt", [7e-4, 3e-3])
def test_periodic_fires_at_exact_multiples_whatever_dt(dt):
    sc = _graph("G1", 0)
    period, T = 0.013, 0.2  # not a multiple of any dt here
    res = ej.simulate(sc, ej.Periodic(period=period), T=T, dt=dt, events="located", options=VMAP)
    np.testing.assert_array_equal(np.asarray(res.triggers), int(np.floor(T / period)) + 1)
    np.testing.assert_allclose(float(res.min_inter_event), period, rtol=1e-9)


def test_open_loop_never_fires():
    sc = _graph("G1", 0)
    res = ej.simulate(sc, ej.OpenLoop(), T=0.1, dt=1e-3, events="located", options=VMAP)
    np.testing.assert_array_equal(np.asarray(res.triggers), 0)
    assert float(res.min_inter_event) == np.inf


def _batch(graph="G2", size=4, seed=5):
    L, p = graphs.paper_graph(graph)
    draws = [graphs.draw_initial_state(k, 6) for k in jax.random.split(jax.random.key(seed), size)]
    return ej.Scenario.from_arrays(
        laplacian=L, pinning=p, x=np.stack([np.asarray(d[0]) for d in draws]),
        v=np.stack([np.asarray(d[1]) for d in draws]), leader_x=np.array([float(d[2]) for d in draws]),
        leader_v=np.array([float(d[3]) for d in draws]))


def test_batch_last_strict_equals_one_by_one():
    sc = _batch(size=2)
    mech = ej.ExponentialETM(c0=0.01, c1=0.1, rate=0.5)
    strict = ej.ExecutionOptions(strict_batch_last=True, located_batch_last=True)
    batch = ej.simulate(sc, mech, T=0.05, dt=1e-3, events="located", options=strict, record_every=20)
    for i in range(sc.batch_size):
        # One by one through jax.vmap (batch axis first): a different program.
        one = ej.simulate(sc.take(i), mech, T=0.05, dt=1e-3, events="located", options=VMAP, record_every=20)
        np.testing.assert_array_equal(np.asarray(one.triggers), np.asarray(batch.triggers[i]))
        # Batch-last's vectorised sin is within a few ulp of libm's.
        np.testing.assert_allclose(np.asarray(one.final_state.x), np.asarray(batch.final_state.x[i]),
                                   rtol=0, atol=1e-11)
        np.testing.assert_array_equal(np.asarray(one.trajectory.broadcasts),
                                      np.asarray(batch.trajectory.broadcasts[i]))
    # The trajectory's broadcasts per sample interval add up to the counts.
    np.testing.assert_array_equal(np.asarray(batch.trajectory.broadcasts).sum(axis=1),
                                  np.asarray(batch.triggers))


def test_chunks_do_not_change_results():
    sc = _batch(size=3)
    mech = ej.AdaptiveETM()
    whole = ej.simulate(sc, mech, T=0.05, dt=1e-3, events="located", options=VMAP)
    chunked = ej.simulate(sc, mech, T=0.05, dt=1e-3, events="located", options=VMAP, max_batch=2)
    np.testing.assert_array_equal(np.asarray(whole.triggers), np.asarray(chunked.triggers))
    np.testing.assert_array_equal(np.asarray(whole.final_state.x), np.asarray(chunked.final_state.x))
    np.testing.assert_array_equal(np.asarray(whole.event_overflow), np.asarray(chunked.event_overflow))


@pytest.mark.parametrize("kwargs,message", [
    (dict(events="foo"), r"events='foo' is not an option"),
    (dict(events="located", max_events_per_step=0), r"max_events_per_step must be a positive int, got 0"),
    (dict(events="located", max_events_per_step=2.0), r"max_events_per_step must be a positive int, got 2.0"),
    (dict(events="located", max_events_per_step=True), r"max_events_per_step must be a positive int, got True"),
    (dict(events="located", channel=ej.Channel(delay=0.002)), r"channel= is not supported with events='located'"),
])
def test_input_errors(kwargs, message):
    with pytest.raises(ValueError, match=message):
        ej.simulate(ej.paper_scenario("G1", 0), ej.AdaptiveETM(), T=0.1, dt=1e-3, **kwargs)


def test_every_located_loop_gives_the_same_instants():
    # `located_run` (one loop over located instants for the whole run) against
    # `located_step` in a scan over grid steps, its loop over a step's instants a
    # work queue of 3 scenarios, then of 2 once two are left (the whole
    # batch while more than half of it has work, as at k = 0; then busy scenarios
    # wait for their places) or, with the
    # default queue of 32, more places than scenarios (the loop masked over the
    # whole batch, as with located_queue=0): the same instants in the same order
    # per scenario, so the same counts, flags and states, in a batch whose
    # scenarios need different numbers of instants (the exponential rule on G2,
    # three random initial states and the paper's example, seed 0; with a cap of 2
    # per step one of them reaches it). Also one loop with the Laplacian as one
    # matrix product (`vmap_written_out=False`): the same instants up to rounding.
    sc = _batch(size=3)  # G2 and random initial states
    zeno = ej.paper_scenario("G2", 0)
    sc = ej.Scenario.from_arrays(
        laplacian=np.asarray(zeno.laplacian), pinning=np.asarray(zeno.pinning),
        x=np.concatenate([np.asarray(sc.x), np.asarray(zeno.x)[None]]),
        v=np.concatenate([np.asarray(sc.v), np.asarray(zeno.v)[None]]),
        leader_x=np.append(np.asarray(sc.leader_x), float(zeno.leader_x)),
        leader_v=np.append(np.asarray(sc.leader_v), float(zeno.leader_v)))
    loops = [dict(located_one_loop=True), dict(located_queue=3, located_small_queue=2), {}, dict(located_one_loop=True, vmap_written_out=False)]
    mech = ej.ExponentialETM(c0=0.01, c1=0.1, rate=0.5)
    a, *others = [ej.simulate(sc, mech, T=0.03, dt=1e-3, events="located", max_events_per_step=2,
                              record_every=10, options=ej.ExecutionOptions(**loop)) for loop in loops]
    flagged = np.asarray(a.zeno_suspected)
    assert flagged.any() and not flagged.all()
    assert np.asarray(a.triggers).sum(axis=1).min() > 6  # events after the initial broadcast in every scenario
    for loop, b in zip(loops[1:], others):
        for name in ("triggers", "zeno_suspected", "event_overflow", "resolution_limited"):
            np.testing.assert_array_equal(np.asarray(getattr(a, name)), np.asarray(getattr(b, name)),
                                          err_msg=f"{name} {loop}")
        np.testing.assert_array_equal(np.asarray(a.trajectory.broadcasts), np.asarray(b.trajectory.broadcasts))
        np.testing.assert_allclose(np.asarray(a.min_inter_event), np.asarray(b.min_inter_event), rtol=1e-12)
        np.testing.assert_allclose(np.asarray(a.final_state.x), np.asarray(b.final_state.x), rtol=0, atol=1e-12)
        np.testing.assert_allclose(np.asarray(a.trajectory.v), np.asarray(b.trajectory.v), rtol=0, atol=1e-12)
