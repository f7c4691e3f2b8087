"""Edge-list scenarios (`Scenario.from_edges`): the same results as dense Laplacians
built by hand from the same edges, every mechanism; the input checks; the iterative
estimate of lambda_min(H + H^T) against eigvalsh."""

import dataclasses

import jax
import numpy as np
import pytest

import etc_jax as ej
from etc_jax.execution import _batch_last
from etc_jax.theory import _spectrum
from etc_jax.mechanisms import registry

T, DT = 0.5, 1e-3
GAIN = 2.0


def random_edges(rng, n, extra, directed=False):
    """A ring 0-1-...-(n-1)-0 plus `extra` distinct chords, shuffled; (E, 2), (E,)."""
    pairs = {(i, (i + 1) % n) for i in range(n)}
    while len(pairs) < n + extra:
        i, j = (int(a) for a in rng.choice(n, 2, replace=False))
        if directed or ((j, i) not in pairs):
            pairs.add((i, j))
    edges = np.array(sorted(pairs))[rng.permutation(len(pairs))]
    return edges, rng.uniform(0.5, 2.0, len(edges))


def dense_laplacian(n, edges, weights, directed=False):
    """The N x N Laplacian by hand: L_ij = -w for edge (i, j) (and L_ji if undirected)."""
    lap = np.zeros((n, n))
    for (i, j), w in zip(edges, weights):
        lap[i, j] -= w
        if not directed:
            lap[j, i] -= w
    lap -= np.diag(lap.sum(axis=1))
    return lap


def states(rng, b, n):
    return dict(x=rng.uniform(-1, 1, (b, n)), v=rng.uniform(-1, 1, (b, n)),
                leader_x=rng.uniform(-1, 1, b), leader_v=rng.uniform(-1, 1, b))


def pair(seed=0, n=7, b=3, extra=4, shared=False):
    """An edge-list batch and the same batch with dense Laplacians (B graphs of equal E)."""
    rng = np.random.default_rng(seed)
    graphs = [random_edges(rng, n, extra) for _ in range(1 if shared else b)]
    edges = np.stack([g[0] for g in graphs])
    weights = np.stack([g[1] for g in graphs])
    pinning = np.zeros((len(graphs), n))
    pinning[:, 0] = 1.5
    pinning[:, n // 2] = 0.7
    st = states(rng, b, n)
    laps = np.stack([dense_laplacian(n, e, w) for e, w in zip(edges, weights)])
    if shared:
        edges, weights, pinning, laps = edges[0], weights[0], pinning[0], laps[0]
    sparse = ej.Scenario.from_edges(edges=edges, weights=weights, pinning=pinning, **st)
    dense = ej.Scenario.from_arrays(laplacian=laps, pinning=pinning, **st)
    return sparse, dense


def mechanism(kind, gain=GAIN):
    cls = registry()[kind]
    fields = {f for f in cls.__dataclass_fields__}
    return cls(gain=gain) if "gain" in fields and gain is not None else cls()


def assert_same(a, b, rtol=1e-10):
    np.testing.assert_array_equal(np.asarray(a.triggers), np.asarray(b.triggers))
    for name in ("x", "v"):
        np.testing.assert_allclose(np.asarray(getattr(a.final_state, name)),
                                   np.asarray(getattr(b.final_state, name)), rtol=rtol, atol=rtol / 100)
    np.testing.assert_allclose(np.asarray(a.control_energy), np.asarray(b.control_energy), rtol=rtol)


def test_apply_laplacian_matches_hand_built_matrix():
    rng = np.random.default_rng(3)
    for directed in (False, True):
        n = 9
        edges, weights = random_edges(rng, n, 6, directed)
        lap = dense_laplacian(n, edges, weights, directed)
        pinning = np.eye(n)[0]
        sc = ej.Scenario.from_edges(edges=edges, weights=weights, pinning=pinning, x=np.zeros(n),
                                    v=np.zeros(n), leader_x=0.0, leader_v=0.0, directed=directed)
        own, received = rng.normal(size=n), rng.normal(size=n)
        np.testing.assert_allclose(sc.apply_laplacian(own), lap @ own, rtol=1e-13, atol=1e-13)
        expected = np.diag(lap) * own + (lap - np.diag(np.diag(lap))) @ received
        np.testing.assert_allclose(sc.apply_laplacian(own, received), expected, rtol=1e-13, atol=1e-13)
        np.testing.assert_allclose(sc.laplacian_diagonal, np.diag(lap), rtol=1e-15)
        np.testing.assert_allclose(sc.laplacian.dense(), lap, rtol=1e-15)


def test_dense_product_written_out_is_the_sum_in_index_order():
    # `Scenario.dense_product="sums"` (what the simulator uses under jax.vmap) against
    # a numpy loop over j in index order, bit for bit in float32, and within
    # rounding of the matrix product; also under jax.vmap and with received values.
    rng = np.random.default_rng(4)
    n = 7
    lap = rng.normal(size=(n, n)).astype(np.float32)
    own, received = rng.normal(size=(n, 3)).astype(np.float32), rng.normal(size=(n, 3)).astype(np.float32)
    sc = ej.Scenario(laplacian=jax.numpy.asarray(lap), pinning=np.zeros(n, np.float32), x=own[:, 0],
                     v=own[:, 1], leader_x=np.float32(0), leader_v=np.float32(0), dense_product="sums")

    def index_order(values):
        total = lap[:, 0, None] * values[None, 0] if values.ndim == 2 else lap[:, 0] * values[0]
        for j in range(1, n):
            total = total + (lap[:, j, None] * values[None, j] if values.ndim == 2 else lap[:, j] * values[j])
        return total

    for values in (own, own[:, 0]):
        got = np.asarray(sc.apply_laplacian(values))
        np.testing.assert_array_equal(got, index_order(values))
        np.testing.assert_allclose(got, lap.astype(np.float64) @ values, rtol=1e-5, atol=1e-5)
    batched = jax.vmap(lambda v: sc.apply_laplacian(v))(np.stack([own, 2 * own]))
    np.testing.assert_array_equal(np.asarray(batched[1]), index_order(2 * own))
    diagonal = np.diag(lap)[:, None]
    np.testing.assert_array_equal(np.asarray(sc.apply_laplacian(own, received)),
                                  diagonal * (own - received) + index_order(received))
    with pytest.raises(ValueError, match="dense_product must be 'matmul' or 'sums', got 'loop'"):
        dataclasses.replace(sc, dense_product="loop").apply_laplacian(own)


@pytest.mark.parametrize("kind", sorted(registry()))
def test_every_mechanism_matches_dense(kind):
    sparse, dense = pair(seed=1)
    mech = mechanism(kind)
    assert_same(ej.simulate(sparse, mech, T=T, dt=DT), ej.simulate(dense, mech, T=T, dt=DT))


def test_shared_graph_and_vmap_path_match_dense():
    sparse, dense = pair(seed=2, shared=True, b=4)
    mech = ej.AdaptiveETM()
    reference = ej.simulate(dense, mech, T=T, dt=DT)
    assert_same(ej.simulate(sparse, mech, T=T, dt=DT), reference)
    vmapped = ej.simulate(sparse, mech, T=T, dt=DT, options=ej.ExecutionOptions(batch_last=False))
    assert_same(vmapped, reference)


def test_batch_last_gather_rule_not_fallback():
    """The edge-list product goes through the evaluator's gather rule, not its
    generic jax.vmap fallback (strict mode raises on a fallback), with a shared graph
    and with one per scenario."""
    strict = ej.ExecutionOptions(strict_batch_last=True)
    for shared in (True, False):
        sparse, _ = pair(seed=4, shared=shared)
        for mech in (ej.ConstantThresholdETM(rho=0.1, gain=GAIN), ej.AdaptiveETM()):
            # Found while tracing: traced only (tests/test_options.py has the control).
            jax.eval_shape(lambda: ej.simulate(sparse, mech, T=0.01, dt=DT, options=strict))


def test_directed_matches_dense_matrix():
    """Directed edges (i receives from j) against the same asymmetric Laplacian given
    densely (`from_arrays(directed=True)`), including the weighted default gain."""
    rng = np.random.default_rng(5)
    n, b = 8, 3
    edges, weights = random_edges(rng, n, 5, directed=True)
    pinning = np.eye(n)[0] * 2.0
    st = states(rng, b, n)
    sparse = ej.Scenario.from_edges(edges=edges, weights=weights, pinning=pinning, directed=True, **st)
    lap = dense_laplacian(n, edges, weights, directed=True)
    dense = ej.Scenario.from_arrays(laplacian=lap, pinning=pinning, directed=True, **st)
    for mech in (ej.AdaptiveETM(), ej.ConstantThresholdETM(rho=0.1, gain=GAIN)):
        assert_same(ej.simulate(sparse, mech, T=T, dt=DT), ej.simulate(dense, mech, T=T, dt=DT))
    # The weighted default gain (H^T p = 1, lambda_min(P H + H^T P)); the states it
    # gives are not compared: on this graph gains 4e-12 apart move them by up to 1e-2.
    # Over T as above: the gain is a parameter of the compiled program (computed before
    # the run), so the programs of the loop above are reused rather than compiled again.
    mech = ej.ConstantThresholdETM(rho=0.1)
    a, d = (ej.simulate(sc, mech, T=T, dt=DT).gain for sc in (sparse, dense))
    assert np.all(np.asarray(a) >= np.asarray(d) * (1 - 1e-15))
    np.testing.assert_allclose(np.asarray(a), np.asarray(d), rtol=1e-6)


def test_default_gain_close_to_dense_and_not_above_sufficient():
    sparse, dense = pair(seed=6)
    mech = ej.ConstantThresholdETM(rho=0.1)
    a, b = ej.simulate(sparse, mech, T=T, dt=DT), ej.simulate(dense, mech, T=T, dt=DT)
    # The estimate of lambda_min is a lower bound: the gain is at least the dense one.
    assert np.all(np.asarray(a.gain) >= np.asarray(b.gain) * (1 - 1e-15))
    np.testing.assert_allclose(np.asarray(a.gain), np.asarray(b.gain), rtol=1e-9)
    # Gains ~1e-12 apart move the states by more than rounding over 500 steps.
    assert_same(a, b, rtol=1e-7)


@pytest.mark.parametrize("n, extra, directed", [(6, 3, False), (40, 30, False), (300, 600, False),
                                                 (30, 20, True)])
def test_lambda_min_estimate_against_eigvalsh(n, extra, directed):
    rng = np.random.default_rng(n)
    edges, weights = random_edges(rng, n, extra, directed)
    pinning = np.zeros(n)
    pinning[rng.choice(n, 2, replace=False)] = [1.0, 0.3]
    sc = ej.Scenario.from_edges(edges=edges, weights=weights, pinning=pinning, x=np.zeros(n),
                                v=np.zeros(n), leader_x=0.0, leader_v=0.0, directed=directed)
    h = dense_laplacian(n, edges, weights, directed) + np.diag(pinning)
    exact = np.linalg.eigvalsh(h + h.T)[0]
    lap = sc.laplacian
    estimate = _spectrum.lambda_min_sym(lap.neighbours, lap.weights, lap.diagonal, pinning, directed)
    assert estimate <= exact
    assert abs(estimate - exact) <= _spectrum.RTOL * abs(exact)


def test_lambda_min_estimate_nan_when_not_converged():
    n = 400  # a ring pinned at one agent: lambda_min ~ 1 / N^2, clustered spectrum
    edges = np.stack([np.arange(n), (np.arange(n) + 1) % n], axis=1)
    sc = ej.Scenario.from_edges(edges=edges, weights=np.ones(n), pinning=np.eye(n)[0], x=np.zeros(n),
                                v=np.zeros(n), leader_x=0.0, leader_v=0.0)
    lap = sc.laplacian
    value = _spectrum.lambda_min_sym(lap.neighbours, lap.weights, lap.diagonal, np.eye(n)[0],
                                     max_steps=20)
    assert np.isnan(value)


def _base():
    return dict(edges=[[0, 1], [1, 2]], weights=[1.0, 2.0], pinning=[1.0, 0.0, 0.0],
                x=[0.0, 0.0, 0.0], v=[0.0, 0.0, 0.0], leader_x=0.0, leader_v=0.0)


@pytest.mark.parametrize("change, message", [
    (dict(edges=[[0, 1], [1, 3]]), r"edges row 1 = \(1, 3\) names an agent outside 0..2"),
    (dict(edges=[[0, 1], [-1, 2]]), r"names an agent outside"),
    (dict(edges=[[0, 1], [2, 2]]), r"edges row 1 = \(2, 2\) is a self loop"),
    (dict(edges=[[0, 1], [1, 0]]), r"edges rows 0 and 1 are the same undirected edge"),
    (dict(edges=[[0.0, 1.0], [1.0, 2.0]]), r"edges must hold integer agent numbers"),
    (dict(edges=[0, 1]), r"edges must have shape \(E, 2\)"),
    (dict(weights=[1.0, 0.0]), r"weight of edges row 1 = \(1, 2\) is 0; edge weights must be positive"),
    (dict(weights=[1.0, np.nan]), r"weights has non-finite entries"),
    (dict(weights=[1.0]), r"weights has 1 entries but edges has 2 edges"),
    (dict(edges=[[0, 1], [0, 2]], weights=[1.0, 1.0], pinning=[1.0, 0.0, 0.0, 0.0],
          x=[0.0] * 4, v=[0.0] * 4), r"x has 4|not connected: agents \[3\]"),
    (dict(pinning=[0.0, 0.0, 0.0]), r"no follower is linked to the leader"),
    (dict(pinning=[1.0, -1.0, 0.0]), r"pinning weight of agent 1 \(numbered from 0\) is negative"),
    (dict(x=[0.0, 0.0]), r"x has 2 agents but pinning has 3"),
    (dict(edges=[[0, 1]], weights=[1.0]), r"not connected: agents \[2\] \(numbered from 0\)"),
])
def test_input_checks(change, message):
    with pytest.raises(ValueError, match=message):
        ej.Scenario.from_edges(**{**_base(), **change})


def test_input_checks_batched_and_directed():
    base = _base()
    edges = np.array([[[0, 1], [1, 2]], [[0, 1], [0, 1]]])
    with pytest.raises(ValueError, match=r"scenario 1: edges rows 0 and 1 are the same"):
        ej.Scenario.from_edges(**{**base, "edges": edges, "weights": [[1.0, 1.0], [1.0, 1.0]]})
    with pytest.raises(ValueError, match=r"batch sizes differ: edges has 2, x has 3"):
        ej.Scenario.from_edges(**{**base, "edges": np.array([[[0, 1], [1, 2]]] * 2),
                                  "x": np.zeros((3, 3))})
    # Directed: (1, 0) and (0, 1) are two edges; 2 receives from 1 but nobody from 2.
    ok = dict(base, edges=[[1, 0], [0, 1], [2, 1]], weights=[1.0, 1.0, 1.0], directed=True)
    ej.Scenario.from_edges(**ok)
    with pytest.raises(ValueError, match=r"agents \[2\] \(numbered from 0\) receive nothing"):
        ej.Scenario.from_edges(**dict(ok, edges=[[1, 0], [0, 1], [1, 2]]))


def test_with_edge_list_matches_dense_for_graphs_of_different_sizes():
    """Random graphs of unequal edge counts (a sweep's chunk), converted from dense."""
    rng = np.random.default_rng(7)
    n, b = 9, 3
    laps = np.stack([dense_laplacian(n, *random_edges(rng, n, extra)) for extra in (1, 4, 9)])
    pinning = np.zeros((b, n))
    pinning[:, 2] = 1.0
    dense = ej.Scenario.from_arrays(laplacian=laps, pinning=pinning, **states(rng, b, n))
    sparse = dense.with_edge_list(width=16)
    assert sparse.is_edge_list and sparse.laplacian.max_degree == 16
    np.testing.assert_allclose(sparse.laplacian.dense(), laps, rtol=1e-15)
    for mech in (ej.AdaptiveETM(), ej.DynamicETM(gain=GAIN)):
        assert_same(ej.simulate(sparse, mech, T=T, dt=DT), ej.simulate(dense, mech, T=T, dt=DT))


def test_sweep_uses_edge_lists_only_from_the_measured_size():
    from etc_jax.problem.topologies import EDGE_LIST_MIN_AGENTS, prefers_edge_list

    assert not prefers_edge_list(12, 3)  # small graphs stay dense
    assert not prefers_edge_list(50, 7)  # the Monte Carlo's largest small worlds too
    assert prefers_edge_list(EDGE_LIST_MIN_AGENTS, 6)
    assert not prefers_edge_list(50, 30)  # dense graphs stay dense


def test_sweep_slot_widths_round_up_by_at_most_half():
    from etc_jax.problem.topologies import edge_list_width

    assert [edge_list_width(d) for d in range(1, 14)] == [1, 2, 3, 4, 6, 6, 8, 8, 12, 12, 12, 12, 16]
    assert [edge_list_width(d) for d in (17, 24, 25, 33, 49)] == [24, 24, 32, 48, 64]
    assert all(d <= edge_list_width(d) <= max(1, 1.5 * d) for d in range(1, 5000))


def test_sweep_tables_with_edge_lists_equal_dense_ones(tmp_path, monkeypatch):
    """A sweep whose graphs are large enough for edge lists gives the tables the dense
    path gives: counts equal, continuous columns to rounding (float64; the spectral
    gain's iterative estimate is within RTOL of eigvalsh, and the states follow)."""
    import pandas as pd

    from etc_jax.problem import topologies
    from etc_jax.sweep import parse_config, run_sweep

    config = parse_config({
        "name": "sparse", "seed": 1, "replicates": 4, "T": 0.2, "dt": 0.01, "chunk": 64,
        "dtype": "float64",
        "topology": [{"family": "small_world", "agents": 32, "p": 0.1, "informed": 2}],
        "mechanism": [{"kind": "adaptive"}, {"kind": "constant_threshold", "rho": 0.1}],
    }, source="sparse.toml")
    from etc_jax.sweep import plan as plan_module

    seen = []
    original = plan_module.sample_parts

    def spy(*args, **kwargs):
        sc, info = original(*args, **kwargs)
        seen.append(sc.is_edge_list)
        return sc, info

    monkeypatch.setattr(plan_module, "sample_parts", spy)
    import etc_jax.sweep.runner as runner
    monkeypatch.setattr(runner, "sample_parts", spy)
    # Edge lists from 32 agents on (the default rule keeps graphs this small dense).
    monkeypatch.setattr(topologies, "EDGE_LIST_MIN_AGENTS", 32)
    run_sweep(config, tmp_path / "sparse", progress=False)
    assert seen and all(seen)
    monkeypatch.setattr(topologies, "EDGE_LIST_MIN_AGENTS", 10**9)
    # The dense run's tables only: the edge-list run above drew this config's figures.
    monkeypatch.setattr(runner, "write_figures_and_report", lambda *args, **kwargs: [])
    seen.clear()
    run_sweep(config, tmp_path / "dense", progress=False)
    assert seen and not any(seen)
    for name in ("runs", "agents"):
        a = pd.read_csv(tmp_path / "sparse" / f"{name}.csv")
        b = pd.read_csv(tmp_path / "dense" / f"{name}.csv")
        assert list(a.columns) == list(b.columns)
        for column in a.columns:
            if pd.api.types.is_float_dtype(a[column]):
                np.testing.assert_allclose(a[column], b[column], rtol=1e-6, atol=1e-9, err_msg=column)
            else:
                assert a[column].equals(b[column]), column


@pytest.mark.parametrize("operand_batched, indices_batched", [(True, False), (True, True), (False, True)])
def test_batch_last_gather_against_vmap(operand_batched, indices_batched):
    """The evaluator's gather rule against jax.vmap, for row and element gathers."""
    import jax

    rng = np.random.default_rng(8)
    size = 5
    for shape in ((7,), (7, 3)):
        operand = jax.numpy.asarray(rng.normal(size=shape + ((size,) if operand_batched else ())))
        indices = rng.integers(0, 7, (6, 2) + ((size,) if indices_batched else ())).astype(np.int32)
        fun = lambda a, i: a[i]  # noqa: E731
        got = _batch_last.vmap_last(fun, size, (operand_batched, indices_batched))(operand, indices)
        want = jax.vmap(fun, in_axes=(-1 if operand_batched else None, -1 if indices_batched else None),
                        out_axes=-1, axis_size=size)(operand, indices)
        np.testing.assert_array_equal(np.asarray(got), np.asarray(want))
