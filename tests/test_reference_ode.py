"""The simulator against scipy's solve_ivp at tight tolerance.

- rho = 0 (a broadcast at every step) is continuous communication held for one
  step at a time, so the simulator converges to the continuous-communication ODE
  at first order in dt: the error halves when dt halves.
- The open loop has no held values, so the integrator's own order shows:
  Euler first order, RK4 fourth order.
"""

import numpy as np
import pytest
from scipy.integrate import solve_ivp

import etc_jax as ej

from reference import baseline_u, pendulum, spectral_gain


def continuous_ode(L, k, a):
    n = L.shape[0]

    def f(t, y):
        x, v, x0, v0 = y[:n], y[n : 2 * n], y[2 * n], y[2 * n + 1]
        u = -a * (L @ (x + v)) - a * k * ((x - x0) + (v - v0))
        return np.concatenate([v, pendulum(x, v) + u, [v0, pendulum(x0, v0)]])

    return f


def open_loop_ode(n):
    def f(t, y):
        x, v, x0, v0 = y[:n], y[n : 2 * n], y[2 * n], y[2 * n + 1]
        return np.concatenate([v, pendulum(x, v), [v0, pendulum(x0, v0)]])

    return f


def initial_vector(sc):
    return np.concatenate([np.asarray(sc.x), np.asarray(sc.v), [float(sc.leader_x), float(sc.leader_v)]])


def final_vector(res):
    fs = res.final_state
    return np.concatenate([np.asarray(fs.x), np.asarray(fs.v), [float(fs.leader_x), float(fs.leader_v)]])


def reference_solution(ode, y0, T):
    sol = solve_ivp(ode, (0.0, T), y0, method="DOP853", rtol=1e-12, atol=1e-12)
    assert sol.success
    return sol.y[:, -1]


@pytest.mark.parametrize("graph", ["G1", "G2"])
@pytest.mark.parametrize("mechanism", [ej.ConstantThresholdETM(rho=0.0), ej.Continuous()],
                         ids=["rho0", "continuous"])
def test_rho_zero_converges_at_first_order_to_continuous_ode(graph, mechanism):
    T = 0.5
    sc = ej.paper_scenario(graph, seed=3)
    L, k = ej.paper_graph(graph)
    a = spectral_gain(L, k)
    exact = reference_solution(continuous_ode(L, k, a), initial_vector(sc), T)

    errors = []
    for dt in (2e-3, 1e-3, 5e-4):
        res = ej.simulate(sc, mechanism, T=T, dt=dt)
        np.testing.assert_allclose(float(res.gain), a, rtol=1e-12)
        assert np.all(np.asarray(res.triggers) == round(T / dt))
        errors.append(np.max(np.abs(final_vector(res) - exact)))
    ratios = np.array(errors[:-1]) / np.array(errors[1:])
    # First order: the error halves with dt (held values lag by up to one step).
    assert np.all((ratios > 1.8) & (ratios < 2.2)), (errors, ratios)
    assert errors[-1] < 1e-2


def test_rho_zero_control_energy_matches_quadrature_of_reference():
    T = 0.5
    sc = ej.paper_scenario("G1", seed=1)
    L, k = ej.paper_graph("G1")
    a = spectral_gain(L, k)
    ode = continuous_ode(L, k, a)
    sol = solve_ivp(ode, (0.0, T), initial_vector(sc), method="DOP853", rtol=1e-12,
                    atol=1e-12, dense_output=True)
    n = L.shape[0]
    ts = np.linspace(0, T, 20001)
    ys = sol.sol(ts)
    held = {"x": ys[:n], "v": ys[n : 2 * n]}
    y = {"x": ys[:n], "v": ys[n : 2 * n], "x0": ys[2 * n], "v0": ys[2 * n + 1]}
    u = baseline_u(L, k[:, None], a, y, held)
    energy = np.trapezoid(np.sum(u**2, axis=0), ts)
    # The held values make the energy first order in dt too: check the error
    # halves, and that Richardson extrapolation lands on the reference.
    e_coarse, e_fine = (
        float(ej.simulate(sc, ej.Continuous(), T=T, dt=dt).control_energy) for dt in (5e-4, 2.5e-4)
    )
    ratio = (e_coarse - energy) / (e_fine - energy)
    assert 1.8 < ratio < 2.2, (e_coarse, e_fine, energy)
    np.testing.assert_allclose(2 * e_fine - e_coarse, energy, rtol=1e-3)


@pytest.mark.parametrize("method,order", [("euler", 1), ("rk4", 4)])
def test_open_loop_shows_integrator_order(method, order):
    T = 1.0
    sc = ej.paper_scenario("G2", seed=5)
    exact = reference_solution(open_loop_ode(sc.n_agents), initial_vector(sc), T)
    dts = (0.1, 0.05, 0.025)
    errors = [
        np.max(np.abs(final_vector(ej.simulate(sc, ej.OpenLoop(), T=T, dt=dt, method=method)) - exact))
        for dt in dts
    ]
    observed = np.log2(np.array(errors[:-1]) / np.array(errors[1:]))
    assert np.all(np.abs(observed - order) < 0.25), (errors, observed)
