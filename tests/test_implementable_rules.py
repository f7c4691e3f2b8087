"""The rules with a guaranteed minimum inter-event time (time_regularised, petc,
dynamic_regularised) and the trade-off declaration of every rule.

Grid steps against a hand computation (tests/reference.py's right-hand sides,
the dwell and the sampling written out again in numpy); located runs against
independent references (scipy DOP853 with the dwell as time events for the
dwell rules; a numpy RK4 grid with the cascade for PETC, whose events are at
grid times); located runs of a few seconds never break the guaranteed minimum
inter-event time."""

from typing import Any

import jax
import numpy as np
import pytest
from scipy.integrate import solve_ivp

import etc_jax as ej
from etc_jax.simulation import events
from etc_jax.problem import graphs, topologies
from etc_jax.mechanisms import BaselineControlled, Tradeoff, _dwell, measurement_error
from etc_jax.sweep import ConfigError, parse_config, run_sweep

import reference as ref
from test_hand_steps import DT, K, L, V, V0, X, X0, scenario
from test_mechanism_library import assert_state, fired_per_step

GAIN = 3.0
VMAP = ej.ExecutionOptions(batch_last=False)
BASE = {"x": X, "v": V, "x0": X0, "v0": V0, "energy": 0.0}


# -- the trade-off declaration ------------------------------------------------------------

EXPECTED_TRADEOFFS = {
    "adaptive": None, "adaptive_local": "floor", "constant_threshold": "rho", "continuous": None,
    "dynamic": "sigma", "dynamic_regularised": "sigma", "exponential": "c0", "open_loop": None,
    "periodic": "period", "petc": "sigma", "time_regularised": "sigma",
}


def test_every_built_in_rule_declares_its_tradeoff_or_none():
    kinds = {k: c for k, c in ej.mechanisms.registry().items() if c.__module__.startswith("etc_jax.")}
    assert set(kinds) == set(EXPECTED_TRADEOFFS)
    for kind, cls in kinds.items():
        tradeoff = cls.tradeoff
        assert (None if tradeoff is None else tradeoff.name) == EXPECTED_TRADEOFFS[kind], kind
        assert "tradeoff" not in cls.__dataclass_fields__


@pytest.mark.parametrize("kind", sorted(k for k, name in EXPECTED_TRADEOFFS.items() if name))
def test_every_declared_range_is_accepted_by_the_rules_own_checks(kind):
    cls = ej.mechanisms.get(kind)
    t = cls.tradeoff
    middle = np.sqrt(t.low * t.high) if t.scale == "log" else (t.low + t.high) / 2
    for value in (t.low, middle, t.high):
        cls(**{t.name: value})
    # The ends of the range on the default grid step (a period is a multiple of dt).
    cls(**{t.name: t.low}).check_step(1e-3)
    cls(**{t.name: t.high}).check_step(1e-3)
    cls(**{t.name: [t.low, t.high]})  # and as a batch


def test_a_plugin_declares_its_tradeoff():
    # (No `kind`: the test's classes stay out of the registry.)
    class Plugin(BaselineControlled):
        tradeoff = Tradeoff("sigma", 0.0, 2.0, "linear")
        sigma: Any = 0.5

        def trigger_function(self, sc, s, since):
            return measurement_error(s) - self.sigma

    assert Plugin.tradeoff == ("sigma", 0.0, 2.0, "linear")
    assert "tradeoff" not in Plugin.__dataclass_fields__
    with pytest.raises(ValueError, match="Plugin has no option 'tradeoff'"):
        Plugin(tradeoff=None)
    # Inherited, and checked again for the subclass.
    class Child(Plugin):
        pass
    assert Child.tradeoff.name == "sigma" and Child(sigma=1.0).sigma == 1.0


BAD_TRADEOFFS = [
    (("sigma", 0.1, 1.0), r"Rule.tradeoff must be None or a Tradeoff\(name, low, high, scale\)"),
    (Tradeoff("rho", 0.1, 1.0), r"Rule.tradeoff names 'rho', which is not a numeric parameter of Rule "
                                r"\(its numeric parameters: gain, margin, sigma, xi\)"),
    (Tradeoff("form", 0.1, 1.0), r"names 'form', which is not a numeric parameter"),
    (Tradeoff("xi", 0.1, 1.0), r"Rule.tradeoff names 'xi', a per-agent parameter"),
    (Tradeoff("sigma", 1.0, 0.1), r"Rule.tradeoff: low must be below high, got 1.0 and 0.1"),
    (Tradeoff("sigma", 0.1, 0.1), r"low must be below high"),
    (Tradeoff("sigma", 0.0, 1.0), r"Rule.tradeoff: a log scale needs low > 0, got 0.0"),
    (Tradeoff("sigma", 0.1, np.inf), r"Rule.tradeoff.high must be a finite number, got inf"),
    (Tradeoff("sigma", "0.1", 1.0), r"Rule.tradeoff.low must be a finite number, got '0.1'"),
    (Tradeoff("sigma", True, 1.0), r"Rule.tradeoff.low must be a finite number, got True"),
    (Tradeoff("sigma", 0.1, 1.0, "cubic"), r"Rule.tradeoff.scale = 'cubic' is not an option; choose one of "
                                           r"'log', 'linear'"),
]


def define_rule(tradeoff):
    """A rule with a scalar, a per-agent and a static parameter, declaring `tradeoff`."""
    def trigger_function(self, sc, s, since):  # pragma: no cover - never run
        return measurement_error(s) - self.sigma

    namespace = {"__annotations__": {"sigma": Any, "xi": Any, "form": str}, "sigma": 0.5, "xi": None,
                 "form": ej.mechanisms.static_field("relative"), "param_ndim": {"xi": 1},
                 "tradeoff": tradeoff, "trigger_function": trigger_function}
    return type("Rule", (BaselineControlled,), namespace)


@pytest.mark.parametrize("tradeoff,message", BAD_TRADEOFFS)
def test_a_bad_tradeoff_is_a_one_line_error_at_class_definition(tradeoff, message):
    with pytest.raises(TypeError, match=message) as err:
        define_rule(tradeoff)
    assert "\n" not in str(err.value)


def test_a_good_declaration_in_the_same_class_is_accepted():
    assert define_rule(Tradeoff("sigma", 0.1, 1.0)).tradeoff.name == "sigma"
    assert define_rule(None).tradeoff is None


def test_min_inter_event_bounds():
    assert ej.TimeRegularisedETM(tau=3e-3).min_inter_event_bound() == 3e-3
    assert ej.DynamicRegularisedETM(tau=4e-3).min_inter_event_bound() == 4e-3
    assert ej.PETC(period=0.02).min_inter_event_bound() == 0.02
    assert ej.Periodic(period=0.03).min_inter_event_bound() == 0.03
    for cls in (ej.ConstantThresholdETM, ej.ExponentialETM, ej.DynamicETM, ej.AdaptiveETM,
                ej.AdaptiveLocalETM, ej.Continuous, ej.OpenLoop):
        assert cls().min_inter_event_bound() is None
    # The located polish cannot carry a root from outside the dwell's window back past tau.
    assert _dwell.POLISH_WINDOW >= events.POLISH_LIMIT


# -- grid steps by hand (the 3-agent path of tests/test_hand_steps.py) -----------------------


def static_trigger(sigma, y, held):
    """e_i^2 - sigma (zx_i^2 + zv_i^2), from reference.py's slack."""
    return -ref.dynamic_slack(L, K, sigma, y, held)


def run_by_hand(rhs, fires, y, steps):
    """Grid steps by hand: at step k every agent with fires(k, since, y, held)
    broadcasts (all at k = 0), since = (k - last broadcast step) dt; then one RK4
    step with the held values. Returns the final state and who fired at each step."""
    held = {"x": y["x"], "v": y["v"]}
    last = np.zeros(3, int)
    log = []
    for k in range(steps):
        fire = np.ones(3, bool) if k == 0 else fires(k, (k - last) * DT, y, held)
        held = {n: np.where(fire, y[n], held[n]) for n in held}
        last = np.where(fire, k, last)
        log.append(fire)
        y = ref.rk4(lambda z: rhs(z, held), y, DT)
    return y, np.array(log)


STEPS = 7
SIGMAS = np.array([1e-4, 1e-3])


def test_time_regularised_steps_by_hand():
    tau = 2.5 * DT  # the dwell is over at the third step after a broadcast
    res = ej.simulate(scenario(), ej.TimeRegularisedETM(sigma=SIGMAS, tau=tau, gain=GAIN), T=STEPS * DT, dt=DT,
                      record_every=1)
    baseline = lambda z, h: ref.baseline_rhs(L, K, GAIN, z, h)  # noqa: E731
    for b, sigma in enumerate(SIGMAS):
        seen = []

        def fires(k, since, y, held):
            static = static_trigger(sigma, y, held) >= 0
            seen.append((since, static))
            return static & (since >= tau)

        expected, log = run_by_hand(baseline, fires, dict(BASE), STEPS)
        assert_state(res, expected, index=b)
        np.testing.assert_array_equal(fired_per_step(res)[b], log, err_msg=f"sigma = {sigma}")
        since, static = (np.array(a) for a in zip(*seen))
        # The case tests the dwell both ways: the static rule holds inside the dwell
        # (no broadcast), and at the first check after it (a broadcast).
        assert np.any(static & (since < tau))
        first_check = np.isclose(since, 3 * DT)
        assert np.any(static & first_check)
        for i in range(3):
            gaps = np.diff(np.flatnonzero(log[:, i]))
            assert np.all(gaps >= 3), (sigma, i, gaps)
    # sigma = 1e-3: the rule is still relative, an agent past the dwell waits for it.
    assert np.any(np.diff(np.flatnonzero(fired_per_step(res)[1][:, 0])) > 3)


def test_petc_steps_by_hand():
    period = 3 * DT
    res = ej.simulate(scenario(), ej.PETC(sigma=SIGMAS, period=period, gain=GAIN), T=STEPS * DT, dt=DT,
                      record_every=1)
    baseline = lambda z, h: ref.baseline_rhs(L, K, GAIN, z, h)  # noqa: E731
    between = []
    for b, sigma in enumerate(SIGMAS):
        def fires(k, since, y, held):
            static = static_trigger(sigma, y, held) >= 0
            if k % 3:
                between.append(static)
            return static & (k % 3 == 0)

        expected, log = run_by_hand(baseline, fires, dict(BASE), STEPS)
        assert_state(res, expected, index=b)
        np.testing.assert_array_equal(fired_per_step(res)[b], log, err_msg=f"sigma = {sigma}")
        # Only at t = 0, 3 dt, 6 dt.
        assert set(np.flatnonzero(log.any(axis=1))) <= {0, 3, 6}
    # The relative rule holds between sampling times (and nobody broadcasts then), and
    # at a sampling time some agents broadcast and some do not.
    assert np.any(between)
    checks = fired_per_step(res)[:, [3, 6]]
    assert checks.any() and not checks.all()


def test_petc_with_sigma_zero_is_periodic():
    sc = scenario()
    petc = ej.simulate(sc, ej.PETC(sigma=0.0, period=2 * DT, gain=GAIN), T=9 * DT, dt=DT)
    periodic = ej.simulate(sc, ej.Periodic(period=2 * DT, gain=GAIN), T=9 * DT, dt=DT)
    np.testing.assert_array_equal(petc.triggers, periodic.triggers)
    np.testing.assert_array_equal(petc.final_state.x, periodic.final_state.x)
    np.testing.assert_array_equal(petc.final_state.v, periodic.final_state.v)


def test_dynamic_regularised_steps_by_hand():
    tau, theta, rate, eta0 = 2.5 * DT, 2.0, 1.0, 1e-3
    mech = ej.DynamicRegularisedETM(sigma=SIGMAS, theta=theta, rate=rate, eta0=eta0, tau=tau, gain=GAIN)
    res = ej.simulate(scenario(), mech, T=STEPS * DT, dt=DT, record_every=1)
    held_back = []
    for b, sigma in enumerate(SIGMAS):
        p = {"sigma": sigma, "theta": theta, "rate": rate}

        def fires(k, since, y, held):
            girard = y["eta"] + theta * ref.dynamic_slack(L, K, sigma, y, held) <= 0
            held_back.append(girard & (since < tau))
            return girard & (since >= tau)

        expected, log = run_by_hand(lambda z, h: ref.dynamic_rhs(L, K, GAIN, p, z, h), fires,
                                    dict(BASE, eta=np.full(3, eta0)), STEPS)
        assert_state(res, expected, ["eta"], index=b)
        np.testing.assert_array_equal(fired_per_step(res)[b], log, err_msg=f"sigma = {sigma}")
        for i in range(3):
            assert np.all(np.diff(np.flatnonzero(log[:, i])) >= 3)
    assert np.any(held_back), "the dwell should hold an agent back in this case"


# -- located events ------------------------------------------------------------------------


def located_batch():
    """Paper graph G1 (seed 0) and a 6-agent Erdos-Renyi graph, as one batch."""
    g1 = ej.paper_scenario("G1", seed=0)
    topo = topologies.random_topology(jax.random.key(4), "erdos_renyi", 6, p=0.5)
    x, v, x0, v0 = graphs.draw_initial_state(jax.random.key(104), 6)
    er = ej.Scenario.from_arrays(laplacian=np.asarray(topo.laplacian), pinning=np.asarray(topo.pinning),
                                 x=np.asarray(x), v=np.asarray(v), leader_x=float(x0), leader_v=float(v0))
    pair = [g1, er]
    return pair, jax.tree_util.tree_map(lambda *a: np.stack(a), *pair)


def dwell_reference(sc, gain, sigma, tau, T, dynamic=None, tol=1e-12):
    """The dwell rules in continuous time by scipy: agent i fires at the first t
    >= (its last broadcast) + tau where E_i >= 0 (E_i = e_i^2 - sigma z_i^2, or
    -(eta_i + theta slack_i) with `dynamic` = (theta, rate, eta0)). Between events,
    DOP853 with the held values constant, E_i a terminal event for the agents past
    their dwell and the end of the next dwell a stop; at every event, the cascade
    over the agents past their dwell. Returns (counts, smallest gap, y at T)."""
    L_, k_ = np.asarray(sc.laplacian), np.asarray(sc.pinning)
    n = len(k_)
    names = ("x", "v", "x0", "v0") + (("eta",) if dynamic else ())

    def unpack(z):
        y = {"x": z[:n], "v": z[n:2 * n], "x0": z[2 * n], "v0": z[2 * n + 1]}
        if dynamic:
            y["eta"] = z[2 * n + 2:]
        return y

    def rhs(y, held):
        if dynamic:
            theta, rate, _ = dynamic
            r = ref.dynamic_rhs(L_, k_, gain, {"sigma": sigma, "rate": rate}, y, held)
        else:
            r = ref.baseline_rhs(L_, k_, gain, y, held)
        return np.concatenate([np.atleast_1d(r[m]) for m in names])

    def trigger(y, held):
        slack = ref.dynamic_slack(L_, k_, sigma, y, held)
        return -(y["eta"] + dynamic[0] * slack) if dynamic else -slack

    z = np.concatenate([np.asarray(sc.x), np.asarray(sc.v), [float(sc.leader_x), float(sc.leader_v)]]
                       + ([np.full(n, dynamic[2])] if dynamic else []))
    held = {"x": z[:n].copy(), "v": z[n:2 * n].copy()}
    last = np.zeros(n)
    counts, gap, t = np.ones(n, int), np.inf, 0.0
    for _ in range(100_000):  # a bound against a hang: a test fails, it does not stall
        if t >= T:
            break
        ready = t - last >= tau * (1 - 1e-12)  # past the dwell (a dwell ending at t, to rounding)
        stop = min([T] + [s + tau for s in last[~ready]])

        def event(i, held=held):
            def e(s, zz):
                return trigger(unpack(zz), held)[i]
            e.terminal, e.direction = True, 1
            return e

        watched = np.flatnonzero(ready)
        sol = solve_ivp(lambda s, zz: rhs(unpack(zz), held), (t, stop), z, method="DOP853", rtol=tol, atol=tol,
                        events=[event(i) for i in watched])
        fired = np.zeros(n, bool)
        if sol.status == 1:
            hits = [j for j in range(len(watched)) if len(sol.t_events[j])]
            first = min(hits, key=lambda j: sol.t_events[j][0])
            t, z = sol.t_events[first][0], sol.y_events[first][0]
            crossing = watched[[j for j in hits if sol.t_events[j][0] == t]]
            y = unpack(z)
            gap = min(gap, np.min(t - last[crossing]))
            held = {m: np.where(np.isin(np.arange(n), crossing), y[m], held[m]) for m in held}
            last[crossing] = t
            counts[crossing] += 1
            fired[crossing] = True
        else:
            t, z = stop, sol.y[:, -1]
        while True:  # the cascade among the agents past their dwell
            y = unpack(z)
            new = (trigger(y, held) >= 0) & (t - last >= tau * (1 - 1e-12)) & ~fired
            if not new.any():
                break
            gap = min(gap, np.min(t - last[new]))
            held = {m: np.where(new, y[m], held[m]) for m in held}
            last = np.where(new, t, last)
            counts += new
            fired |= new
    else:
        raise AssertionError("the reference did not reach T")
    return counts, gap, unpack(z)


def petc_reference(sc, gain, sigma, period, dt, steps, located=True):
    """PETC on a numpy RK4 grid of step dt (period a multiple of dt): at sampling
    times the agents with e_i^2 >= sigma z_i^2 fire; `located`: then the cascade
    until no new agent's rule holds, and the sampling time t = T counts too (a
    located event at the end of the last step). Returns (counts, y at T)."""
    L_, k_ = np.asarray(sc.laplacian), np.asarray(sc.pinning)
    n, every = len(k_), round(period / dt)
    y = {"x": np.asarray(sc.x, float), "v": np.asarray(sc.v, float), "x0": float(sc.leader_x),
         "v0": float(sc.leader_v), "energy": 0.0}
    held = {"x": y["x"].copy(), "v": y["v"].copy()}
    counts = np.ones(n, int)
    for k in range(steps + located):
        if k and k % every == 0:
            fired = np.zeros(n, bool)
            while True:
                new = (-ref.dynamic_slack(L_, k_, sigma, y, held) >= 0) & ~fired
                if not new.any():
                    break
                held = {m: np.where(new, y[m], held[m]) for m in held}
                counts += new
                fired |= new
                if not located:
                    break
        if k < steps:
            y = ref.rk4(lambda z: ref.baseline_rhs(L_, k_, gain, z, held), y, dt)
    return counts, y


def spectral_gains(pair):
    return [ref.spectral_gain(np.asarray(s.laplacian), np.asarray(s.pinning)) for s in pair]


DWELL_RULES = {
    "time_regularised": (lambda gain: ej.TimeRegularisedETM(sigma=0.01, tau=2.3e-3, gain=gain), None),
    "dynamic_regularised": (lambda gain: ej.DynamicRegularisedETM(sigma=1e-3, theta=10.0, rate=0.3, eta0=0.01,
                                                                   tau=4.3e-3, gain=gain), (10.0, 0.3, 0.01)),
}


@pytest.mark.parametrize("name", sorted(DWELL_RULES))
def test_located_dwell_rules_against_scipy_and_never_inside_the_dwell(name):
    pair, batch = located_batch()
    gains = spectral_gains(pair)
    make, dynamic = DWELL_RULES[name]
    mech = make(np.array(gains))
    tau = mech.tau
    # A few seconds: the dwell bounds every gap (to the locator's rounding), and binds.
    res = ej.simulate(batch, mech, T=2.0, dt=1e-3, events="located", options=VMAP)
    gaps = np.asarray(res.min_inter_event)
    assert np.all(gaps >= tau * (1 - 1e-12)), gaps - tau
    assert np.any(np.abs(gaps - tau) < 1e-12 * tau), "the dwell should bind in these runs"
    assert not np.any(res.zeno_suspected) and not np.any(res.diverged)
    # The event sequence against the continuous-time reference, over a horizon where it
    # is well conditioned (the reference agrees with itself at a looser tolerance).
    T = 0.3
    short = ej.simulate(batch, mech, T=T, dt=1e-3, events="located", options=VMAP)
    for b, sc in enumerate(pair):
        counts, gap, y = dwell_reference(sc, gains[b], mech.sigma, tau, T, dynamic)
        loose, _, _ = dwell_reference(sc, gains[b], mech.sigma, tau, T, dynamic, tol=1e-10)
        np.testing.assert_array_equal(counts, loose, err_msg="the reference's conditioning")
        np.testing.assert_array_equal(np.asarray(short.triggers[b]), counts, err_msg=f"scenario {b}")
        assert counts.sum() > 6 * 5, "the case should have events after t = 0"
        np.testing.assert_allclose(float(short.min_inter_event[b]), gap, rtol=1e-6)
        np.testing.assert_allclose(np.asarray(short.final_state.x[b]), y["x"], rtol=0, atol=1e-7)
        np.testing.assert_allclose(np.asarray(short.final_state.v[b]), y["v"], rtol=0, atol=1e-7)


def test_located_petc_fires_only_at_sampling_times():
    pair, batch = located_batch()
    gains = spectral_gains(pair)
    period, dt, T = 5e-3, 1e-3, 2.0
    mech = ej.PETC(sigma=0.01, period=period, gain=np.array(gains))
    res = ej.simulate(batch, mech, T=T, dt=dt, events="located", options=VMAP, record_every=1)
    grid = ej.simulate(batch, mech, T=T, dt=dt, record_every=1)
    steps = round(T / dt)
    for b, sc in enumerate(pair):
        for run, located in ((res, True), (grid, False)):
            counts, y = petc_reference(sc, gains[b], 0.01, period, dt, steps, located)
            np.testing.assert_array_equal(np.asarray(run.triggers[b]), counts, err_msg=f"scenario {b}")
            np.testing.assert_allclose(np.asarray(run.final_state.x[b]), y["x"], rtol=0, atol=1e-10)
            # broadcasts[j] counts those in [t_{j-1}, t_j): a located event at a
            # sampling time m h falls in the interval that ends there (its instant is
            # the end of that step, early by rounding), on the grid in the one that
            # starts there; [0, dt) holds the broadcasts at t = 0.
            fired = np.asarray(run.trajectory.broadcasts[b]).sum(axis=1)
            assert fired[1] == sc.n_agents
            j = np.flatnonzero(fired[2:]) + 2
            edge = j * dt if located else (j - 1) * dt
            assert np.allclose(np.round(edge / period) * period, edge, rtol=0, atol=1e-12), edge
        located_counts = np.asarray(res.triggers[b])
        assert np.all(located_counts >= 2), "agents should broadcast after t = 0"
        assert np.all(located_counts <= T / period + 1)
    gaps = np.asarray(res.min_inter_event)
    assert np.all(gaps >= period * (1 - 1e-12))
    np.testing.assert_allclose(gaps / period, np.round(gaps / period), rtol=0, atol=1e-9)
    assert not np.any(res.zeno_suspected)


def test_located_petc_broadcasts_once_per_sampling_time_in_float32():
    # In float32 the guard of the sampling time (a few rounding errors of t) is
    # 4.8e-6 s at t = 10 s: the instant comes that early, and an agent near consensus
    # must not fire again at the sampling time itself, at the next step's start.
    with jax.enable_x64(False):
        sc = ej.paper_scenario("G1", seed=0)
        res = ej.simulate(sc, ej.PETC(period=0.01), T=10.0, dt=1e-3, events="located", options=VMAP)
    assert bool(res.settled) and not bool(res.zeno_suspected)
    assert 0.01 * (1 - 1e-4) <= float(res.min_inter_event) <= 0.01


# -- parameter checks ------------------------------------------------------------------------


@pytest.mark.parametrize("make,message", [
    (lambda: ej.TimeRegularisedETM(tau=0.0), r"TimeRegularisedETM.tau must be positive, got 0.0"),
    (lambda: ej.TimeRegularisedETM(tau=np.nan), r"TimeRegularisedETM.tau has non-finite values"),
    (lambda: ej.TimeRegularisedETM(sigma=-0.1), r"TimeRegularisedETM.sigma must be nonnegative"),
    (lambda: ej.TimeRegularisedETM(margin=0.0), r"TimeRegularisedETM.margin must be positive"),
    (lambda: ej.PETC(period=-0.01), r"PETC.period must be positive"),
    (lambda: ej.PETC(sigma=[0.1, -0.1]), r"PETC.sigma must be nonnegative"),
    (lambda: ej.PETC(rho=0.1), r"PETC has no option 'rho'"),
    (lambda: ej.DynamicRegularisedETM(tau=-1e-3), r"DynamicRegularisedETM.tau must be positive"),
    (lambda: ej.DynamicRegularisedETM(theta=0.0), r"DynamicRegularisedETM.theta must be positive"),
    (lambda: ej.DynamicRegularisedETM(eta0=0.0), r"DynamicRegularisedETM.eta0 must be positive"),
    (lambda: ej.simulate(scenario(), ej.PETC(period=0.015), T=0.1, dt=0.01),
     r"PETC.period must be a multiple of the step dt = 0.01, got 0.015"),
])
def test_bad_parameters_are_one_line_errors(make, message):
    with pytest.raises(ValueError, match=message) as err:
        make()
    assert "\n" not in str(err.value)


# -- sweeps ----------------------------------------------------------------------------------


def test_the_new_rules_run_in_a_sweep_config_by_kind(tmp_path, no_sweep_figures):
    raw = {"name": "implementable", "seed": 2, "replicates": 2, "T": 0.1, "dt": 0.01,
           "topology": {"family": "paper:G1"},
           "mechanism": [{"kind": "time_regularised", "grid": {"tau": [0.01, 0.03]}},
                         {"kind": "petc", "period": 0.02, "sigma": 0.01},
                         {"kind": "dynamic_regularised", "tau": 0.02}]}
    result = run_sweep(parse_config(raw, source="implementable.toml"), tmp_path, progress=False)
    runs = result.runs
    assert sorted(set(runs["mechanism"])) == ["dynamic_regularised", "petc", "time_regularised"]
    assert len(runs) == (2 + 1 + 1) * 2 and not runs["diverged"].any()
    # The sweep's default dtype is float32.
    bound = np.where(runs["mechanism"] == "time_regularised", runs["tau"], 0.02)
    assert np.all(runs["min_inter_event"] >= bound * (1 - 1e-6))
    # tau = 3 dt over 10 steps: at most 4 broadcasts per agent (t = 0, 3, 6, 9 dt).
    slow = runs[(runs["mechanism"] == "time_regularised") & (runs["tau"] == 0.03)]
    assert np.all(slow["triggers_max_agent"] <= 4)
    bad = dict(raw, mechanism=[{"kind": "petc", "period": 0.015}])
    with pytest.raises(ConfigError, match=r"mechanism\[0\]\.period.*PETC.period must be a multiple of the step"):
        parse_config(bad, source="implementable.toml")
