"""The located numba peer of `benchmarks/numba_located.py` against etc_jax's located
events and against the continuous-time reference (`located_reference.py`, scipy).

Two implementations of the same semantics, written separately: the same
broadcasts, agent by agent, and final states equal to rounding (float64). numba
is an optional extra (`bench`), so the file is skipped without it. The numba
kernels run serially here (`parallel=False`, the same scenario function and the
same bits, a third of the compile time), but for one check that the parallel
kernel gives them too. Compiling takes most of the file's time (numba's three
kernels and etc_jax's three located programs).
"""

import numpy as np
import pytest

pytest.importorskip("numba")

import etc_jax as ej  # noqa: E402
import located_reference as R  # noqa: E402
from benchmarks import numba_located  # noqa: E402
from reference import spectral_gain  # noqa: E402

T, DT = 0.3, 1e-3
EXPONENTIAL = dict(c0=0.01, c1=0.1, rate=0.5)
# (numba's rule, its params, etc_jax's rule)
RULES = {
    "adaptive": ("adaptive", None, ej.AdaptiveETM()),
    "exponential": ("exponential", EXPONENTIAL, ej.ExponentialETM(**EXPONENTIAL)),
    # rho = 0.05: the relative rule where it chatters (the perf table's setting)
    "constant_threshold": ("constant_threshold", dict(rho=0.05), ej.ConstantThresholdETM(rho=0.05)),
}


def _batch(size=4, seed=7):
    """G1 and G2 alternating, initial states uniform in [-1, 1] (the perf workload's
    kind), and last the paper's G2 example, seed 0, where the adaptive ETM's events
    accumulate near t = 0.0177 s (its Zeno case)."""
    rng = np.random.default_rng(seed)
    graphs = [ej.paper_graph(("G1", "G2")[i % 2]) for i in range(size - 1)]
    zeno = ej.paper_scenario("G2", 0)
    return dict(laplacian=np.stack([g[0] for g in graphs] + [np.asarray(zeno.laplacian)]),
                pinning=np.stack([g[1] for g in graphs] + [np.asarray(zeno.pinning)]),
                x=np.vstack([rng.uniform(-1, 1, (size - 1, 6)), np.asarray(zeno.x)]),
                v=np.vstack([rng.uniform(-1, 1, (size - 1, 6)), np.asarray(zeno.v)]),
                leader_x=np.append(rng.uniform(-1, 1, size - 1), float(zeno.leader_x)),
                leader_v=np.append(rng.uniform(-1, 1, size - 1), float(zeno.leader_v)))


@pytest.mark.parametrize("name", list(RULES))
def test_counts_and_states_equal_etc_jax(name):
    rule, params, mech = RULES[name]
    arrays = _batch()
    peer = numba_located.simulate(**arrays, rule=rule, T=T, dt=DT, params=params, parallel=False)
    ours = ej.simulate(ej.Scenario.from_arrays(**arrays), mech, T=T, dt=DT, events="located")
    counts = np.asarray(ours.triggers)
    # Events besides t = 0 in every scenario, and located instants (not only grid-step ends).
    assert (counts.sum(axis=1) > 6).all() and (peer["instants"] > 0).all()
    np.testing.assert_array_equal(peer["triggers"], counts)
    np.testing.assert_array_equal(peer["event_overflow"], np.asarray(ours.event_overflow))
    np.testing.assert_array_equal(peer["zeno_suspected"], np.asarray(ours.zeno_suspected))
    np.testing.assert_array_equal(peer["diverged"], np.asarray(ours.diverged))
    if name == "adaptive":  # the Zeno case reaches the cap, the others do not
        np.testing.assert_array_equal(peer["zeno_suspected"], [False, False, False, True])
    # Rounding, and one unpolished root: with loop kernels (as here) etc_jax's root
    # finder ended one of the exponential rule's brackets on the G2 example (step
    # 208) with E at its upper end -2.3e-19 for the agent that crosses, so that
    # event kept its root unpolished (1.8e-10 s off) and the states end 2.6e-11 from
    # the peer's; without loop kernels the polish is taken and they end 7e-16 apart.
    for ours_, peer_ in ((ours.final_state.x, peer["x"]), (ours.final_state.v, peer["v"]),
                         (ours.final_state.leader_x, peer["leader_x"])):
        np.testing.assert_allclose(peer_, np.asarray(ours_), rtol=0, atol=1e-9)
    np.testing.assert_allclose(peer["control_energy"], np.asarray(ours.control_energy), rtol=1e-10)
    if name == "adaptive":
        for ours_, peer_ in zip(ours.final_state.mechanism, peer["mechanism_state"]):
            np.testing.assert_allclose(peer_, np.asarray(ours_), rtol=0, atol=1e-10)


@pytest.mark.parametrize("name,graph,seed,T_ref", [
    ("exponential", "G1", 0, 0.5),
    ("constant_threshold", "G2", 0, 0.3),
    ("adaptive", "G1", 3, 0.6),
])
def test_counts_and_states_match_the_continuous_time_reference(name, graph, seed, T_ref):
    # The cases of tests/test_located.py whose reference is well conditioned (the
    # same events at two tolerances there); the relative rule at its rho = 0.5.
    sc = ej.paper_scenario(graph, seed)
    L, k = np.asarray(sc.laplacian), np.asarray(sc.pinning)
    x, v, x0, v0 = np.asarray(sc.x), np.asarray(sc.v), float(sc.leader_x), float(sc.leader_v)
    if name == "exponential":
        rule, params = R.exponential(L, k, spectral_gain(L, k), **EXPONENTIAL), EXPONENTIAL
    elif name == "constant_threshold":
        rule, params = R.constant_threshold(L, k, spectral_gain(L, k), 0.5), dict(rho=0.5)
    else:
        rule, params = R.adaptive(L, k), None
    ref = R.simulate(rule, x, v, x0, v0, T_ref)
    assert ref.complete and ref.counts.sum() > 6
    # As there: the adaptive ETM's fast initial transient wants a finer step for 1e-7.
    dt = 1.25e-4 if name == "adaptive" else 5e-4
    peer = numba_located.simulate(L, k, x, v, x0, v0, name, T=T_ref, dt=dt, params=params, parallel=False)
    np.testing.assert_array_equal(peer["triggers"][0], ref.counts)
    assert max(np.abs(peer["x"][0] - ref.y["x"]).max(), np.abs(peer["v"][0] - ref.y["v"]).max()) < 1e-7
    assert not peer["zeno_suspected"][0]


def test_the_parallel_kernel_gives_the_serial_bits():
    arrays = _batch(size=6, seed=3)
    a = numba_located.simulate(**arrays, rule="exponential", T=0.1, dt=DT, params=EXPONENTIAL)
    b = numba_located.simulate(**arrays, rule="exponential", T=0.1, dt=DT, params=EXPONENTIAL, parallel=False)
    for key in ("triggers", "x", "v", "control_energy", "instants", "root_iterations"):
        np.testing.assert_array_equal(a[key], b[key], err_msg=key)


@pytest.mark.parametrize("kwargs,message", [
    (dict(rule="bogus"), r"unknown rule 'bogus'"),
    (dict(rule="adaptive", T=-1.0), r"T and dt must be positive and finite"),
    (dict(rule="adaptive", max_events_per_step=0), r"max_events_per_step must be a positive integer, got 0"),
    (dict(rule="exponential", params=dict(rho=0.1)), r"unknown parameter 'rho' of rule 'exponential'"),
    (dict(rule="adaptive", laplacian=np.eye(5)), r"laplacian must have shape \(6, 6\) or \(1, 6, 6\)"),
])
def test_input_errors(kwargs, message):
    kwargs = {**_batch(size=1), "T": 0.1, **kwargs}
    with pytest.raises(ValueError, match=message):
        numba_located.simulate(**kwargs)
