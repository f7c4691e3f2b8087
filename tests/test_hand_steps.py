"""First steps of each mechanism against a hand computation (tests/reference.py)
on a 3-agent path graph with one informed agent."""

import numpy as np
import pytest

import etc_jax as ej

import reference as ref

L = np.array([[1.0, -1.0, 0.0], [-1.0, 2.0, -1.0], [0.0, -1.0, 1.0]])
K = np.array([2.0, 0.0, 0.0])
X = np.array([0.3, -0.5, 0.8])
V = np.array([0.1, 0.4, -0.2])
X0, V0 = -0.2, 0.6
DT = 0.01


def scenario():
    return ej.Scenario.from_arrays(laplacian=L, pinning=K, x=X, v=V, leader_x=X0, leader_v=V0)


def state_of(res, names):
    fs = res.final_state
    out = {"x": np.asarray(fs.x), "v": np.asarray(fs.v), "x0": float(fs.leader_x), "v0": float(fs.leader_v)}
    for name in names:
        out[name] = np.asarray(getattr(fs.mechanism, name))
    return out


def run_reference(rhs, fires, y, held_of, steps, integrator, dt=DT):
    """Grid steps by hand: trigger, hold, integrate."""
    held = held_of(y)
    counts = np.zeros(3, int)
    for step in range(steps):
        fire = np.ones(3, bool) if step == 0 else fires(y, held)
        new = held_of(y)
        held = {n: np.where(fire, new[n], held[n]) for n in held}
        counts += fire
        y = integrator(lambda z: rhs(z, held), y, dt)
    return y, counts


@pytest.mark.parametrize("method", ["euler", "rk4"])
@pytest.mark.parametrize("gain_error", ["held", "current"])
def test_adaptive_first_steps(method, gain_error):
    p = {"alpha": 1.0, "beta": 30.0, "gamma": 35.0, "delta": 13.67, "xi": np.array([0.4, 0.4, 0.4])}
    y = {"x": X, "v": V, "x0": X0, "v0": V0, "w": np.zeros(3), "c": np.ones(3),
         "d": np.full(3, 0.1), "energy": 0.0}
    integrator = ref.euler if method == "euler" else ref.rk4
    expected, counts = run_reference(
        lambda z, h: ref.adaptive_rhs(L, K, p, z, h, gain_error),
        lambda z, h: ref.adaptive_fires(L, K, z, h),
        y, lambda z: {"x": z["x"]}, 3, integrator,
    )
    res = ej.simulate(scenario(), ej.AdaptiveETM(gain_error=gain_error), T=3 * DT, dt=DT, method=method)
    got = state_of(res, ["w", "c", "d"])
    for name in ("x", "v", "x0", "v0", "w", "c", "d"):
        np.testing.assert_allclose(got[name], expected[name], rtol=1e-12, atol=1e-14, err_msg=name)
    np.testing.assert_allclose(float(res.control_energy), expected["energy"], rtol=1e-12)
    np.testing.assert_array_equal(np.asarray(res.triggers), counts)


def test_adaptive_trigger_by_hand():
    # After one Euler step, d_i = d0 - dt xi q_i(0)^2 and agent i fires at t_1 iff
    # (dt v_i)^2 >= |d_i| q_i(t_1)^2. q(0) = L x + k (x - x0) = (1.8, -2.1, 1.3), so
    # d0 = 0.4 dt 1.8^2 + 1e-7 leaves agent 1 a threshold below its error and the
    # other two far above theirs.
    d0 = 0.4 * DT * 1.8**2 + 1e-7
    q1 = L @ X + K * (X - (X0 + DT * V0))
    d1 = d0 - DT * 0.4 * (L @ X + K * (X - X0)) ** 2
    by_hand = (DT * V) ** 2 >= np.abs(d1) * q1**2
    np.testing.assert_array_equal(by_hand, [True, False, False])
    res = ej.simulate(scenario(), ej.AdaptiveETM(d0=d0, xi=np.full(3, 0.4)), T=2 * DT, dt=DT,
                      method="euler")
    np.testing.assert_array_equal(np.asarray(res.triggers), 1 + by_hand)


@pytest.mark.parametrize("form", ["relative", "degree_normalised"])
@pytest.mark.parametrize("rho", [0.0, 0.05, 1.0])
def test_constant_threshold_first_steps(form, rho):
    a = 3.0
    y = {"x": X, "v": V, "x0": X0, "v0": V0, "energy": 0.0}
    expected, counts = run_reference(
        lambda z, h: ref.baseline_rhs(L, K, a, z, h),
        lambda z, h: ref.constant_threshold_fires(L, K, rho, z, h, form),
        y, lambda z: {"x": z["x"], "v": z["v"]}, 4, ref.rk4,
    )
    res = ej.simulate(scenario(), ej.ConstantThresholdETM(rho=rho, gain=a, form=form), T=4 * DT, dt=DT)
    got = state_of(res, [])
    for name in ("x", "v", "x0", "v0"):
        np.testing.assert_allclose(got[name], expected[name], rtol=1e-12, atol=1e-14, err_msg=name)
    np.testing.assert_allclose(float(res.control_energy), expected["energy"], rtol=1e-12)
    np.testing.assert_array_equal(np.asarray(res.triggers), counts)


def test_one_program_runs_every_horizon_and_step_by_hand():
    # The number of steps is an argument of the compiled program, not part of it:
    # these horizons and steps add no compilation, and each runs its own number of
    # steps of the hand computation.
    from etc_jax.simulation import simulator

    a, rho = 3.0, 0.05
    mech = ej.ConstantThresholdETM(rho=rho, gain=a)
    compiled = None
    for steps, dt in ((2, DT), (3, DT), (5, DT), (4, DT / 2)):
        y = {"x": X, "v": V, "x0": X0, "v0": V0, "energy": 0.0}
        expected, counts = run_reference(
            lambda z, h: ref.baseline_rhs(L, K, a, z, h),
            lambda z, h: ref.constant_threshold_fires(L, K, rho, z, h, "relative"),
            y, lambda z: {"x": z["x"], "v": z["v"]}, steps, ref.rk4, dt,
        )
        res = ej.simulate(scenario(), mech, T=steps * dt, dt=dt)
        compiled = simulator._run_batch._cache_size() if compiled is None else compiled
        assert simulator._run_batch._cache_size() == compiled, (steps, dt)
        got = state_of(res, [])
        for name in ("x", "v", "x0", "v0"):
            np.testing.assert_allclose(got[name], expected[name], rtol=1e-12, atol=1e-14, err_msg=(steps, name))
        np.testing.assert_array_equal(np.asarray(res.triggers), counts, err_msg=str(steps))


def test_constant_threshold_spectral_gain_by_hand():
    res = ej.simulate(scenario(), ej.ConstantThresholdETM(rho=0.1), T=DT, dt=DT)
    # H = L + diag(k); lambda_min(H + H^T) computed by numpy.
    np.testing.assert_allclose(float(res.gain), ref.spectral_gain(L, K), rtol=1e-12)


def test_continuous_and_open_loop_first_steps():
    a = ref.spectral_gain(L, K)
    y = {"x": X, "v": V, "x0": X0, "v0": V0, "energy": 0.0}
    expected, _ = run_reference(
        lambda z, h: ref.baseline_rhs(L, K, a, z, h),
        lambda z, h: np.ones(3, bool),
        y, lambda z: {"x": z["x"], "v": z["v"]}, 2, ref.rk4,
    )
    res = ej.simulate(scenario(), ej.Continuous(), T=2 * DT, dt=DT)
    got = state_of(res, [])
    for name in ("x", "v", "x0", "v0"):
        np.testing.assert_allclose(got[name], expected[name], rtol=1e-12, atol=1e-14)

    open_loop = ref.rk4(lambda z: {"x": z["v"], "v": ref.pendulum(z["x"], z["v"]),
                                   "x0": z["v0"], "v0": ref.pendulum(z["x0"], z["v0"])},
                        {"x": X, "v": V, "x0": X0, "v0": V0}, DT)
    res = ej.simulate(scenario(), ej.OpenLoop(), T=DT, dt=DT)
    got = state_of(res, [])
    for name in ("x", "v", "x0", "v0"):
        np.testing.assert_allclose(got[name], open_loop[name], rtol=1e-13, atol=1e-15)
    np.testing.assert_array_equal(np.asarray(res.triggers), [0, 0, 0])
    assert float(res.control_energy) == 0.0
