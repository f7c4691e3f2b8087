"""simulate(method="dopri5"): error-controlled sub-steps inside each grid step, in
both event modes, against independent references (scipy's DOP853 on the grid's
held-value ODE, `located_reference.py` in continuous time), and the divergence
causes ("step", "state") and the Zeno rule.

The stiff case is the one of docs/integration.md: 50-agent Erdos-Renyi graphs
(p = 0.3, weights and leader weights in [1, 5], 10 % informed), seed 77, float64,
where RK4 at dt = 1e-3 diverges within 5 ms in every replicate.
"""

import jax
import numpy as np
import pytest
from scipy.integrate import solve_ivp

import etc_jax as ej
import located_reference as R
from reference import adaptive_fires, adaptive_rhs, baseline_rhs, constant_threshold_fires, spectral_gain

VMAP = ej.ExecutionOptions(batch_last=False)
TIGHT = dict(method="dopri5", rtol=1e-10, atol=1e-12)


def _case(rule):
    if rule == "adaptive":
        return ej.paper_scenario("G1", 3), ej.AdaptiveETM(), 0.6
    sc = ej.paper_scenario("G2", 0)
    L, k = np.asarray(sc.laplacian), np.asarray(sc.pinning)
    return sc, ej.ConstantThresholdETM(rho=0.5, gain=spectral_gain(L, k)), 0.3


def _state_error(res, y):
    return max(np.abs(np.asarray(res.final_state.x) - y["x"]).max(),
               np.abs(np.asarray(res.final_state.v) - y["v"]).max())


def grid_reference(rule, sc, T, dt):
    """The grid semantics in numpy: at t_k the trigger from the state and held values
    (every agent at k = 0), held := current where it fires, then scipy's DOP853 at
    1e-12 over [t_k, t_{k+1}] with the held values constant. (counts, final state)."""
    L, k = np.asarray(sc.laplacian), np.asarray(sc.pinning)
    n = L.shape[0]
    y = dict(x=np.asarray(sc.x, float), v=np.asarray(sc.v, float), x0=float(sc.leader_x), v0=float(sc.leader_v))
    if rule == "adaptive":
        names, sends = ("w", "c", "d"), ("x",)
        y.update(w=np.zeros(n), c=np.ones(n), d=np.full(n, 0.1))
        p = dict(R.ADAPTIVE, xi=R.PAPER_XI)
        rhs = lambda y, h: adaptive_rhs(L, k, p, y, h)  # noqa: E731
        fires = lambda y, h: adaptive_fires(L, k, y, h)  # noqa: E731
    else:
        names, sends = (), ("x", "v")
        a = spectral_gain(L, k)
        rhs = lambda y, h: baseline_rhs(L, k, a, y, h)  # noqa: E731
        fires = lambda y, h: constant_threshold_fires(L, k, 0.5, y, h)  # noqa: E731
    order = ("x", "v", "x0", "v0") + names
    sizes = [np.size(y[m]) for m in order]

    def pack(y):
        return np.concatenate([np.atleast_1d(y[m]) for m in order])

    def unpack(z):
        out, i = {}, 0
        for m, size in zip(order, sizes):
            out[m] = z[i] if m in ("x0", "v0") else z[i:i + size]
            i += size
        return out

    held = {m: y[m].copy() for m in sends}
    counts = np.zeros(n, int)
    steps = int(round(T / dt))
    for step in range(steps):
        fire = np.ones(n, bool) if step == 0 else fires(y, held)
        for m in sends:
            held[m] = np.where(fire, y[m], held[m])
        counts += fire
        sol = solve_ivp(lambda t, z: pack({m: np.atleast_1d(r) for m, r in rhs(unpack(z), held).items()
                                           if m != "energy"}),
                        (step * dt, (step + 1) * dt), pack(y), method="DOP853", rtol=1e-12, atol=1e-12)
        y = unpack(sol.y[:, -1])
    return counts, y


@pytest.mark.parametrize("rule", ["adaptive", "constant_threshold"])
def test_grid_matches_scipy_on_the_held_value_ode(rule):
    sc, mech, T = _case(rule)
    dt = 1e-3
    counts, y = grid_reference(rule, sc, T, dt)
    res = ej.simulate(sc, mech, T=T, dt=dt, **TIGHT)
    np.testing.assert_array_equal(np.asarray(res.triggers), counts)
    error = _state_error(res, y)
    assert error < 1e-9, error
    assert int(res.unresolved_steps) == 0 and not bool(res.diverged) and str(res.diverged_cause) == ""
    # RK4 on the same grid: the same broadcasts, its own error larger (measured 1.4e-9 for
    # the adaptive ETM, whose first milliseconds are fast, 1.8e-12 for the baseline).
    rk4 = ej.simulate(sc, mech, T=T, dt=dt)
    np.testing.assert_array_equal(np.asarray(rk4.triggers), counts)
    assert _state_error(rk4, y) > error
    # At its default tolerances dopri5 meets RK4's answer to about its rtol.
    default = ej.simulate(sc, mech, T=T, dt=dt, method="dopri5")
    np.testing.assert_array_equal(np.asarray(default.triggers), counts)
    assert _state_error(default, y) < 1e-5


@pytest.mark.parametrize("rule", ["adaptive", "constant_threshold"])
def test_located_matches_the_continuous_time_reference_at_dt_1e3(rule):
    # tests/test_located.py needs dt = 1.25e-4 with RK4 for the adaptive ETM's state
    # to 1e-7 (its fast first milliseconds); the error-controlled sub-steps get there
    # at dt = 1e-3.
    sc, mech, T = _case(rule)
    ref_rule = R.adaptive(np.asarray(sc.laplacian), np.asarray(sc.pinning)) if rule == "adaptive" else \
        R.constant_threshold(np.asarray(sc.laplacian), np.asarray(sc.pinning), float(mech.gain), 0.5)
    ref = R.simulate(ref_rule, np.asarray(sc.x), np.asarray(sc.v), float(sc.leader_x), float(sc.leader_v), T)
    assert ref.counts.sum() > sc.n_agents
    res = ej.simulate(sc, mech, T=T, dt=1e-3, events="located", options=VMAP, **TIGHT)
    np.testing.assert_array_equal(np.asarray(res.triggers), ref.counts)
    assert _state_error(res, ref.y) < 1e-7
    assert not bool(res.zeno_suspected) and int(res.unresolved_steps) == 0
    gaps = [np.diff(t) for t in ref.times if len(t) > 1]
    np.testing.assert_allclose(float(res.min_inter_event), min(g.min() for g in gaps), rtol=1e-6)
    rk4 = ej.simulate(sc, mech, T=T, dt=1e-3, events="located", options=VMAP)
    assert _state_error(rk4, ref.y) > _state_error(res, ref.y)


def test_float32_agrees_with_float64():
    sc, mech, T = _case("adaptive")
    for events in ("grid", "located"):
        ref = ej.simulate(sc, mech, T=T, dt=1e-3, method="dopri5", events=events)
        with jax.enable_x64(False):
            sc32 = ej.paper_scenario("G1", 3)
            assert sc32.dtype == np.float32
            res = ej.simulate(sc32, mech, T=T, dt=1e-3, method="dopri5", events=events)
        np.testing.assert_array_equal(np.asarray(res.triggers), np.asarray(ref.triggers))
        assert _state_error(res, dict(x=np.asarray(ref.final_state.x), v=np.asarray(ref.final_state.v))) < 1e-5
        assert int(res.unresolved_steps) == 0 and not bool(res.diverged)


# -- the divergence causes ---------------------------------------------------------------------


def unstable_scenarios(a_values):
    """The paper's G1 scenario (seed 0) with Duffing agents f = -a x: a < 0 grows like
    exp(sqrt(-a) t), resolved by any of the methods at dt = 1e-3."""
    base = ej.paper_scenario("G1", 0)
    b = len(a_values)
    return ej.Scenario.from_arrays(
        laplacian=np.broadcast_to(np.asarray(base.laplacian), (b, 6, 6)),
        pinning=np.broadcast_to(np.asarray(base.pinning), (b, 6)),
        x=np.broadcast_to(np.asarray(base.x), (b, 6)), v=np.broadcast_to(np.asarray(base.v), (b, 6)),
        leader_x=np.full(b, float(base.leader_x)), leader_v=np.full(b, float(base.leader_v)),
        dynamics=ej.Duffing(a=np.asarray(a_values, float), b=0.0, c=0.0))


@pytest.mark.parametrize("events", ["grid", "located"])
@pytest.mark.parametrize("method", ["rk4", "dopri5"])
def test_a_resolved_growing_solution_diverges_with_cause_state(method, events):
    # The open loop of x'' = 25 x passes e = 1e6 near t = 2.4 s with every step resolved;
    # the second scenario (a = 1, an oscillator) beside it is untouched.
    res = ej.simulate(unstable_scenarios([-25.0, 1.0]), ej.OpenLoop(), T=3.0, dt=1e-3, method=method,
                      events=events)
    np.testing.assert_array_equal(res.diverged, [True, False])
    np.testing.assert_array_equal(res.diverged_cause, ["state", ""])
    assert 2.0 < float(res.diverged_time[0]) < 2.6
    alone = ej.simulate(unstable_scenarios([1.0]), ej.OpenLoop(), T=3.0, dt=1e-3, method=method, events=events)
    np.testing.assert_array_equal(np.asarray(res.final_state.x)[1], np.asarray(alone.final_state.x)[0])


def paper_batch():
    return jax.tree_util.tree_map(lambda *a: np.stack(a),
                                  *[ej.paper_scenario(g, seed=s) for g in ("G1", "G2") for s in range(2)])


@pytest.mark.parametrize("events", ["grid", "located"])
def test_a_step_too_large_for_the_adaptive_law_is_cause_step(events):
    # At dt = 1e-2 RK4 cannot follow the adaptive law's fast modes (w and c feed each
    # other through q): every run diverges, and the cause says it is the step's.
    # dopri5 on the same grid resolves them: none diverges.
    sc = paper_batch()
    rk4 = ej.simulate(sc, ej.AdaptiveETM(), T=1.0, dt=1e-2, events=events)
    assert np.all(rk4.diverged) and np.all(rk4.diverged_cause == "step")
    assert not np.any(rk4.zeno_suspected)
    dopri = ej.simulate(sc, ej.AdaptiveETM(), T=1.0, dt=1e-2, method="dopri5", events=events)
    assert not np.any(dopri.diverged) and np.all(dopri.diverged_cause == "")
    assert np.all(dopri.unresolved_steps == 0)
    # With one sub-step allowed per grid step, dopri5 is a fixed step too: it diverges,
    # its steps flagged unresolved, the cause the step.
    fixed = ej.simulate(sc, ej.AdaptiveETM(), T=1.0, dt=1e-2, method="dopri5", max_substeps=1, events=events)
    assert np.all(fixed.diverged) and np.all(fixed.diverged_cause == "step")
    assert np.all(fixed.unresolved_steps > 0)


@pytest.mark.parametrize("events", ["grid", "located"])
@pytest.mark.parametrize("method", ["rk4", "dopri5"])
def test_batches_do_not_mix_scenarios(method, events):
    # Two scenarios that diverge (x'' = 25 x, the baseline's gain too weak to hold it)
    # beside two that do not, in one batch: each scenario's result is the one it gives
    # alone, bit for bit.
    a_values = [-25.0, 1.0, -25.0, 0.5]
    mech = ej.ConstantThresholdETM(rho=0.1, gain=0.1)
    batch = ej.simulate(unstable_scenarios(a_values), mech, T=3.0, dt=1e-3, method=method, events=events)
    np.testing.assert_array_equal(batch.diverged, [True, False, True, False])
    np.testing.assert_array_equal(batch.diverged_cause, ["state", "", "state", ""])
    for r, a in enumerate(a_values):
        one = ej.simulate(unstable_scenarios([a]), mech, T=3.0, dt=1e-3, method=method, events=events)
        for got, want in ((batch.triggers, one.triggers), (batch.final_state.x, one.final_state.x),
                          (batch.final_state.v, one.final_state.v), (batch.control_energy, one.control_energy),
                          (batch.diverged_time, one.diverged_time), (batch.unresolved_steps, one.unresolved_steps)):
            np.testing.assert_array_equal(np.asarray(got)[r], np.asarray(want)[0])


def test_every_located_loop_gives_the_same_dopri5_run():
    sc = paper_batch()
    runs = [ej.simulate(sc, ej.AdaptiveETM(), T=0.2, dt=1e-3, method="dopri5", events="located", options=o)
            for o in (ej.ExecutionOptions(), ej.ExecutionOptions(located_one_loop=True),
                      ej.ExecutionOptions(located_queue=0))]
    for other in runs[1:]:
        np.testing.assert_array_equal(np.asarray(other.triggers), np.asarray(runs[0].triggers))
        np.testing.assert_allclose(np.asarray(other.final_state.x), np.asarray(runs[0].final_state.x),
                                   rtol=0, atol=1e-12)


def test_zeno_is_flagged_with_dopri5_and_the_run_finishes():
    # tests/test_located.py's case: agent 1 of G2 (seed 0) accumulates events near
    # t = 0.0177 s in continuous time.
    sc = ej.paper_scenario("G2", 0)
    res = ej.simulate(sc, ej.AdaptiveETM(), T=0.05, dt=1e-3, method="dopri5", events="located",
                      max_events_per_step=8)
    assert bool(res.zeno_suspected) and int(res.event_overflow) > 0 and not bool(res.diverged)
    assert int(np.asarray(res.triggers).sum()) <= 6 + 50 * (8 + 1) * 6


@pytest.mark.parametrize("events", ["grid", "located"])
def test_dopri5_programs_take_no_batch_last_fallback(events):
    strict = ej.ExecutionOptions(strict_batch_last=True, located_batch_last=True)
    sc = paper_batch()
    for mech in (ej.AdaptiveETM(), ej.ConstantThresholdETM(rho=0.1), ej.Continuous()):
        res = jax.eval_shape(lambda: ej.simulate(sc, mech, T=0.05, dt=1e-2, method="dopri5", events=events,
                                                 options=strict, devices=1))
        assert res.triggers.shape == (4, 6)


# -- the stiff case -------------------------------------------------------------------------------


def stiff_scenarios(replicates):
    from etc_jax.sweep.config import parse_config
    from etc_jax.sweep.plan import sample_scenarios

    config = parse_config(dict(name="stiff", seed=77, replicates=16, T=0.5, dt=1e-3, dtype="float64",
                               topology=dict(family="erdos_renyi", agents=50, p=0.3, weights=[1.0, 5.0],
                                             informed=0.1, leader_weight=[1.0, 5.0]),
                               mechanism=[dict(kind="adaptive")]))
    return sample_scenarios(config, config.topologies[0], 50, np.asarray(replicates))[0]


def _replicate(sc, r):
    return jax.tree_util.tree_map(lambda a: np.asarray(a)[r], sc)


def test_stiff_case_rk4_diverges_by_its_step_and_dopri5_does_not():
    # Replicate 0 settles its events; replicate 6 has an agent (6th) whose events
    # accumulate near t = 0.057 s as its d_i passes through zero (the reference makes
    # thousands there).
    # (Located runs only, to keep the test short: the grid's are in docs/integration.md.)
    sc = stiff_scenarios([0, 6])
    T = 0.1
    rk4 = ej.simulate(sc, ej.AdaptiveETM(), T=T, dt=1e-3, events="located")
    assert np.all(rk4.diverged) and np.all(rk4.diverged_time <= 5e-3)
    np.testing.assert_array_equal(rk4.diverged_cause, ["step", "step"])
    assert not np.any(rk4.zeno_suspected)
    # The blow-up crosses the triggers again and again: the raw count keeps it.
    assert np.any(rk4.event_overflow > 0)
    dopri = ej.simulate(sc, ej.AdaptiveETM(), T=T, dt=1e-3, method="dopri5", events="located")
    assert not np.any(dopri.diverged) and np.all(dopri.unresolved_steps == 0)
    np.testing.assert_array_equal(dopri.zeno_suspected, [False, True])
    # Against scipy with every event located, the threshold's vanishing points watched.
    one = _replicate(sc, 0)
    ref = R.simulate(R.adaptive(np.asarray(one.laplacian), np.asarray(one.pinning)), np.asarray(one.x),
                     np.asarray(one.v), float(one.leader_x), float(one.leader_v), T, rtol=1e-10, atol=1e-10,
                     vanishing=True)
    assert ref.complete
    assert np.abs(ref.y["w"]).max() < 1
    # Every broadcast of ours is one of the reference's; the reference's broadcasts that
    # ours lacks are at the agents' vanishing thresholds (d_i through zero), where the
    # trigger's excursion above zero lasts 1e-12 to 1e-6 s: resolved by neither
    # locator's sampling in general (docs/integration.md, "The stiff case").
    counts = np.asarray(dopri.triggers)[0]
    at_vanishing = np.bincount([agent for agent, _, _ in ref.vanishing], minlength=50)
    missing = ref.counts - counts
    assert np.all(missing >= 0) and np.all(missing <= at_vanishing), (ref.counts, counts, at_vanishing)
    assert np.all(missing[at_vanishing == 0] == 0)
    # Each missed broadcast leaves a held value up to ~1e-2 from the one the reference
    # holds, and the states differ by that much at first (measured: 3.0e-3 at T = 0.1,
    # 9.6e-5 at T = 0.5 as the agents converge).
    assert _state_error(_replicate(dopri, 0), ref.y) < 1e-2
    # The accumulating agent of replicate 6 is the reference's.
    six = _replicate(sc, 1)
    ref6 = R.simulate(R.adaptive(np.asarray(six.laplacian), np.asarray(six.pinning)), np.asarray(six.x),
                      np.asarray(six.v), float(six.leader_x), float(six.leader_v), T, rtol=1e-10, atol=1e-10,
                      vanishing=True, max_events=400)
    assert not ref6.complete
    assert int(np.argmax(ref6.counts)) == int(np.argmax(np.asarray(dopri.triggers)[1])) == 5
