"""Every input check raises a ValueError that names the problem, before compiling."""

import jax.numpy as jnp
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

import etc_jax as ej

L3 = np.array([[1.0, -1.0, 0.0], [-1.0, 2.0, -1.0], [0.0, -1.0, 1.0]])
GOOD = dict(laplacian=L3, pinning=[1.0, 0.0, 0.0], x=[0.1, 0.2, 0.3], v=[0.0, 0.1, 0.2],
            leader_x=0.5, leader_v=-0.5)


def build(**changes):
    return ej.Scenario.from_arrays(**{**GOOD, **changes})


def test_the_seeds_printed_g2_is_rejected_naming_row_5():
    with pytest.raises(ValueError, match=r"row 5 of the laplacian sums to 1"):
        ej.Scenario.from_arrays(laplacian=ej.G2_PRINTED, pinning=ej.PAPER_PINNING["G2"],
                                x=np.zeros(6), v=np.zeros(6), leader_x=0.0, leader_v=0.0)


@pytest.mark.parametrize(
    "changes,message",
    [
        (dict(laplacian=np.ones((3, 2))), r"laplacian must be square, got shape \(3, 2\)"),
        (dict(laplacian=np.ones(3)), r"laplacian must have shape \(N, N\) or \(B, N, N\)"),
        (dict(laplacian=L3 + np.array([[0, 0, 0], [0, 0, 0.5], [0, 0, 0]])),
         r"not symmetric: entry \(2, 3\)"),
        (dict(laplacian=np.array([[0.0, 1.0, -1.0], [1.0, 0.0, -1.0], [-1.0, -1.0, 2.0]])),
         r"positive off-diagonal entry \(1, 2\) = 1"),
        (dict(laplacian=L3 + np.diag([0.0, 0.0, 0.25])), r"row 3 of the laplacian sums to 0.25"),
        (dict(laplacian=np.array([[1.0, -1.0, 0.0], [-1.0, 1.0, 0.0], [0.0, 0.0, 0.0]])),
         r"not connected: agents \[3\] cannot be reached from agent 1"),
        (dict(pinning=[0.0, 0.0, 0.0]), r"no follower is linked to the leader"),
        (dict(pinning=[1.0, -0.5, 0.0]), r"pinning weight of agent 2 is negative"),
        (dict(x=[0.1, np.nan, 0.3]), r"x has non-finite entries"),
        (dict(v=[0.1, np.inf, 0.3]), r"v has non-finite entries"),
        (dict(leader_x=np.inf), r"leader_x has non-finite entries"),
        (dict(leader_v=np.nan), r"leader_v has non-finite entries"),
        (dict(laplacian=np.where(L3 == 2.0, np.nan, L3)), r"laplacian has non-finite entries"),
        (dict(pinning=[1.0, np.nan, 0.0]), r"pinning has non-finite entries"),
        (dict(x=[0.1, 0.2]), r"x has 2 agents but the laplacian has 3"),
        (dict(pinning=[1.0, 0.0, 0.0, 0.0]), r"pinning has 4 agents but the laplacian has 3"),
        (dict(x=np.zeros((4, 3)), v=np.zeros((5, 3))), r"batch sizes differ: x has 4, v has 5"),
        (dict(leader_x=np.zeros((2, 2))), r"leader_x must be a scalar or have shape \(B,\)"),
        (dict(x="abc"), r"x must be numeric"),
    ],
)
def test_scenario_checks(changes, message):
    with pytest.raises(ValueError, match=message):
        build(**changes)


def test_batched_check_names_the_scenario():
    laps = np.stack([L3, L3 + np.diag([0.0, 0.1, 0.0])])
    with pytest.raises(ValueError, match=r"scenario 1: row 2 of the laplacian sums to 0.1"):
        build(laplacian=laps)


def test_dynamics_checks():
    with pytest.raises(ValueError, match=r"Pendulum.l must be positive"):
        build(dynamics=ej.Pendulum(l=0.0))
    with pytest.raises(ValueError, match=r"Pendulum has no option 'length'"):
        ej.Pendulum(length=2.0)
    with pytest.raises(ValueError, match=r"dynamics must provide f\(x, v\) and lipschitz"):
        build(dynamics=object())


@pytest.mark.parametrize(
    "kwargs,message",
    [
        (dict(T=0.0), r"T must be positive and finite"),
        (dict(T=-1.0), r"T must be positive and finite"),
        (dict(dt=0.0), r"dt must be positive and finite"),
        (dict(dt=-1e-3), r"dt must be positive and finite"),
        (dict(T=float("nan")), r"T must be positive and finite"),
        (dict(T=1e9), r"T / dt = 1000000000.0 / 0.001 is 1000000000000 steps, more than the 2147483647"),
        (dict(T=0.01, dt=0.02), r"dt = 0.02 is larger than T = 0.01"),
        (dict(method="rk5"), r"method='rk5' is not an option"),
        (dict(record_every=0), r"record_every must be a positive int"),
        (dict(record_every=2.5), r"record_every must be None or a positive int"),
        (dict(tol=-1.0), r"tol must be positive"),
        (dict(T="1"), r"T must be a number"),
        (dict(events="continuous"), r"events='continuous' is not an option"),
        (dict(events=None), r"events=None is not an option"),
        (dict(max_events_per_step=0), r"max_events_per_step must be a positive int, got 0"),
        (dict(max_events_per_step=True), r"max_events_per_step must be a positive int, got True"),
        (dict(max_events_per_step=2.0), r"max_events_per_step must be a positive int, got 2.0"),
    ],
)
def test_simulate_checks(kwargs, message):
    with pytest.raises(ValueError, match=message):
        ej.simulate(build(), ej.AdaptiveETM(), **{"T": 1.0, "dt": 1e-3, **kwargs})


def test_grid_results_carry_the_event_cap_fields():
    res = ej.simulate(build(), ej.AdaptiveETM(), T=0.01, dt=1e-3, max_events_per_step=4)
    assert res.zeno_suspected.dtype == bool and not bool(res.zeno_suspected)
    assert res.event_overflow.dtype == np.int32 and int(res.event_overflow) == 0


@pytest.mark.parametrize(
    "make,message",
    [
        (lambda: ej.AdaptiveETM(foo=1.0), r"AdaptiveETM has no option 'foo'; valid options are: absolute_floor_mu, absolute_floor_nu, alpha"),
        (lambda: ej.ConstantThresholdETM(form="absolute"), r"form = 'absolute' is not an option"),
        (lambda: ej.AdaptiveETM(gain_error="leader"), r"gain_error = 'leader' is not an option"),
        (lambda: ej.ConstantThresholdETM(rho=-0.1), r"ConstantThresholdETM.rho must be nonnegative"),
        (lambda: ej.ConstantThresholdETM(rho=[0.1, -0.1]), r"rho must be nonnegative"),
        (lambda: ej.AdaptiveETM(beta=0.0), r"AdaptiveETM.beta must be positive"),
        (lambda: ej.AdaptiveETM(c0=np.nan), r"AdaptiveETM.c0 has non-finite values"),
        (lambda: ej.Continuous(gain=-1.0), r"Continuous.gain must be positive"),
        (lambda: ej.OpenLoop(rho=0.1), r"OpenLoop has no option 'rho'"),
    ],
)
def test_mechanism_option_checks(make, message):
    with pytest.raises(ValueError, match=message):
        make()


def test_mechanism_shape_checks():
    with pytest.raises(ValueError, match=r"AdaptiveETM.xi has 6 values but the scenario has 3 agents"):
        ej.simulate(build(), ej.AdaptiveETM(xi=np.full(6, 0.4)), T=0.01, dt=1e-3)
    batched = build(x=np.zeros((4, 3)))
    with pytest.raises(ValueError, match=r"the scenario batch has 4 scenarios but the mechanism parameters have 2"):
        ej.simulate(batched, ej.ConstantThresholdETM(rho=[0.1, 0.2]), T=0.01, dt=1e-3)
    with pytest.raises(ValueError, match=r"parameter batch sizes differ: rho has 2, margin has 3"):
        ej.simulate(build(), ej.ConstantThresholdETM(rho=[0.1, 0.2], margin=[1.0, 2.0, 3.0]), T=0.01, dt=1e-3)
    with pytest.raises(ValueError, match=r"mechanism must be a Mechanism"):
        ej.simulate(build(), "adaptive", T=0.01, dt=1e-3)


def test_unknown_mechanism_kind():
    with pytest.raises(ValueError, match=r"unknown mechanism kind 'zhao'; known kinds: adaptive"):
        ej.mechanisms.get("zhao")


# -- property tests ------------------------------------------------------------------


@st.composite
def connected_graphs(draw, max_agents=9):
    """A random weighted connected graph: a random spanning tree plus random edges."""
    n = draw(st.integers(1, max_agents))
    weights = st.floats(0.05, 20.0, allow_nan=False)
    adj = np.zeros((n, n))
    order = draw(st.permutations(range(n)))
    for i in range(1, n):
        parent = order[draw(st.integers(0, i - 1))]
        adj[order[i], parent] = adj[parent, order[i]] = draw(weights)
    extra = draw(st.lists(st.tuples(st.integers(0, n - 1), st.integers(0, n - 1), weights), max_size=2 * n))
    for i, j, w in extra:
        if i != j:
            adj[i, j] = adj[j, i] = w
    lap = np.diag(adj.sum(1)) - adj
    pinning = np.zeros(n)
    informed = draw(st.lists(st.integers(0, n - 1), min_size=1, max_size=n))
    for i in informed:
        pinning[i] = draw(weights)
    return lap, pinning


def scenario_from(lap, pinning):
    n = lap.shape[0]
    return ej.Scenario.from_arrays(laplacian=lap, pinning=pinning, x=np.zeros(n), v=np.zeros(n),
                                   leader_x=0.0, leader_v=0.0)


@settings(max_examples=60, deadline=None)
@given(connected_graphs())
def test_random_valid_graphs_pass(graph):
    lap, pinning = graph
    sc = scenario_from(lap, pinning)
    assert sc.n_agents == lap.shape[0]
    # H = L + D is positive definite exactly when the checks pass.
    assert np.linalg.eigvalsh(lap + np.diag(pinning)).min() > 0


@settings(max_examples=80, deadline=None)
@given(connected_graphs(), st.sampled_from(["asymmetric", "positive", "rowsum", "disconnect",
                                            "uninformed", "negative_pin", "nonfinite"]),
       st.data())
def test_random_corruptions_fail(graph, corruption, data):
    lap, pinning = (a.copy() for a in graph)
    n = lap.shape[0]
    if n < 2 and corruption in ("asymmetric", "positive", "disconnect"):
        corruption = "rowsum"
    i = data.draw(st.integers(0, n - 1))
    j = data.draw(st.integers(0, n - 1).filter(lambda j: j != i)) if n > 1 else i
    if corruption == "asymmetric":
        lap[i, j] -= 0.5
        lap[i, i] += 0.5  # rows still sum to zero
        expected = "not symmetric"
    elif corruption == "positive":
        lap[i, j] = lap[j, i] = 0.7
        np.fill_diagonal(lap, 0.0)
        np.fill_diagonal(lap, -lap.sum(1))
        expected = "positive off-diagonal"
    elif corruption == "rowsum":
        lap[i, i] += 1.0
        expected = f"row {i + 1} of the laplacian sums to"
    elif corruption == "disconnect":
        lap[i, :] = 0.0
        lap[:, i] = 0.0
        np.fill_diagonal(lap, 0.0)
        np.fill_diagonal(lap, -lap.sum(1))
        expected = "not connected"
    elif corruption == "uninformed":
        pinning[:] = 0.0
        expected = "no follower is linked to the leader"
    elif corruption == "negative_pin":
        pinning[i] = -1.0
        expected = f"pinning weight of agent {i + 1} is negative"
    else:
        lap[i, j] = np.nan
        expected = "laplacian has non-finite entries"
    with pytest.raises(ValueError, match=expected):
        scenario_from(lap, pinning)


def test_float32_laplacians_from_jax_pass_the_row_sum_check():
    rng = np.random.default_rng(0)
    w = rng.uniform(1, 5, (40, 40))
    adj = np.triu(w, 1)
    adj = adj + adj.T
    adj = jnp.asarray(adj, jnp.float32)
    lap = jnp.diag(adj.sum(1)) - adj  # rows sum to zero only up to float32 rounding
    assert float(jnp.abs(lap.sum(1)).max()) > 0
    scenario_from(lap, np.r_[1.0, np.zeros(39)])


def test_whole_steps_has_one_tolerance_and_is_positive_int_refuses_booleans():
    from etc_jax.core.checks import STEP_RTOL, is_positive_int, whole_steps

    # 0.07 / 1e-3 is 70.00000000000001 in floating point: a whole 70 steps.
    steps, whole = whole_steps(0.07, 1e-3)
    assert steps == 70 and whole
    # 10.5 steps, and one part in 1e8 off (beyond STEP_RTOL = 1e-9): not whole.
    assert not whole_steps(0.0105, 1e-3)[1]
    assert not whole_steps(0.07 * (1 + 1e-8), 1e-3)[1] and STEP_RTOL == 1e-9
    # A float32 dwell time is 8 float32 epsilons from its float64 value at most.
    assert whole_steps(np.float32(0.007), 1e-3)[1]
    np.testing.assert_array_equal(whole_steps(np.array([0.0, 0.002, 0.0025]), 1e-3)[1], [True, True, False])
    assert [is_positive_int(v) for v in (1, np.int64(3), 0, -2, True, np.bool_(True), 2.0, "3")] == \
        [True, True, False, False, False, False, False, False]


def test_event_modes_are_objects_and_the_names_still_work():
    sc = ej.paper_scenario("G1", seed=0)
    rule = ej.ConstantThresholdETM(rho=0.1)
    by_object = ej.simulate(sc, rule, T=0.02, dt=0.01, events=ej.Located(max_per_step=4))
    by_name = ej.simulate(sc, rule, T=0.02, dt=0.01, events="located", max_events_per_step=4)
    np.testing.assert_array_equal(by_object.triggers, by_name.triggers)
    np.testing.assert_array_equal(by_object.final_error, by_name.final_error)
    with pytest.raises(ValueError, match=r"^Located.max_per_step must be a positive int, got True"):
        ej.Located(max_per_step=True)
    with pytest.raises(ValueError, match=r"^max_events_per_step is for events='located'"):
        ej.simulate(sc, rule, T=0.02, dt=0.01, events=ej.Grid(), max_events_per_step=4)
    with pytest.raises(ValueError, match=r"^events='exact' is not an option"):
        ej.simulate(sc, rule, T=0.02, dt=0.01, events="exact")
