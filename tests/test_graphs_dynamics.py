"""Agent models, per-agent parameters, directed graphs and their default gain,
and random directed families, against numpy formulas, hand steps and closed forms."""

import jax
import numpy as np
import pytest
from scipy.linalg import expm

import etc_jax as ej
from etc_jax.problem import topologies as tp
from etc_jax.problem.dynamics import DoubleIntegrator, Duffing, VanDerPol
from etc_jax.sweep import plan as sweep_plan
from etc_jax.sweep.config import ConfigError, parse_config

import reference as ref

X = np.array([0.3, -0.5, 0.8])
V = np.array([0.1, 0.4, -0.2])
X0, V0 = -0.2, 0.6
DT = 0.01
L3 = np.array([[1.0, -1.0, 0.0], [-1.0, 2.0, -1.0], [0.0, -1.0, 1.0]])
K3 = np.array([2.0, 0.0, 0.0])
# A digraph: agent 1 hears only the leader, 2 hears 1, 3 hears 1 and 2 (L_ij < 0:
# i receives from j). Not symmetric; every agent reachable from the leader.
LD = np.array([[0.0, 0.0, 0.0], [-1.0, 1.0, 0.0], [-0.5, -1.5, 2.0]])
KD = np.array([2.0, 0.0, 0.0])


def build(laplacian=L3, pinning=K3, **kwargs):
    return ej.Scenario.from_arrays(laplacian=laplacian, pinning=pinning, x=X, v=V, leader_x=X0,
                                   leader_v=V0, **kwargs)


# -- models: f against its formula ------------------------------------------------------

MODELS = [
    (ej.Pendulum(g=9.8, l=[2.0, 3.0, 4.0], k=[0.1, 0.0, 0.3], m=1.5, leader_l=5.0, leader_k=0.1),
     lambda x, v: -(9.8 / np.array([2.0, 3.0, 4.0])) * np.sin(x) - (np.array([0.1, 0.0, 0.3]) / 1.5) * v,
     lambda x, v: -(9.8 / 5.0) * np.sin(x) - (0.1 / 1.5) * v),
    (DoubleIntegrator(), lambda x, v: 0 * x, lambda x, v: 0.0),
    (Duffing(a=[1.0, -1.0, 2.0], b=0.5, c=[0.0, 0.2, 0.1], leader_a=0.5, leader_c=0.3),
     lambda x, v: -np.array([1.0, -1.0, 2.0]) * x - 0.5 * x**3 - np.array([0.0, 0.2, 0.1]) * v,
     lambda x, v: -0.5 * x - 0.5 * x**3 - 0.3 * v),
    (VanDerPol(mu=[0.5, 1.0, 2.0], leader_mu=1.5),
     lambda x, v: np.array([0.5, 1.0, 2.0]) * (1 - x**2) * v - x,
     lambda x, v: 1.5 * (1 - x**2) * v - x),
]


@pytest.mark.parametrize("model,followers,leader", MODELS, ids=lambda m: type(m).__name__)
def test_each_model_f_is_its_formula_for_followers_and_leader(model, followers, leader):
    np.testing.assert_allclose(np.asarray(model.f(X, V)), followers(X, V), rtol=1e-14, atol=1e-15)
    np.testing.assert_allclose(float(model.f(np.float64(X0), np.float64(V0))), leader(X0, V0),
                               rtol=1e-14, atol=1e-15)


def test_models_are_named_for_configs():
    builtin = {m: c for m, c in ej.problem.dynamics.registry().items() if c.__module__ == "etc_jax.problem.dynamics"}
    assert {m: c.name for m, c in builtin.items()} == {
        "pendulum": "pendulum", "double_integrator": "double_integrator", "duffing": "duffing",
        "van_der_pol": "van_der_pol"}
    assert ej.problem.dynamics.get("duffing") is Duffing


def test_lipschitz_constants():
    assert float(ej.Pendulum(l=[2.0, 4.0], leader_l=8.0).lipschitz) == pytest.approx(9.8 / 2)
    assert float(ej.Pendulum(l=[4.0, 8.0], leader_l=2.0).lipschitz) == pytest.approx(9.8 / 2)
    assert float(DoubleIntegrator().lipschitz) == 0.0
    assert float(Duffing(a=-3.0, b=0.0).lipschitz) == 3.0
    assert float(Duffing().lipschitz) == np.inf  # the cubic spring has no global constant
    assert float(VanDerPol(mu=0.0).lipschitz) == 1.0
    assert float(VanDerPol().lipschitz) == np.inf


# -- per-agent parameters through the simulator ----------------------------------------

def numpy_steps(f_followers, f_leader, L, k, a, steps, x=X, v=V, x0=X0, v0=V0):
    """The grid with `Continuous(gain=a)` (a broadcast at every step) by hand."""
    y = {"x": x, "v": v, "x0": x0, "v0": v0}

    def rhs(z, held):
        u = ref.baseline_u(L, k, a, z, held)
        return {"x": z["v"], "v": f_followers(z["x"], z["v"]) + u, "x0": z["v0"],
                "v0": f_leader(z["x0"], z["v0"])}

    for _ in range(steps):
        held = {"x": y["x"], "v": y["v"]}
        y = ref.rk4(lambda z: rhs(z, held), y, DT)
    return y


def assert_state(res, y):
    fs = res.final_state
    for got, name in ((fs.x, "x"), (fs.v, "v"), (fs.leader_x, "x0"), (fs.leader_v, "v0")):
        np.testing.assert_allclose(np.asarray(got), y[name], rtol=1e-12, atol=1e-14, err_msg=name)


@pytest.mark.parametrize("model,followers,leader", MODELS, ids=lambda m: type(m).__name__)
def test_per_agent_parameters_against_a_numpy_step(model, followers, leader):
    res = ej.simulate(build(dynamics=model), ej.Continuous(gain=3.0), T=3 * DT, dt=DT)
    assert_state(res, numpy_steps(followers, leader, L3, K3, 3.0, 3))


def test_per_agent_parameters_in_a_batch():
    # (B, N) follower values and (B,) leader values: scenario b equals its own run,
    # both with the Laplacian shared by the batch and with one per scenario.
    lengths = np.array([[2.0, 3.0, 4.0], [5.0, 6.0, 7.0]])
    model = ej.Pendulum(l=lengths, leader_l=[3.0, 1.0])
    for laplacian in (L3, np.stack([L3, L3])):
        sc = ej.Scenario.from_arrays(laplacian=laplacian, pinning=K3, x=np.stack([X, -X]), v=V,
                                     leader_x=X0, leader_v=V0, dynamics=model)
        res = ej.simulate(sc, ej.Continuous(gain=2.0), T=2 * DT, dt=DT)
        for b, leader_l in enumerate((3.0, 1.0)):
            y = numpy_steps(lambda x, v, ls=lengths[b]: -(9.8 / ls) * np.sin(x) - 0.1 * v,
                            lambda x, v, ll=leader_l: -(9.8 / ll) * np.sin(x) - 0.1 * v,
                            L3, K3, 2.0, 2, x=(X, -X)[b])
            assert_state(jax.tree_util.tree_map(lambda a, b=b: a[b], res), y)
    # The same per-agent values for every scenario of the batch: a shared leaf.
    same = ej.Pendulum(l=np.stack([lengths[0]] * 2), leader_l=3.0)
    sc = ej.Scenario.from_arrays(laplacian=L3, pinning=K3, x=np.stack([X, X]), v=V, leader_x=X0,
                                 leader_v=V0, dynamics=same)
    one = ej.simulate(build(dynamics=ej.Pendulum(l=lengths[0], leader_l=3.0)), ej.Continuous(gain=2.0),
                      T=2 * DT, dt=DT)
    both = ej.simulate(sc, ej.Continuous(gain=2.0), T=2 * DT, dt=DT)
    np.testing.assert_array_equal(np.asarray(both.final_state.x[1]), np.asarray(one.final_state.x))


# -- the double integrator's closed loop in closed form --------------------------------

def double_integrator_grid(L, k, a, dt, steps):
    """Exact grid recurrence of Continuous(gain=a) on x'' = u: over each step the
    held values are constant, so the errors e = (x - x0, v - v0) follow the linear
    ODE e' = A e + B e(t_k), solved exactly by one matrix exponential."""
    n = len(k)
    i, z = np.eye(n), np.zeros((n, n))
    A = np.block([[z, i], [-a * np.diag(k), -a * np.diag(k)]])
    B = np.block([[z, z], [-a * L, -a * L]])
    M = expm(np.block([[A, B], [np.zeros((2 * n, 4 * n))]]) * dt)
    phi = M[: 2 * n, : 2 * n] + M[: 2 * n, 2 * n:]
    e = np.concatenate([X - X0, V - V0])
    out = [e]
    for _ in range(steps):
        e = phi @ e
        out.append(e)
    return np.array(out)


@pytest.mark.parametrize("laplacian,pinning,directed", [(L3, K3, False), (LD, KD, True)])
def test_double_integrator_closed_loop_against_its_exact_recurrence(laplacian, pinning, directed):
    a, T, dt = 2.0, 1.0, 0.01
    sc = build(laplacian, pinning, dynamics=DoubleIntegrator(), directed=directed)
    res = ej.simulate(sc, ej.Continuous(gain=a), T=T, dt=dt, record_every=5)
    exact = double_integrator_grid(laplacian, pinning, a, dt, int(round(T / dt)))[::5]
    tr = res.trajectory
    # The leader moves freely: x0(t) = X0 + V0 t.
    np.testing.assert_allclose(np.asarray(tr.leader_x), X0 + V0 * np.asarray(tr.time), rtol=1e-12)
    got = np.concatenate([np.asarray(tr.x) - np.asarray(tr.leader_x)[:, None],
                          np.asarray(tr.v) - np.asarray(tr.leader_v)[:, None]], axis=1)
    # RK4 on a linear ODE with constant input over a step: global error O(dt^4),
    # here (a lambda_max(H) dt)^4 ~ 1e-4 times a small constant (measured ~1e-9).
    np.testing.assert_allclose(got, exact, rtol=0, atol=1e-8)
    assert np.abs(exact[-1] - exact[0]).max() > 0.1  # the states moved


def test_double_integrator_continuous_time_limit():
    # Continuous(gain=a) tends to e' = (A + B) e as dt -> 0 (held values lag one step):
    # the grid's error is O(dt), halving with dt.
    a, T = 2.0, 1.0
    n = 3
    i, z = np.eye(n), np.zeros((n, n))
    M = np.block([[z, i], [-a * (L3 + np.diag(K3)), -a * (L3 + np.diag(K3))]])
    exact = expm(M * T) @ np.concatenate([X - X0, V - V0])
    errors = []
    for dt in (0.01, 0.005):
        res = ej.simulate(build(dynamics=DoubleIntegrator()), ej.Continuous(gain=a), T=T, dt=dt)
        fs = res.final_state
        got = np.concatenate([np.asarray(fs.x) - float(fs.leader_x), np.asarray(fs.v) - float(fs.leader_v)])
        errors.append(np.abs(got - exact).max())
    assert errors[0] < 0.05
    assert 1.7 < errors[0] / errors[1] < 2.3


# -- a default gain of 0, or none -------------------------------------------------------

@pytest.mark.parametrize("mechanism", [ej.Continuous(), ej.ConstantThresholdETM(), ej.Periodic(),
                                       ej.ExponentialETM(), ej.DynamicETM()], ids=lambda m: m.kind)
def test_a_zero_default_gain_is_an_error_asking_for_gain(mechanism):
    with pytest.raises(ValueError, match=r"Lipschitz constant rho_f of DoubleIntegrator's f is 0.*"
                                         r"would be 0 \(an open loop\); pass an explicit positive gain="):
        ej.simulate(build(dynamics=DoubleIntegrator()), mechanism, T=DT, dt=DT)


def test_zero_or_missing_lipschitz_constants_are_named():
    with pytest.raises(ValueError, match=r"Pendulum's f is 0 in scenario 1"):
        sc = ej.Scenario.from_arrays(laplacian=L3, pinning=K3, x=np.stack([X, X]), v=V, leader_x=X0,
                                     leader_v=V0, dynamics=ej.Pendulum(g=[9.8, 0.0]))
        ej.simulate(sc, ej.Continuous(), T=DT, dt=DT)
    for model in (Duffing(), VanDerPol()):
        with pytest.raises(ValueError, match=rf"{type(model).__name__}'s f has no global Lipschitz constant"):
            ej.simulate(build(dynamics=model), ej.Continuous(), T=DT, dt=DT)
    # Rules that need no default gain run as before.
    for mechanism in (ej.OpenLoop(), ej.AdaptiveETM(), ej.Continuous(gain=1.0)):
        assert np.isfinite(float(ej.simulate(build(dynamics=DoubleIntegrator()), mechanism,
                                             T=DT, dt=DT).final_error))
    # A linear Duffing spring has one: |a|.
    res = ej.simulate(build(dynamics=Duffing(a=2.0, b=0.0)), ej.Continuous(), T=DT, dt=DT)
    H = L3 + np.diag(K3)
    np.testing.assert_allclose(float(res.gain), 1.5 * 2 * 2.0 / np.linalg.eigvalsh(H + H.T)[0], rtol=1e-12)


# -- input checks of models and per-agent parameters ------------------------------------

@pytest.mark.parametrize("make,message", [
    (lambda: Duffing(b=-1.0), r"Duffing.b must be nonnegative"),
    (lambda: Duffing(c=-0.1), r"Duffing.c must be nonnegative"),
    (lambda: Duffing(a=np.nan), r"Duffing.a has non-finite entries"),
    (lambda: VanDerPol(mu=-1.0), r"VanDerPol.mu must be nonnegative"),
    (lambda: ej.Pendulum(leader_l=0.0), r"Pendulum.leader_l must be positive"),
    (lambda: ej.Pendulum(l=[4.0, -1.0, 2.0], leader_l=4.0), r"Pendulum.l must be positive"),
    (lambda: DoubleIntegrator(g=1.0), r"DoubleIntegrator has no option 'g'"),
    (lambda: build(dynamics=ej.Pendulum(l=[3.0, 4.0, 5.0])),
     r"Pendulum.l has one value per follower; give the leader's value as leader_l"),
    (lambda: build(dynamics=ej.Pendulum(l=[3.0, 4.0], leader_l=4.0)),
     r"dynamics parameter .l has shape \(2,\), expected \(\) or \(3,\)"),
    (lambda: build(dynamics=ej.Pendulum(leader_l=[3.0, 4.0, 5.0])),
     r"dynamics parameter .leader_l has shape \(3,\), expected \(\)"),
    (lambda: ej.Scenario.from_arrays(laplacian=np.stack([L3] * 4), pinning=K3, x=X, v=V, leader_x=X0,
                                     leader_v=V0, dynamics=ej.Pendulum(l=[3.0, 4.0, 5.0])),
     r"dynamics parameter .l has shape \(3,\), expected \(\) or \(4,\) or \(4, 3\) \(with a batch"),
])
def test_dynamics_input_checks(make, message):
    with pytest.raises(ValueError, match=message):
        make()


# -- directed graphs --------------------------------------------------------------------

@pytest.mark.parametrize("laplacian,pinning,kwargs,message", [
    (LD, KD, {}, r"laplacian is not symmetric: entry \(1, 2\).*pass directed=True"),
    (LD * np.array([[1, 1, 1], [1, 1, 1], [1, -1, 1]]) + np.diag([0, 0, -3.0]), KD, dict(directed=True),
     r"positive off-diagonal entry \(3, 2\) = 1.5"),
    (LD + np.diag([0, 0, 0.5]), KD, dict(directed=True), r"row 3 of the laplacian sums to 0.5"),
    (np.array([[1.0, -1.0, 0.0], [-1.0, 1.0, 0.0], [0.0, 0.0, 0.0]]), KD, dict(directed=True),
     r"agents \[3\] cannot be reached from the leader along directed links"),
    # 3 hears 2 but nobody is heard by 2; the leader is heard by 1 only.
    (np.array([[0.0, 0.0, 0.0], [0.0, 0.0, 0.0], [0.0, -1.0, 1.0]]), KD, dict(directed=True),
     r"agents \[2, 3\] cannot be reached from the leader"),
    # The path 1 -> 2 -> 3 read against its direction: the leader at agent 3 reaches nobody.
    (LD, np.array([0.0, 0.0, 1.0]), dict(directed=True), r"agents \[1, 2\] cannot be reached"),
    (LD, np.zeros(3), dict(directed=True), r"no follower is linked to the leader"),
    (LD, KD, dict(directed="yes"), r"directed must be True or False"),
])
def test_directed_graph_checks(laplacian, pinning, kwargs, message):
    with pytest.raises(ValueError, match=message):
        build(laplacian, pinning, **kwargs)


def test_directed_reachability_error_names_the_scenario():
    bad = np.array([[1.0, -1.0, 0.0], [-1.0, 1.0, 0.0], [0.0, 0.0, 0.0]])
    with pytest.raises(ValueError, match=r"scenario 1: agents \[3\] cannot be reached from the leader"):
        build(np.stack([LD, bad]), directed=True)


def test_undirected_graphs_pass_as_directed_and_keep_their_results():
    sc = build(directed=True)
    assert sc.directed and not build().directed
    a = ej.simulate(build(), ej.ConstantThresholdETM(rho=0.1, gain=3.0), T=5 * DT, dt=DT)
    b = ej.simulate(sc, ej.ConstantThresholdETM(rho=0.1, gain=3.0), T=5 * DT, dt=DT)
    np.testing.assert_array_equal(np.asarray(a.final_state.x), np.asarray(b.final_state.x))


def digraph_gain(L, k, rho_f, margin=1.5):
    H = L + np.diag(k)
    p = np.linalg.solve(H.T, np.ones(len(k)))
    Q = np.diag(p) @ H + H.T @ np.diag(p)
    return margin * 2 * rho_f * p.max() / np.linalg.eigvalsh(Q)[0]


def test_directed_default_gain():
    # A digraph on which lambda_min(H + H^T) < 0: the undirected formula is meaningless.
    L = np.array([[0.0, 0.0, 0.0], [-5.0, 5.0, 0.0], [0.0, -5.0, 5.0]])
    k = np.array([0.5, 0.0, 0.0])
    H = L + np.diag(k)
    assert np.linalg.eigvalsh(H + H.T)[0] < 0
    p = np.linalg.solve(H.T, np.ones(3))
    np.testing.assert_allclose(p, [6.0, 0.4, 0.2])  # by hand: H^T p = 1
    assert np.linalg.eigvalsh(np.diag(p) @ H + H.T @ np.diag(p))[0] > 0
    res = ej.simulate(build(L, k, directed=True), ej.Continuous(), T=DT, dt=DT)
    np.testing.assert_allclose(float(res.gain), digraph_gain(L, k, 9.8 / 4), rtol=1e-12)
    # With it the pendulums settle on the leader.
    res = ej.simulate(build(L, k, directed=True), ej.ConstantThresholdETM(rho=0.1), T=20.0, dt=1e-3)
    assert bool(res.settled) and float(res.final_error) < 1e-6


def test_directed_default_gain_condition_on_random_digraphs():
    # p > 0 and P H + H^T P positive definite whenever every follower is reachable.
    for family in tp.DIRECTED_FAMILIES:
        topo = directed_draw(family, p=0.2, informed=2)
        for L, k in zip(np.asarray(topo.laplacian, float), np.asarray(topo.pinning, float)):
            L = L - np.diag(L.sum(axis=1))
            H = L + np.diag(k)
            p = np.linalg.solve(H.T, np.ones(10))
            assert p.min() > 0
            assert np.linalg.eigvalsh(np.diag(p) @ H + H.T @ np.diag(p))[0] > 0
            assert np.isfinite(digraph_gain(L, k, 1.0)) and digraph_gain(L, k, 1.0) > 0


def hand_steps(rhs, fires, y, held_of, steps):
    held = held_of(y)
    counts = np.zeros(3, int)
    for step in range(steps):
        fire = np.ones(3, bool) if step == 0 else fires(y, held)
        new = held_of(y)
        held = {n: np.where(fire, new[n], held[n]) for n in held}
        counts += fire
        y = ref.rk4(lambda z: rhs(z, held), y, DT)
    return y, counts


@pytest.mark.parametrize("rho", [0.05, 1.0])
@pytest.mark.parametrize("gain", [3.0, None])
def test_constant_threshold_first_steps_on_a_digraph(rho, gain):
    a = digraph_gain(LD, KD, 9.8 / 4) if gain is None else gain
    y = {"x": X, "v": V, "x0": X0, "v0": V0, "energy": 0.0}
    expected, counts = hand_steps(lambda z, h: ref.baseline_rhs(LD, KD, a, z, h),
                                  lambda z, h: ref.constant_threshold_fires(LD, KD, rho, z, h),
                                  y, lambda z: {"x": z["x"], "v": z["v"]}, 4)
    res = ej.simulate(build(LD, KD, directed=True), ej.ConstantThresholdETM(rho=rho, gain=gain),
                      T=4 * DT, dt=DT)
    assert_state(res, expected)
    np.testing.assert_array_equal(np.asarray(res.triggers), counts)
    if rho == 0.05:
        assert counts.sum() > 3  # some agent fired after t = 0


def test_adaptive_first_steps_on_a_digraph():
    p = {"alpha": 1.0, "beta": 30.0, "gamma": 35.0, "delta": 13.67, "xi": np.full(3, 0.4)}
    y = {"x": X, "v": V, "x0": X0, "v0": V0, "w": np.zeros(3), "c": np.ones(3), "d": np.full(3, 0.01),
         "energy": 0.0}
    expected, counts = hand_steps(lambda z, h: ref.adaptive_rhs(LD, KD, p, z, h),
                                  lambda z, h: ref.adaptive_fires(LD, KD, z, h),
                                  y, lambda z: {"x": z["x"]}, 4)
    res = ej.simulate(build(LD, KD, directed=True), ej.AdaptiveETM(d0=0.01, xi=np.full(3, 0.4)),
                      T=4 * DT, dt=DT)
    assert_state(res, expected)
    for name in ("w", "c", "d"):
        np.testing.assert_allclose(np.asarray(getattr(res.final_state.mechanism, name)), expected[name],
                                   rtol=1e-12, atol=1e-14, err_msg=name)
    np.testing.assert_array_equal(np.asarray(res.triggers), counts)


# -- random directed families ----------------------------------------------------------

def directed_draw(family, n=10, count=48, **kwargs):
    keys = jax.random.split(jax.random.key(7), count)
    kwargs = {"weights": (1.0, 5.0), **kwargs}
    return tp.random_topologies(keys, family, n, directed=True, **kwargs)


def reachable(topo):
    return np.asarray(jax.vmap(lambda a, k: tp.reached_from_leader(a, k > 0).all())(
        topo.adjacency, topo.pinning))


@pytest.mark.parametrize("family", tp.DIRECTED_FAMILIES)
@pytest.mark.parametrize("p", [0.0, 0.2, 0.7])
def test_random_directed_families_are_reachable_after_repair(family, p):
    topo = directed_draw(family, p=max(p, 0.05) if family == "geometric" else p, informed=2)
    lap = np.asarray(topo.laplacian, float)
    lap = lap - np.einsum("bi,ij->bij", lap.sum(axis=2), np.eye(10))
    # The independent check of Scenario.from_arrays passes every graph.
    sc = ej.Scenario.from_arrays(laplacian=lap, pinning=np.asarray(topo.pinning, float),
                                 x=np.zeros(10), v=np.zeros(10), leader_x=0.0, leader_v=0.0, directed=True)
    assert sc.directed
    adj = np.asarray(topo.adjacency)
    np.testing.assert_array_equal(adj, (lap < 0).astype(float))
    assert np.all(np.diagonal(adj, axis1=1, axis2=2) == 0)
    np.testing.assert_array_equal(np.asarray(topo.repaired), np.asarray(topo.redraws) == tp.REDRAWS)


def test_empty_digraphs_are_repaired_into_chains_from_the_leader():
    # With no link drawn, each repair round adds one link from a reached agent to the
    # lowest unreached one: N - 1 links, every agent hearing exactly one other but the
    # informed one.
    topo = directed_draw("erdos_renyi", p=0.0, informed=1)
    adj = np.asarray(topo.adjacency)
    assert np.asarray(topo.repaired).all() and reachable(topo).all()
    np.testing.assert_array_equal(adj.sum(axis=(1, 2)), 9)
    informed = np.asarray(topo.pinning) > 0
    np.testing.assert_array_equal(adj.sum(axis=2), np.where(informed, 0, 1))


def test_directed_erdos_renyi_draws_each_ordered_pair():
    topo = directed_draw("erdos_renyi", p=1.0, count=4)
    np.testing.assert_array_equal(np.asarray(topo.adjacency).sum(axis=(1, 2)), 90)
    # At p = 0.5 a pair is two-way with probability 1/4 and one-way with 1/2 (not
    # symmetric, as an undirected draw would be); 48 graphs x 45 pairs.
    adj = np.asarray(directed_draw("erdos_renyi", p=0.5).adjacency)
    upper = np.triu_indices(10, 1)
    both = (adj * np.swapaxes(adj, 1, 2))[:, upper[0], upper[1]].mean()
    one = (adj != np.swapaxes(adj, 1, 2))[:, upper[0], upper[1]].mean()
    sigma = np.sqrt(0.25 * 0.75 / (48 * 45))
    assert abs(both - 0.25) < 5 * sigma and abs(one - 0.5) < 5 * 2 * sigma
    # Weights are drawn per ordered pair too.
    lap = np.asarray(directed_draw("erdos_renyi", p=1.0, count=1).laplacian)[0]
    assert not np.allclose(lap, lap.T)


def test_directed_geometric_and_small_world():
    geo = directed_draw("geometric", p=2.0)  # every pair within range: each direction kept w.p. 1/2
    adj = np.asarray(geo.adjacency)
    frac = adj.sum() / (48 * 90)
    assert abs(frac - tp.DIRECTED_KEEP) < 5 * np.sqrt(0.25 / (48 * 90))
    ring = np.asarray(directed_draw("small_world", p=0.0, neighbours=4).adjacency)
    # No rewiring: the lattice in both directions, each agent hearing its 4 nearest.
    np.testing.assert_array_equal(ring, np.swapaxes(ring, 1, 2))
    np.testing.assert_array_equal(ring.sum(axis=2), 4)
    rewired = np.asarray(directed_draw("small_world", p=1.0, neighbours=4).adjacency)
    assert not np.array_equal(rewired, np.swapaxes(rewired, 1, 2))


def test_directed_random_trees_are_arborescences_from_an_informed_agent():
    topo = directed_draw("random_tree", informed=1)
    adj = np.asarray(topo.adjacency)
    informed = np.asarray(topo.pinning) > 0
    np.testing.assert_array_equal(adj.sum(axis=(1, 2)), 9)
    np.testing.assert_array_equal(adj.sum(axis=2), np.where(informed, 0, 1))
    assert reachable(topo).all() and not np.asarray(topo.repaired).any()


def test_undirected_draws_are_unchanged_by_the_directed_option():
    keys = jax.random.split(jax.random.key(0), 4)
    a = tp.random_topologies(keys, "erdos_renyi", 8, p=0.4)
    b = tp.random_topologies(keys, "erdos_renyi", 8, p=0.4, directed=False)
    np.testing.assert_array_equal(np.asarray(a.laplacian), np.asarray(b.laplacian))
    with pytest.raises(ValueError, match=r"directed=True is for the families"):
        tp.random_topology(keys[0], "ring", 5, directed=True)


# -- sweep configs ----------------------------------------------------------------------

BASE = {"name": "t", "T": 0.05, "dt": 0.01, "replicates": 6, "topology": {"family": "paper:G1"},
        "mechanism": [{"kind": "continuous", "gain": 2.0}]}


def config(**sections):
    return parse_config({**BASE, **sections}, source="sweeps/x.toml")


@pytest.mark.parametrize("sections,message", [
    (dict(dynamics={"model": "double_integrator", "a": 1.0}), r"sweeps/x.toml: dynamics.a is not a known key"),
    (dict(dynamics={"model": "duffing", "b": -1.0}), r"sweeps/x.toml: dynamics Duffing.b must be nonnegative"),
    (dict(dynamics={"model": "vdp"}), r"sweeps/x.toml: dynamics.model must be one of 'double_integrator', "
                                      r"'duffing', 'pendulum', 'van_der_pol'"),
    (dict(dynamics={"l": {"uniform": [3.0, 5.0], "per_agent": "yes"}}),
     r"sweeps/x.toml: dynamics.l.per_agent must be true or false"),
    (dict(dynamics={"leader_l": {"uniform": [3.0, 5.0], "per_agent": True}}),
     r"sweeps/x.toml: dynamics.leader_l.per_agent is not available here; parameters that may be drawn "
     r"per agent: g, l, k, m"),
    (dict(dynamics={"l": {"per_agent": True}}), r"sweeps/x.toml: dynamics.l must be a draw"),
    (dict(dynamics={"l": 4.0, "k": {"uniform": [0.0, 1.0], "per_agent": True, "x": 1}}),
     r"sweeps/x.toml: dynamics.k must be a value or one of"),
    (dict(mechanism=[{"kind": "adaptive", "c0": {"uniform": [0.5, 1.0], "per_agent": True}}]),
     r"sweeps/x.toml: mechanism\[0\].c0.per_agent is not available here"),
    (dict(topology={"family": "ring", "directed": True}),
     r"sweeps/x.toml: topology.directed is for the random families erdos_renyi, geometric, "
     r"small_world, random_tree, not 'ring'"),
    (dict(topology={"family": "paper:G1", "directed": True}), r"topology.directed is for the random"),
    (dict(topology={"family": "erdos_renyi", "directed": 1}),
     r"sweeps/x.toml: topology.directed must be true or false, got 1"),
])
def test_config_errors_name_file_and_key(sections, message):
    with pytest.raises(ConfigError, match=message):
        config(**sections)


def test_sweep_draws_dynamics_per_agent_with_the_leader_first():
    cfg = config(dynamics={"model": "duffing", "a": {"uniform": [1.0, 2.0], "per_agent": True},
                           "c": {"uniform": [0.1, 0.2]}, "leader_b": 0.5})
    spec = cfg.topologies[0]  # paper:G1, six followers
    sc, info = sweep_plan.sample_scenarios(cfg, spec, 6, np.arange(6))
    a = np.asarray(sc.dynamics.a)
    assert a.shape == (6, 6) and np.asarray(sc.dynamics.leader_a).shape == (6,)
    assert (a >= 1.0).all() and (a <= 2.0).all() and np.unique(a).size == 36
    np.testing.assert_array_equal(np.asarray(sc.dynamics.c).shape, (6,))
    np.testing.assert_array_equal(np.asarray(sc.dynamics.leader_b), 0.5)
    assert sc.dynamics.leader_c is None
    # Replicate r's values do not depend on which replicates are drawn with it.
    sc2, _ = sweep_plan.sample_scenarios(cfg, spec, 6, np.array([4, 2]))
    np.testing.assert_array_equal(np.asarray(sc2.dynamics.a), a[[4, 2]])
    np.testing.assert_array_equal(np.asarray(sc2.dynamics.leader_a), np.asarray(sc.dynamics.leader_a)[[4, 2]])
    # The leader's value is the first of N + 1 draws: the followers' are the others.
    key = sweep_plan._named_keys(cfg.seed, np.arange(6), sweep_plan._DYNAMICS, "a")
    expected = np.asarray(jax.vmap(lambda k: jax.random.uniform(k, (7,), np.float32, 1.0, 2.0))(key))
    np.testing.assert_allclose(a, expected[:, 1:], rtol=1e-7)
    np.testing.assert_allclose(np.asarray(sc.dynamics.leader_a), expected[:, 0], rtol=1e-7)
    assert set(info["dynamics"]) == {"a", "leader_a", "c"}


def test_sweep_with_directed_graphs_and_other_agents(tmp_path, no_sweep_figures):
    from etc_jax.sweep.runner import run_sweep

    cfg = config(topology={"family": "erdos_renyi", "agents": 4, "p": 0.1, "directed": True},
                 dynamics={"model": "van_der_pol", "mu": {"uniform": [0.5, 1.5], "per_agent": True}})
    assert cfg.topologies[0].name() == "erdos_renyi(p=0.1,directed)"
    runs = run_sweep(cfg, tmp_path, progress=False).runs
    assert {"dynamics_mu", "dynamics_leader_mu", "repaired", "redraws"} <= set(runs.columns)
    assert runs.repaired.any()  # sparse digraphs from one informed agent need repair
    assert (runs.edges >= 3).all()  # directed links, counted one by one: N - 1 at least
    sc, info = sweep_plan.sample_scenarios(cfg, cfg.topologies[0], 4, np.arange(6))
    assert sc.directed and isinstance(sc.dynamics, VanDerPol)
    np.testing.assert_array_equal(info["edges"], (np.asarray(sc.laplacian) < 0).sum(axis=(1, 2)))
    np.testing.assert_array_equal(runs.edges, info["edges"])
    np.testing.assert_allclose(runs.dynamics_mu, np.asarray(sc.dynamics.mu).mean(axis=1), rtol=1e-6)
    np.testing.assert_allclose(runs.dynamics_leader_mu, np.asarray(sc.dynamics.leader_mu), rtol=1e-6)
    assert np.all(np.isfinite(runs.final_error))


def test_a_replicate_repeated_in_a_chunk_gets_the_graph_and_state_it_gets_alone():
    """A grid block's chunk holds each replicate once per grid point (and a last chunk
    is padded with copies): the sweep draws each replicate once and hands it to every
    unit. Checked against drawing each replicate alone, in a batch of one."""
    cfg = config(topology={"family": "geometric", "agents": [9], "p": 0.5})
    spec = cfg.topologies[0]
    repeated = np.array([3, 1, 3, 2, 1, 2, 2])
    sc, info = sweep_plan.sample_scenarios(cfg, spec, 9, repeated)
    for row, r in enumerate(repeated):
        alone, alone_info = sweep_plan.sample_scenarios(cfg, spec, 9, np.array([r]))
        for name in ("laplacian", "pinning", "x", "v", "leader_x", "leader_v"):
            np.testing.assert_array_equal(np.asarray(getattr(sc, name))[row], np.asarray(getattr(alone, name))[0],
                                          err_msg=f"{name} of replicate {r}")
        for name in ("edges", "lambda_min_H", "redraws"):
            np.testing.assert_array_equal(info[name][row], alone_info[name][0], err_msg=name)
