"""Switching topologies against a numpy reference run graph by graph.

`run_segment` is a separate implementation of the grid semantics (constant
threshold and periodic rules with the baseline controller) for one fixed graph in
plain numpy; a switching run is checked against segments chained by hand: graph 1
for the dwell time, then graph 2 from the state at the switch (held values,
counts, time of the last broadcast kept), and so on. The random order is
reproduced from its documented derivation (scenario b's key fold_in(key, b), its
stream fold_in(., 2^31 - 1) with jax.random, then cycle c's words from the
documented integer hash in numpy, the graphs sorted by word); nothing of etc_jax
is used for it.
"""

import jax
import numpy as np
import pytest

import etc_jax as ej

G, LENGTH, DAMPING = 9.8, 4.0, 0.1
GAIN, RHO = 2.0, 0.1

# Four agents. Graph A: pairs {1, 2} and {3, 4}, leader pins agent 1; graph B: the
# path 2 - 3 - 4 (agent 1 alone), leader pins agent 4. Neither alone reaches every
# follower from the leader; their union does.
LA = np.array([[1.0, -1, 0, 0], [-1, 1, 0, 0], [0, 0, 2, -2], [0, 0, -2, 2]])
LB = np.array([[0.0, 0, 0, 0], [0, 1, -1, 0], [0, -1, 1.5, -0.5], [0, 0, -0.5, 0.5]])
KA, KB = np.array([1.0, 0, 0, 0]), np.array([0, 0, 0, 2.0])
# A third graph, a ring of all four (connected alone), for three-graph schedules.
LC = 2 * np.eye(4) - np.roll(np.eye(4), 1, axis=1) - np.roll(np.eye(4), -1, axis=1)
KC = np.array([0, 1.0, 0, 0])
X0 = np.array([0.4, -0.3, 0.6, 0.1])
V0 = np.array([0.0, 0.2, -0.1, 0.3])
DT = 1e-3


def pendulum(x, v):
    return -(G / LENGTH) * np.sin(x) - DAMPING * v


def start():
    """The reference's full state at t = 0 (before the broadcast at t = 0)."""
    return {"x": X0.copy(), "v": V0.copy(), "x0": 0.2, "v0": -0.1, "hx": X0.copy(), "hv": V0.copy(),
            "last": -np.ones(4, int), "triggers": np.zeros(4, int)}


def run_segment(L, k, s, first, steps, rule, period_steps=20):
    """Grid steps first .. first + steps - 1 on the fixed graph (L, k) from state s."""
    s = {name: np.copy(value) for name, value in s.items()}
    for step in range(first, first + steps):
        if rule == "periodic":
            fires = (step - s["last"]) >= period_steps
        else:
            zx = L @ s["hx"] + k * (s["hx"] - s["x0"])
            zv = L @ s["hv"] + k * (s["hv"] - s["v0"])
            fires = (s["hx"] - s["x"]) ** 2 + (s["hv"] - s["v"]) ** 2 >= RHO * (0.12 * zx**2 + 0.18 * zv**2)
        if step == 0:
            fires[:] = True
        s["hx"] = np.where(fires, s["x"], s["hx"])
        s["hv"] = np.where(fires, s["v"], s["hv"])
        s["last"] = np.where(fires, step, s["last"])
        s["triggers"] = s["triggers"] + fires
        hx, hv = s["hx"], s["hv"]

        def rhs(y):
            u = -GAIN * (L @ (hx + hv) + k * ((y["x"] - y["x0"]) + (y["v"] - y["v0"])))
            return {"x": y["v"], "v": pendulum(y["x"], y["v"]) + u, "x0": y["v0"],
                    "v0": pendulum(y["x0"], y["v0"])}

        y = {m: s[m] for m in ("x", "v", "x0", "v0")}
        k1 = rhs(y)
        k2 = rhs({m: y[m] + DT / 2 * k1[m] for m in y})
        k3 = rhs({m: y[m] + DT / 2 * k2[m] for m in y})
        k4 = rhs({m: y[m] + DT * k3[m] for m in y})
        s.update({m: y[m] + DT / 6 * (k1[m] + 2 * k2[m] + 2 * k3[m] + k4[m]) for m in y})
    return s


def run_schedule(graphs, schedule, dwell_steps, n_steps, rule):
    """Chain segments: dwell interval m on graphs[schedule[m]]."""
    s = start()
    for m, first in enumerate(range(0, n_steps, dwell_steps)):
        L, k = graphs[schedule[m]]
        s = run_segment(L, k, s, first, min(dwell_steps, n_steps - first), rule)
    return s


def mechanism(rule):
    if rule == "periodic":
        return ej.Periodic(period=20 * DT, gain=GAIN)
    return ej.ConstantThresholdETM(rho=RHO, gain=GAIN)


def switching(graphs, dwell, **kwargs):
    return ej.Scenario.from_arrays(laplacian=np.stack([g[0] for g in graphs]),
                                   pinning=np.stack([g[1] for g in graphs]), x=X0, v=V0, leader_x=0.2,
                                   leader_v=-0.1, dwell=dwell, **kwargs)


def compare(ours, ref, b=None):
    pick = (lambda a: np.asarray(a)) if b is None else (lambda a: np.asarray(a)[b])
    np.testing.assert_array_equal(pick(ours.triggers), ref["triggers"])
    np.testing.assert_allclose(pick(ours.final_state.x), ref["x"], rtol=1e-9, atol=1e-12)
    np.testing.assert_allclose(pick(ours.final_state.v), ref["v"], rtol=1e-9, atol=1e-12)


@pytest.mark.parametrize("rule", ["constant_threshold", "periodic"])
def test_two_graphs_equal_graph_one_then_graph_two_from_the_switch_state(rule):
    # 0.25 s on A, then 0.15 s on B (T = 0.4 ends inside B's first dwell interval).
    sc = switching([(LA, KA), (LB, KB)], dwell=0.25)
    ours = ej.simulate(sc, mechanism(rule), T=0.4, dt=DT)
    first = run_segment(LA, KA, start(), 0, 250, rule)
    ref = run_segment(LB, KB, first, 250, 150, rule)
    compare(ours, ref)
    # The same as one fixed graph would differ (the switch matters here).
    fixed = run_segment(LA, KA, start(), 0, 400, rule)
    assert not np.allclose(fixed["x"], ref["x"])


def test_cyclic_order_wraps_around():
    graphs = [(LA, KA), (LB, KB), (LC, KC)]
    sc = switching(graphs, dwell=0.05)
    ours = ej.simulate(sc, mechanism("constant_threshold"), T=0.4, dt=DT)
    ref = run_schedule(graphs, [0, 1, 2, 0, 1, 2, 0, 1], 50, 400, "constant_threshold")
    compare(ours, ref)


def mix32(x):
    """lowbias32, in numpy uint32 arithmetic (wrapping)."""
    x = np.asarray(x, np.uint32)
    x = x ^ (x >> np.uint32(16))
    x = (x * np.uint32(0x7FEB352D)).astype(np.uint32)
    x = x ^ (x >> np.uint32(15))
    x = (x * np.uint32(0x846CA68B)).astype(np.uint32)
    return x ^ (x >> np.uint32(16))


def documented_order(key, b, cycles, n_graphs):
    stream = jax.random.fold_in(jax.random.fold_in(key, b), 2**31 - 1)
    k0, k1 = np.asarray(jax.random.key_data(stream), np.uint32)
    j = np.arange(n_graphs, dtype=np.uint32)
    order = []
    with np.errstate(over="ignore"):
        for c in range(cycles):
            golden = (j * np.uint32(0x9E3779B9)).astype(np.uint32)
            words = mix32(mix32(mix32(np.uint32(c) ^ k0) ^ k1 ^ golden))
            order.extend(np.argsort(words, kind="stable").tolist())
    return order


def test_random_order_is_drawn_from_the_key_and_met_by_every_mechanism():
    graphs = [(LA, KA), (LB, KB), (LC, KC)]
    key = jax.random.key(7)
    sc = switching(graphs, dwell=0.04, order="random", key=key)
    schedule = documented_order(key, 0, 4, 3)
    assert schedule[:3] != [0, 1, 2] or schedule[3:6] != [0, 1, 2]  # not the cyclic order by chance
    for rule in ("constant_threshold", "periodic"):
        ours = ej.simulate(sc, mechanism(rule), T=0.4, dt=DT)
        compare(ours, run_schedule(graphs, schedule, 40, 400, rule))
    again = switching(graphs, dwell=0.04, order="random", key=key)
    np.testing.assert_array_equal(ej.simulate(again, mechanism("periodic"), T=0.4, dt=DT).final_state.x,
                                  ej.simulate(sc, mechanism("periodic"), T=0.4, dt=DT).final_state.x)


def test_a_batch_with_one_key_draws_per_scenario_and_edge_lists_agree():
    graphs = [(LA, KA), (LB, KB), (LC, KC)]
    key = jax.random.key(3)
    lap = np.broadcast_to(np.stack([g[0] for g in graphs]), (2, 3, 4, 4))
    pin = np.broadcast_to(np.stack([g[1] for g in graphs]), (2, 3, 4))
    sc = ej.Scenario.from_arrays(laplacian=lap, pinning=pin, x=np.stack([X0, X0]), v=V0, leader_x=0.2,
                                 leader_v=-0.1, dwell=0.05, order="random", key=key)
    mech = mechanism("constant_threshold")
    ours = ej.simulate(sc, mech, T=0.3, dt=DT)
    for b in range(2):
        compare(ours, run_schedule(graphs, documented_order(key, b, 2, 3), 50, 300, "constant_threshold"), b)
    sparse = ej.simulate(sc.with_edge_list(), mech, T=0.3, dt=DT)
    np.testing.assert_array_equal(sparse.triggers, ours.triggers)
    np.testing.assert_allclose(sparse.final_state.x, ours.final_state.x, rtol=1e-9, atol=1e-12)


def test_default_gain_is_the_largest_per_graph_gain_or_an_error():
    ring = [(LC, KC), (LC, np.array([0, 0, 1.0, 1.0]))]
    sc = switching(ring, dwell=0.1)
    res = ej.simulate(sc, ej.ConstantThresholdETM(rho=RHO), T=0.01, dt=DT)
    per_graph = [1.5 * 2 * (G / LENGTH) / np.linalg.eigvalsh(2 * (L + np.diag(k))).min() for L, k in ring]
    np.testing.assert_allclose(float(res.gain), max(per_graph), rtol=1e-12)
    # Graph A alone leaves agents 3 and 4 without the leader: no common gain.
    lone = switching([(LA, KA), (LB, KB)], dwell=0.1)
    with pytest.raises(ValueError, match=r"graph 0 alone does not reach agents \[3, 4\].*pass an explicit"):
        ej.simulate(lone, ej.ConstantThresholdETM(rho=RHO), T=0.01, dt=DT)


def test_union_must_reach_every_follower():
    # A and A with other weights: agents 3 and 4 never hear the leader.
    with pytest.raises(ValueError, match=r"union of the 2 graphs .*agents \[3, 4\] cannot be reached"):
        switching([(LA, KA), (0.5 * LA, KA)], dwell=0.1)
    digraph = np.array([[1.0, 0, -1], [-1, 1, 0], [0, 0, 0]])  # 1 <- 3, 2 <- 1, 3 hears no one
    with pytest.raises(ValueError, match=r"union of the 2 graphs .*agents \[3\] cannot be reached"):
        ej.Scenario.from_arrays(laplacian=np.stack([digraph, digraph]), pinning=np.zeros((2, 3)) + [1, 0, 0],
                                x=np.zeros(3), v=np.zeros(3), leader_x=0, leader_v=0, dwell=0.1,
                                directed=True)


@pytest.mark.parametrize("kwargs, message", [
    (dict(dwell=0.0), r"^dwell must be positive"),
    (dict(dwell=-1.0), r"^dwell must be positive"),
    (dict(dwell=0.1, order="shuffled"), r"^order='shuffled' is not an option"),
    (dict(dwell=0.1, order="random"), r"^key is required for order=\"random\""),
    (dict(dwell=0.1, key=jax.random.key(0)), r"^key is only used by order=\"random\""),
    (dict(dwell=[[0.1]]), r"^dwell must be a number or have shape \(B,\)"),
    (dict(dwell="0.1s"), r"^dwell must be numeric"),
])
def test_input_errors_name_the_argument(kwargs, message):
    with pytest.raises(ValueError, match=message):
        switching([(LA, KA), (LB, KB)], **kwargs)


def test_shape_and_graph_errors():
    with pytest.raises(ValueError, match=r"^laplacian of a switching scenario .* \(K, N, N\)"):
        ej.Scenario.from_arrays(laplacian=LA, pinning=KA, x=X0, v=V0, leader_x=0, leader_v=0, dwell=0.1)
    with pytest.raises(ValueError, match=r"^pinning of a switching scenario must have shape \(K, N\)"):
        ej.Scenario.from_arrays(laplacian=np.stack([LA, LB]), pinning=KA, x=X0, v=V0, leader_x=0,
                                leader_v=0, dwell=0.1)
    bad = LB.copy()
    bad[1, 2] = bad[2, 1] = 0.5
    with pytest.raises(ValueError, match=r"^graph 1: laplacian has a positive off-diagonal entry \(2, 3\)"):
        switching([(LA, KA), (bad, KB)], dwell=0.1)
    with pytest.raises(ValueError, match=r"^order and key are for a switching scenario"):
        ej.Scenario.from_arrays(laplacian=LA, pinning=KA, x=X0, v=V0, leader_x=0, leader_v=0, order="random")


def test_dwell_must_be_a_multiple_of_dt():
    sc = switching([(LA, KA), (LB, KB)], dwell=0.0105)
    with pytest.raises(ValueError, match=r"^dwell = 0.0105 is not a positive multiple of dt = 0.001"):
        ej.simulate(sc, mechanism("periodic"), T=0.1, dt=DT)
    with pytest.raises(ValueError, match=r"^dwell = 0.0005 is not a positive multiple"):
        ej.simulate(switching([(LA, KA), (LB, KB)], dwell=0.0005), mechanism("periodic"), T=0.1, dt=DT)


# -- sweeps: [topology] switching = {graphs, dwell, order} ---------------------------------------------

SWEEP = {
    "name": "switching", "seed": 5, "replicates": 3, "T": 0.2, "dt": 0.01,
    "topology": [
        {"family": "erdos_renyi", "agents": 5, "p": 0.4, "informed": 2},
        {"family": "erdos_renyi", "agents": 5, "p": 0.4, "informed": 2,
         "switching": {"graphs": 3, "dwell": 0.05, "order": "random"}},
    ],
    "mechanism": [{"kind": "constant_threshold", "rho": 0.1}],
}


def sweep_config(**topology):
    from etc_jax.sweep import parse_config

    blocks = [SWEEP["topology"][0], {**SWEEP["topology"][1], **topology}]
    return parse_config({**SWEEP, "topology": blocks}, source="sw.toml")


@pytest.mark.parametrize("switching, message", [
    ({"graphs": 1, "dwell": 0.05}, r"sw.toml: topology\[1\].switching.graphs must be at least 2"),
    ({"dwell": 0.05}, r"topology\[1\].switching.graphs is required"),
    ({"graphs": 2}, r"topology\[1\].switching.dwell is required"),
    ({"graphs": 2, "dwell": -0.1}, r"topology\[1\].switching.dwell must be positive"),
    ({"graphs": 2, "dwell": 0.015}, r"topology\[1\].switching.dwell = 0.015 is not a multiple of dt = 0.01"),
    ({"graphs": 2, "dwell": 0.05, "order": "shuffled"}, r"topology\[1\].switching.order must be one of"),
    ({"graphs": 2, "dwell": 0.05, "period": 1}, r"topology\[1\].switching.period is not a known key"),
    (3, r"topology\[1\].switching must be a table"),
])
def test_config_errors_name_the_key(switching, message):
    from etc_jax.sweep import ConfigError

    with pytest.raises(ConfigError, match=message):
        sweep_config(switching=switching)
    with pytest.raises(ConfigError, match=r"topology\[1\].switching draws K graphs of a random family"):
        sweep_config(family="paper:G1", agents=6, switching={"graphs": 2, "dwell": 0.05})


def test_sweep_graphs_are_drawn_per_replicate_with_common_random_numbers():
    from etc_jax.sweep.plan import replicate_keys, sample_scenarios

    config = sweep_config()
    static, switching = config.topologies
    assert switching.name() == "erdos_renyi(p=0.4,switching=3x0.05s random)"
    replicates = np.arange(3)
    fixed, _ = sample_scenarios(config, static, 5, replicates)
    sc, info = sample_scenarios(config, switching, 5, replicates)
    assert sc.switching.n_graphs == 3
    # Graph 0 is the graph the fixed block draws for the same replicate; the others differ.
    np.testing.assert_array_equal(sc.switching.laplacians[0], fixed.laplacian)
    assert not np.array_equal(sc.switching.laplacians[1], sc.switching.laplacians[0])
    np.testing.assert_array_equal(sc.x, fixed.x)
    # The order's key: the replicate's stream 6, then the documented switching stream.
    keys = replicate_keys(5, replicates, 6)
    for b in range(3):
        expected = jax.random.key_data(jax.random.fold_in(keys[b], 2**31 - 1))
        np.testing.assert_array_equal(sc.switching.key[b], expected)
    np.testing.assert_array_equal(info["switching"]["switching_dwell"], [0.05] * 3)
    again, _ = sample_scenarios(config, switching, 5, np.array([2]))
    np.testing.assert_array_equal(again.switching.laplacians[2][0], sc.switching.laplacians[2][2])


def test_sweep_tables_carry_the_switching_columns(tmp_path, no_sweep_figures):
    from etc_jax.sweep import run_sweep

    sweep = run_sweep(sweep_config(), out_dir=tmp_path, progress=False)
    runs = sweep.runs
    fixed = runs["topology"] == "erdos_renyi(p=0.4)"
    assert runs.loc[fixed, "switching_graphs"].isna().all()
    assert (runs.loc[~fixed, "switching_graphs"] == 3).all()
    np.testing.assert_allclose(runs.loc[~fixed, "switching_dwell"], 0.05)
    assert {"switching_graphs", "switching_dwell"} <= set(sweep.summary.columns)


@pytest.mark.parametrize("order", ["cyclic", "random"])
def test_switching_stays_in_the_batch_last_evaluator(order):
    # strict_batch_last raises where a primitive would fall back to jax.vmap: choosing
    # the active graph (and the random order's words) is masks and integer arithmetic.
    strict = ej.ExecutionOptions(strict_batch_last=True)
    key = jax.random.key(2) if order == "random" else None
    sc = switching([(LA, KA), (LB, KB), (LC, KC)], dwell=0.01, order=order, key=key)
    for mech in (mechanism("constant_threshold"), ej.AdaptiveETM()):
        # Found while tracing: traced only (tests/test_options.py has the control).
        jax.eval_shape(lambda: ej.simulate(sc, mech, T=0.03, dt=DT, options=strict))


# -- Located events on a switching scenario ------------------------------------------

LD = 4 * np.eye(4) - np.ones((4, 4))  # the complete graph, connected alone like the ring C
KD = np.array([1.0, 0, 0, 0])


def fixed(L, k, x, v, leader_x, leader_v):
    return ej.Scenario.from_arrays(laplacian=L, pinning=k, x=x, v=v, leader_x=leader_x, leader_v=leader_v)


def test_located_events_use_the_active_graph():
    """Continuous communication in located mode is the plain ODE, which has no memory
    besides the state: the schedule C then D equals C for a dwell, then D from the
    switch state. A threshold rule on the schedule equals graph C alone until the
    switch and not after it."""
    sc = switching([(LC, KC), (LD, KD)], dwell=0.25, order="cyclic")
    located = dict(dt=DT, events="located")
    both = ej.simulate(sc, ej.Continuous(gain=GAIN), T=0.5, **located).final_state
    first = ej.simulate(fixed(LC, KC, X0, V0, 0.2, -0.1), ej.Continuous(gain=GAIN), T=0.25, **located).final_state
    second = ej.simulate(fixed(LD, KD, first.x, first.v, first.leader_x, first.leader_v), ej.Continuous(gain=GAIN),
                         T=0.25, **located).final_state
    np.testing.assert_allclose(both.x, second.x, rtol=0, atol=1e-12)
    np.testing.assert_allclose(both.v, second.v, rtol=0, atol=1e-12)

    # One run each, sampled at the switch (t = 0.25) and at the end: one compiled
    # program per scenario layout.
    rule = ej.ConstantThresholdETM(rho=RHO, gain=GAIN)
    only_c = fixed(LC, KC, X0, V0, 0.2, -0.1)
    steps = round(0.25 / DT)
    run, ref = (ej.simulate(s, rule, T=0.5, record_every=steps, **located).trajectory for s in (sc, only_c))
    np.testing.assert_array_equal(run.broadcasts[1], ref.broadcasts[1])  # broadcasts in (0, 0.25]
    assert run.broadcasts[1].sum() > 0
    np.testing.assert_allclose(run.x[1], ref.x[1], rtol=0, atol=1e-14)
    assert np.max(np.abs(run.x[2] - ref.x[2])) > 1e-3
