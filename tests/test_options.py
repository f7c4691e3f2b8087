"""Execution options change how the program is built, never a result beyond rounding;
and the simulator's programs never take the batch-last evaluator's slow fallback."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import etc_jax as ej
from etc_jax.execution._batch_last import BatchLastFallback, vmap_last
from etc_jax.mechanisms import registry

T, DT = 1.0, 2e-3


def scenarios(n=16, seed=5, shared_graph=False):
    rng = np.random.default_rng(seed)
    graphs = [ej.paper_graph("G1" if i % 2 and not shared_graph else "G2") for i in range(n)]
    return ej.Scenario.from_arrays(
        laplacian=np.stack([g[0] for g in graphs]), pinning=np.stack([g[1] for g in graphs]),
        x=rng.uniform(-1, 1, (n, 6)), v=rng.uniform(-1, 1, (n, 6)),
        leader_x=rng.uniform(-1, 1, n), leader_v=rng.uniform(-1, 1, n))


SWITCHES = [
    dict(batch_last=False),
    dict(batch_last=False, vmap_written_out=False),
    dict(vector_math=False),
    dict(stage_loop=False),
    dict(stage_loop_max_agents=0),
    dict(trigger_ahead=False),
    dict(scan_unroll=3),
    dict(unroll_contraction=0),
]


@pytest.mark.parametrize("mechanism", [ej.AdaptiveETM(), ej.ConstantThresholdETM(rho=0.1)],
                         ids=["adaptive", "constant_threshold"])
def test_each_switch_changes_no_result_beyond_rounding(mechanism):
    sc = scenarios()
    run = lambda **kw: ej.simulate(sc, mechanism, T=T, dt=DT, devices=1, **kw)  # noqa: E731
    default = run()
    assert int(default.triggers.sum()) > 16 * 6  # events after t = 0, so counts can differ
    for switches in SWITCHES:
        other = run(options=ej.ExecutionOptions(**switches))
        np.testing.assert_array_equal(other.triggers, default.triggers, err_msg=str(switches))
        np.testing.assert_array_equal(other.resolution_limited, default.resolution_limited)
        np.testing.assert_array_equal(other.diverged, default.diverged)
        np.testing.assert_array_equal(other.min_inter_event, default.min_inter_event)
        for a, b in zip(jax.tree_util.tree_leaves(other.final_state), jax.tree_util.tree_leaves(default.final_state)):
            np.testing.assert_allclose(a, b, rtol=1e-10, atol=1e-12, err_msg=str(switches))
        np.testing.assert_allclose(other.control_energy, default.control_energy, rtol=1e-10)
        np.testing.assert_allclose(other.max_error, default.max_error, rtol=1e-10)


@pytest.mark.parametrize("mechanism", [ej.AdaptiveETM(), ej.ConstantThresholdETM(rho=0.1)],
                         ids=["adaptive", "constant_threshold"])
def test_switches_of_larger_networks_change_no_result_beyond_rounding(mechanism):
    # 40 agents, one Erdos-Renyi graph per scenario: the Laplacian product is the
    # blocked loop (blocks of 16, the last overlapping) and RK4's stages a loop;
    # against one reduction and straight-line stages.
    from etc_jax.problem import topologies

    n, b = 40, 6
    top = topologies.random_topologies(jax.random.split(jax.random.PRNGKey(3), b), "erdos_renyi", n, p=0.1,
                                       informed=4)
    rng = np.random.default_rng(2)
    sc = ej.Scenario.from_arrays(laplacian=np.asarray(top.laplacian), pinning=np.asarray(top.pinning),
                                 x=rng.uniform(-1, 1, (b, n)), v=rng.uniform(-1, 1, (b, n)),
                                 leader_x=np.zeros(b), leader_v=np.zeros(b))
    run = lambda **kw: ej.simulate(sc, mechanism, T=0.2, dt=5e-4, devices=1, **kw)  # noqa: E731
    default = run()
    assert int(default.triggers.sum()) > b * n and not default.diverged.any()
    # Both switches in one run (each run compiles a program of its own).
    other = run(options=ej.ExecutionOptions(product_loop=False, stage_loop=False))
    np.testing.assert_array_equal(other.triggers, default.triggers)
    for a, c in zip(jax.tree_util.tree_leaves(other.final_state), jax.tree_util.tree_leaves(default.final_state)):
        np.testing.assert_allclose(a, c, rtol=1e-10, atol=1e-12)


@pytest.mark.parametrize("method", ["rk4", "euler"])
@pytest.mark.parametrize("kind", sorted(registry()))
def test_the_simulators_programs_take_no_batch_last_fallback(kind, method):
    # strict_batch_last raises BatchLastFallback wherever a primitive has no
    # batch-last rule: a JAX upgrade that renames a primitive fails here instead of
    # silently running slower. Both a shared and a per-scenario graph, with and
    # without a recorded trajectory (the pendulum dynamics has a sin).
    # The fallback is found while tracing, so the programs are traced only
    # (`jax.eval_shape`), not compiled and run.
    strict = ej.ExecutionOptions(strict_batch_last=True)
    mech = registry()[kind]()
    for sc, record in ((scenarios(4), None), (scenarios(4, shared_graph=True), 7)):
        res = jax.eval_shape(lambda: ej.simulate(sc, mech, T=0.05, dt=1e-2, method=method, record_every=record,
                                                 options=strict, devices=1))
        assert res.triggers.shape == (4, 6)


def test_tracing_alone_finds_a_fallback(monkeypatch):
    # The control of the test above: without its rule for dot_general (the Laplacian
    # product), a traced-only simulation raises.
    from jax.extend.core import primitives

    from etc_jax.execution import _batch_last
    from etc_jax.simulation import simulator

    sc = scenarios(4)
    monkeypatch.delitem(_batch_last._RULES, primitives.dot_general_p)
    # The test above traced this program already (another T, the same program):
    # without its rule it must be traced again.
    simulator._run_batch.clear_cache()
    with pytest.raises(BatchLastFallback, match="dot_general"):
        jax.eval_shape(lambda: ej.simulate(sc, ej.AdaptiveETM(), T=0.07, dt=1e-2, devices=1,
                                           options=ej.ExecutionOptions(strict_batch_last=True)))


def test_strict_mode_names_the_primitive_that_falls_back():
    fun = lambda x: jnp.sort(x)  # noqa: E731  (sort has no batch-last rule)
    x = jnp.arange(12.0).reshape(3, 4)
    np.testing.assert_array_equal(vmap_last(fun, 4)(x), jax.vmap(fun, -1, -1)(x))
    with pytest.raises(BatchLastFallback, match="'sort'"):
        vmap_last(fun, 4, strict=True)(x)


def test_bad_options_are_a_clear_error():
    with pytest.raises(ValueError, match="ExecutionOptions.batch_last must be True or False"):
        ej.ExecutionOptions(batch_last=1)
    with pytest.raises(ValueError, match="ExecutionOptions.scan_unroll must be >= 1"):
        ej.ExecutionOptions(scan_unroll=0)
    with pytest.raises(ValueError, match="ExecutionOptions.located_queue must be >= 0, got -1"):
        ej.ExecutionOptions(located_queue=-1)
    with pytest.raises(ValueError, match="ExecutionOptions.located_queue must be an int, got 2.0"):
        ej.ExecutionOptions(located_queue=2.0)
    for name in ("located_queue", "located_small_queue"):
        with pytest.raises(ValueError, match=rf"ExecutionOptions.{name} must be 0 \(off\) or >= 2, got 1"):
            ej.ExecutionOptions(**{name: 1})
    with pytest.raises(ValueError, match="options must be an etc_jax.ExecutionOptions"):
        ej.simulate(ej.paper_scenario("G1", 0), ej.OpenLoop(), T=0.01, dt=1e-3, options={"batch_last": False})
