"""The mechanisms beyond the paper (periodic, exponential, dynamic, adaptive_local)
and the absolute floor of the relative rules: hand-computed first steps against
tests/reference.py, and trigger semantics on constructed cases."""

import math

import jax
import numpy as np
import pytest

import etc_jax as ej
from etc_jax.core._pytree import pytree_dataclass
from etc_jax.mechanisms import _baseline
from etc_jax.mechanisms.adaptive import position_error

import reference as ref
from test_hand_steps import DT, K, L, V, V0, X, X0, scenario

STEPS = 4


def run_reference(rhs, fires, y, held_of, steps=STEPS, integrator=ref.rk4):
    """`steps` grid steps by hand: trigger (fires(k, t, y, held)), hold, integrate.
    Returns the final state and who fired at each step, (steps, N)."""
    held = held_of(y)
    log = []
    for k in range(steps):
        fire = np.ones(3, bool) if k == 0 else fires(k, k * DT, y, held)
        new = held_of(y)
        held = {n: np.where(fire, new[n], held[n]) for n in held}
        log.append(fire)
        y = integrator(lambda z: rhs(z, held), y, DT)
    return y, np.array(log)


def fired_per_step(res):
    """Who broadcast at each grid step, from a trajectory recorded every step."""
    return np.asarray(res.trajectory.broadcasts)[..., 1:, :] > 0


def assert_state(res, expected, names=(), index=()):
    fs = res.final_state
    got = {"x": fs.x, "v": fs.v, "x0": fs.leader_x, "v0": fs.leader_v, "energy": res.control_energy}
    got.update({n: getattr(fs.mechanism, n) for n in names})
    for name in ("x", "v", "x0", "v0", "energy", *names):
        np.testing.assert_allclose(np.asarray(got[name])[index], expected[name], rtol=1e-12, atol=1e-14,
                                   err_msg=name)


BASE = {"x": X, "v": V, "x0": X0, "v0": V0, "energy": 0.0}
GAIN = 3.0


def position_velocity(y):
    return {"x": y["x"], "v": y["v"]}


def position(y):
    return {"x": y["x"]}


# -- hand-computed first steps on the 3-agent path (tests/test_hand_steps.py) -----------


def test_periodic_first_steps():
    expected, log = run_reference(
        lambda z, h: ref.baseline_rhs(L, K, GAIN, z, h),
        lambda k, t, z, h: np.full(3, k % 2 == 0),
        dict(BASE), position_velocity, steps=5,
    )
    res = ej.simulate(scenario(), ej.Periodic(period=2 * DT, gain=GAIN), T=5 * DT, dt=DT, record_every=1)
    assert_state(res, expected)
    np.testing.assert_array_equal(fired_per_step(res), log)
    np.testing.assert_array_equal(np.asarray(res.triggers), [3, 3, 3])


def test_exponential_first_steps():
    c0, c1, rate = 0.03, 0.02, 1.0
    expected, log = run_reference(
        lambda z, h: ref.baseline_rhs(L, K, GAIN, z, h),
        lambda k, t, z, h: ref.exponential_fires(c0, c1, rate, t, z, h),
        dict(BASE), position_velocity,
    )
    # The case tests the threshold both ways: some agents fire after t = 0, some wait.
    assert 0 < log[1:].sum() < log[1:].size
    res = ej.simulate(scenario(), ej.ExponentialETM(c0=c0, c1=c1, rate=rate, gain=GAIN),
                      T=STEPS * DT, dt=DT, record_every=1)
    assert_state(res, expected)
    np.testing.assert_array_equal(fired_per_step(res), log)


def test_dynamic_first_steps():
    p = {"sigma": 1e-4, "theta": 2.0, "rate": 1.0}
    eta0 = 1e-3
    expected, log = run_reference(
        lambda z, h: ref.dynamic_rhs(L, K, GAIN, p, z, h),
        lambda k, t, z, h: ref.dynamic_fires(L, K, p, z, h),
        dict(BASE, eta=np.full(3, eta0)), position_velocity,
    )
    assert 0 < log[1:].sum() < log[1:].size
    res = ej.simulate(scenario(), ej.DynamicETM(**p, eta0=eta0, gain=GAIN), T=STEPS * DT, dt=DT,
                      record_every=1)
    assert_state(res, expected, ["eta"])
    np.testing.assert_array_equal(fired_per_step(res), log)
    np.testing.assert_allclose(np.asarray(res.extra["eta"]), expected["eta"], rtol=1e-12)


# (floor, mu): the threshold floor off and on, and the absolute floor; each changes
# who fires on this case (asserted below), so each is tested.
ADAPTIVE_LOCAL_CASES = [(0.0, 0.0), (3e-6, 0.0), (0.0, 1e-5)]
NU = 2.0


def test_adaptive_local_first_steps():
    p = {"alpha": 1.0, "beta": 30.0, "gamma": 35.0, "xi": np.full(3, 1e-4), "kappa": 2.0}
    d0 = 1e-6
    y = dict(BASE, w=np.zeros(3), c=np.ones(3), d=np.full(3, d0))
    floors, mus = (np.array(a) for a in zip(*ADAPTIVE_LOCAL_CASES))
    mech = ej.AdaptiveLocalETM(kappa=2.0, floor=floors, xi=p["xi"], d0=d0,
                               absolute_floor_mu=mus, absolute_floor_nu=NU)
    res = ej.simulate(scenario(), mech, T=STEPS * DT, dt=DT, record_every=1)
    logs = []
    for i, (lower, mu) in enumerate(ADAPTIVE_LOCAL_CASES):
        expected, log = run_reference(
            lambda z, h: ref.adaptive_local_rhs(L, K, p, z, h),
            lambda k, t, z, h: ref.adaptive_local_fires(L, K, lower, z, h, ref.absolute_floor(mu, NU, t)),
            dict(y), position,
        )
        assert_state(res, expected, ["w", "c", "d"], index=i)
        np.testing.assert_array_equal(fired_per_step(res)[i], log, err_msg=f"case {i}")
        logs.append(log)
    assert not np.array_equal(logs[0], logs[1]) and not np.array_equal(logs[0], logs[2])


def test_absolute_floor_first_steps_of_the_seeds_rules():
    mus = np.array([0.0, 1e-3])
    ct = ej.ConstantThresholdETM(rho=0.003, gain=GAIN, absolute_floor_mu=mus, absolute_floor_nu=NU)
    res = ej.simulate(scenario(), ct, T=STEPS * DT, dt=DT, record_every=1)
    logs = []
    for i, mu in enumerate(mus):
        expected, log = run_reference(
            lambda z, h: ref.baseline_rhs(L, K, GAIN, z, h),
            lambda k, t, z, h: ref.constant_threshold_fires(L, K, 0.003, z, h,
                                                            floor=ref.absolute_floor(mu, NU, t)),
            dict(BASE), position_velocity,
        )
        assert_state(res, expected, index=i)
        np.testing.assert_array_equal(fired_per_step(res)[i], log)
        logs.append(log)
    assert not np.array_equal(*logs)

    p = {"alpha": 1.0, "beta": 30.0, "gamma": 35.0, "delta": 13.67, "xi": np.full(3, 1e-4)}
    mus = np.array([0.0, 1e-5])
    seed_rule = ej.AdaptiveETM(xi=p["xi"], d0=1e-6, absolute_floor_mu=mus, absolute_floor_nu=NU)
    res = ej.simulate(scenario(), seed_rule, T=STEPS * DT, dt=DT, record_every=1)
    logs = []
    for i, mu in enumerate(mus):
        expected, log = run_reference(
            lambda z, h: ref.adaptive_rhs(L, K, p, z, h),
            lambda k, t, z, h: ref.adaptive_fires(L, K, z, h, floor=ref.absolute_floor(mu, NU, t)),
            dict(BASE, w=np.zeros(3), c=np.ones(3), d=np.full(3, 1e-6)), position,
        )
        assert_state(res, expected, ["w", "c", "d"], index=i)
        np.testing.assert_array_equal(fired_per_step(res)[i], log)
        logs.append(log)
    assert not np.array_equal(*logs)


# -- periodic ------------------------------------------------------------------------------


@pytest.mark.parametrize("x64", [True, False])
def test_periodic_fires_at_multiples_of_the_period_below_T(x64):
    T, dt = 1.0, 1e-3
    periods = np.array([0.1, 0.3, 0.07])  # T / period = 10, 3.33.., 14.28..
    with jax.enable_x64(x64):
        sc = ej.paper_scenario("G1", seed=0)
        # A small gain: a diverged run would stop broadcasting.
        res = ej.simulate(sc, ej.Periodic(period=periods, gain=0.5), T=T, dt=dt, record_every=1)
        fired = fired_per_step(res)
        time = np.asarray(res.trajectory.time, np.float64)
    for b, period in enumerate(periods):
        count = math.ceil(T / period)
        np.testing.assert_array_equal(np.asarray(res.triggers[b]), np.full(6, count))
        # fired[j] (broadcasts[j + 1]) is who broadcast at the grid time time[j].
        steps = np.flatnonzero(fired[b].any(axis=1))
        assert np.all(fired[b][steps]), "all agents fire together"
        np.testing.assert_allclose(time[b][steps], period * np.arange(count), atol=1e-6)


@pytest.mark.parametrize("period", [0.0015, 0.0005, [0.01, 0.0125]])
def test_periodic_rejects_a_period_that_is_not_a_multiple_of_dt(period):
    message = r"Periodic.period must be a multiple of the step dt = 0.001"
    with pytest.raises(ValueError, match=message):
        ej.simulate(scenario(), ej.Periodic(period=period), T=300.0, dt=1e-3)


def test_periodic_long_period_fires_exactly_at_the_period_in_float32():
    # The trigger reads the step from the snapshot: it fires within half a step of
    # the period, however many steps a period has (here 200000 steps of 1e-3).
    dt, steps = 1e-3, 200_000
    mech = ej.Periodic(period=steps * dt)
    sc = scenario()
    snap = ej.mechanisms.Snapshot(0.0, sc.x, sc.v, sc.leader_x, sc.leader_v, None, (), dt)
    for k, fires in [(steps - 1, False), (steps, True)]:
        # `since` as the float32 simulator computes it: t_k - t_last.
        since = np.float32(np.float32(k) * np.float32(dt)) - np.float32(0.0)
        assert (float(mech.trigger_function(sc, snap, since)) >= 0) == fires
    ej.simulate(sc, mech, T=2 * dt, dt=dt)  # accepted: no limit on the number of steps


# -- exponential -----------------------------------------------------------------------------


def test_exponential_inter_event_time_is_at_least_threshold_over_speed():
    # Between two broadcasts of agent i its measurement error starts at 0 and grows at
    # most as fast as the agent moves: |d/dt (xhat_i - x_i, vhat_i - v_i)| = |(v_i, v_i')|.
    # It must reach c0 + c1 exp(-rate t) >= c0 + c1 exp(-rate T) before the next event,
    # so agent i's inter-event times are at least that over max_t |(v_i, v_i')|.
    # A moderate gain keeps |v'| small enough that the bound spans several steps.
    c0, c1, rate, T, dt = 0.1, 0.05, 1.0, 3.0, 1e-3
    sc = ej.paper_scenario("G1", seed=0)
    res = ej.simulate(sc, ej.ExponentialETM(c0=c0, c1=c1, rate=rate, gain=4.0), T=T, dt=dt,
                      record_every=1)
    v = np.asarray(res.trajectory.v)
    accel = np.diff(v, axis=0) / dt  # the mean of v' over each step
    speed = np.sqrt(np.maximum(v[:-1] ** 2, v[1:] ** 2) + accel**2)
    # 10% on top of the step means, for the variation of v and v' inside a step.
    max_speed = 1.1 * speed.max(axis=0)
    bound = (c0 + c1 * np.exp(-rate * T)) / max_speed
    assert np.all(bound > 2 * dt), "the bound should say something on this grid"
    fired = fired_per_step(res)
    for i in range(sc.n_agents):
        gaps = np.diff(np.flatnonzero(fired[:, i])) * dt
        assert gaps.size > 5, "the agent should fire repeatedly"
        assert gaps.min() >= bound[i], f"agent {i + 1}: {gaps.min()} < {bound[i]}"


# -- dynamic ---------------------------------------------------------------------------------


def test_dynamic_keeps_eta_nonnegative_along_a_trajectory():
    # Between broadcasts eta_i + theta slack_i > 0, so eta_i' = -rate eta_i + slack_i
    # > -(rate + 1/theta) eta_i: eta_i(t) >= eta0 exp(-(rate + 1/theta) t) > 0.
    mech = ej.DynamicETM()
    res = ej.simulate(ej.paper_scenario("G1", seed=0), mech, T=5.0, dt=1e-3, record_every=1)
    eta = np.asarray(res.trajectory.mechanism.eta)
    t = np.asarray(res.trajectory.time)[:, None]
    lower = mech.eta0 * np.exp(-(mech.rate + 1 / mech.theta) * t)
    assert np.all(eta >= 0)
    assert np.all(eta >= lower * (1 - 1e-9))
    # The trigger is what holds eta up: agents fire repeatedly and eta comes down to
    # within 1% of the bound.
    assert np.all(np.asarray(res.triggers) > 20)
    assert np.min(eta[1:] / lower[1:]) < 1.01


# -- adaptive_local ----------------------------------------------------------------------------


def test_adaptive_local_gain_is_nondecreasing():
    res = ej.simulate(ej.paper_scenario("G1", seed=0), ej.AdaptiveLocalETM(), T=1.0, dt=1e-3,
                      record_every=1)
    c = np.asarray(res.trajectory.mechanism.c)
    assert np.all(np.diff(c, axis=0) >= 0)
    assert np.all(c[-1] > c[0]), "the gains should have moved"


def test_adaptive_local_gain_law_needs_no_leader_position():
    # Path 1 - 2 - 3 with only agent 1 informed; two scenarios that differ only in the
    # leader's position. After one step the uninformed agents' c must not have seen it.
    leader_x = np.array([X0, X0 + 3.0])
    sc = ej.Scenario.from_arrays(laplacian=L, pinning=K, x=X, v=V, leader_x=leader_x, leader_v=V0)
    local = ej.simulate(sc, ej.AdaptiveLocalETM(), T=DT, dt=DT)
    c = np.asarray(local.final_state.mechanism.c)
    np.testing.assert_array_equal(c[0, 1:], c[1, 1:])
    assert c[0, 0] != c[1, 0], "the informed agent does use the leader"
    # The paper's law fails this check: its uninformed agents need x_0.
    seed = np.asarray(ej.simulate(sc, ej.AdaptiveETM(), T=DT, dt=DT).final_state.mechanism.c)
    assert np.all(seed[0, 1:] != seed[1, 1:])


# -- the absolute floor ------------------------------------------------------------------------


@pytree_dataclass
class ConstantThresholdWithoutFloor(ej.ConstantThresholdETM):
    """The constant-threshold trigger as it was before the absolute floor."""

    def trigger_function(self, sc, s, since):
        return _baseline.measurement_error(s) - self.threshold(sc, s)


@pytree_dataclass
class AdaptiveWithoutFloor(ej.AdaptiveETM):
    """The paper's trigger as it was before the absolute floor."""

    def trigger_function(self, sc, s, since):
        q = position_error(sc, s)
        return (s.held.x - s.x) ** 2 - abs(s.state.d) * q**2


def pair_of(sc):
    """Two copies of a scenario, so that both runs of a comparison are batched alike."""
    return jax.tree_util.tree_map(lambda a: np.stack([a, a]), sc)


def test_absolute_floor_reduces_chattering_and_mu_zero_is_the_old_rule():
    # rho = 0.1 on G1 chatters (broadcasts every step) as the error gets small.
    sc = pair_of(ej.paper_scenario("G1", seed=0))
    T = 4.0
    floors = ej.ConstantThresholdETM(rho=0.1, absolute_floor_mu=[0.0, 1e-4], absolute_floor_nu=[0.5, 0.0])
    res = ej.simulate(sc, floors, T=T, dt=1e-3)
    old = ej.simulate(sc, ConstantThresholdWithoutFloor(rho=0.1), T=T, dt=1e-3)
    limited = np.asarray(res.resolution_limited).sum(axis=1)
    assert limited[0] > 100, "the case should chatter without the floor"
    assert limited[1] < limited[0] / 10
    assert int(res.triggers_total[1]) < int(res.triggers_total[0])
    for new_leaf, old_leaf in zip(jax.tree_util.tree_leaves(res), jax.tree_util.tree_leaves(old)):
        np.testing.assert_array_equal(np.asarray(new_leaf)[0], np.asarray(old_leaf)[0])

    mech = ej.AdaptiveETM(absolute_floor_mu=0.0, absolute_floor_nu=[0.0, 3.0])
    res = ej.simulate(sc, mech, T=1.0, dt=1e-3)
    old = ej.simulate(sc, AdaptiveWithoutFloor(), T=1.0, dt=1e-3)
    for new_leaf, old_leaf in zip(jax.tree_util.tree_leaves(res), jax.tree_util.tree_leaves(old)):
        np.testing.assert_array_equal(np.asarray(new_leaf), np.asarray(old_leaf))


# -- registry and parameter checks -------------------------------------------------------------


def test_registry_names_the_new_mechanisms():
    kinds = ej.mechanisms.registry()
    expected = {"periodic": ej.Periodic, "exponential": ej.ExponentialETM, "dynamic": ej.DynamicETM,
                "adaptive_local": ej.AdaptiveLocalETM}
    for kind, cls in expected.items():
        assert kinds[kind] is cls and ej.mechanisms.get(kind) is cls
    # The sweep configs' parameter names.
    for cls, names in [(ej.Periodic, {"period"}), (ej.ExponentialETM, {"c0", "c1", "rate"}),
                       (ej.DynamicETM, {"sigma", "theta", "rate", "eta0"}),
                       (ej.AdaptiveLocalETM, {"kappa", "floor"})]:
        assert names <= set(cls.__dataclass_fields__)
    for cls in (ej.AdaptiveETM, ej.ConstantThresholdETM, ej.AdaptiveLocalETM):
        assert {"absolute_floor_mu", "absolute_floor_nu"} <= set(cls.__dataclass_fields__)
        assert cls().absolute_floor_mu == 0.0


@pytest.mark.parametrize(
    "make,message",
    [
        (lambda: ej.Periodic(period=0.0), r"Periodic.period must be positive"),
        (lambda: ej.Periodic(period=np.inf), r"Periodic.period has non-finite values"),
        (lambda: ej.Periodic(margin=-1.0), r"Periodic.margin must be positive"),
        (lambda: ej.ExponentialETM(c0=-1e-3), r"ExponentialETM.c0 must be nonnegative"),
        (lambda: ej.ExponentialETM(c1=[0.1, -0.1]), r"ExponentialETM.c1 must be nonnegative"),
        (lambda: ej.ExponentialETM(rate=-1.0), r"ExponentialETM.rate must be nonnegative"),
        (lambda: ej.DynamicETM(sigma=-0.1), r"DynamicETM.sigma must be nonnegative"),
        (lambda: ej.DynamicETM(theta=0.0), r"DynamicETM.theta must be positive"),
        (lambda: ej.DynamicETM(rate=-1.0), r"DynamicETM.rate must be nonnegative"),
        (lambda: ej.DynamicETM(eta0=0.0), r"DynamicETM.eta0 must be positive"),
        (lambda: ej.AdaptiveLocalETM(kappa=-1.0), r"AdaptiveLocalETM.kappa must be nonnegative"),
        (lambda: ej.AdaptiveLocalETM(floor=-0.1), r"AdaptiveLocalETM.floor must be nonnegative"),
        (lambda: ej.AdaptiveLocalETM(alpha=0.0), r"AdaptiveLocalETM.alpha must be positive"),
        (lambda: ej.AdaptiveLocalETM(delta=1.0), r"AdaptiveLocalETM has no option 'delta'"),
        (lambda: ej.AdaptiveLocalETM(absolute_floor_mu=-1.0),
         r"AdaptiveLocalETM.absolute_floor_mu must be nonnegative"),
        (lambda: ej.ConstantThresholdETM(absolute_floor_mu=-1.0),
         r"ConstantThresholdETM.absolute_floor_mu must be nonnegative"),
        (lambda: ej.AdaptiveETM(absolute_floor_nu=-1.0), r"AdaptiveETM.absolute_floor_nu must be nonnegative"),
        (lambda: ej.AdaptiveETM(absolute_floor_mu=np.nan), r"AdaptiveETM.absolute_floor_mu has non-finite"),
    ],
)
def test_new_parameter_checks(make, message):
    with pytest.raises(ValueError, match=message):
        make()
