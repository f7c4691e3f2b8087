"""The public diagnostics of the execution layer: `step_function` is the step that
`simulate` runs, `bind_batch` the binding it does first (cheap: N = 6, few steps)."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import etc_jax as ej


@pytest.mark.parametrize("mech", [ej.AdaptiveETM(), ej.ConstantThresholdETM(rho=0.1)], ids=["adaptive", "constant"])
def test_step_function_steps_as_simulate_does(mech):
    # Three steps by hand from the initial carry against a simulate over three grid steps.
    sc = ej.paper_scenario("G1", 0)
    dt = 1e-3
    dtype = sc.dtype
    step, carry = ej.step_function(sc, mech, np.asarray(dt, dtype), np.asarray(1e-2, dtype),
                                   np.asarray(1e6, dtype))
    step = jax.jit(step)
    for _ in range(3):
        carry, _ = step(carry)
    res = ej.simulate(sc, mech, T=3 * dt, dt=dt)
    np.testing.assert_allclose(np.asarray(carry.ode.x), np.asarray(res.final_state.x), rtol=1e-6, atol=1e-7)
    np.testing.assert_allclose(np.asarray(carry.ode.v), np.asarray(res.final_state.v), rtol=1e-6, atol=1e-7)
    assert int(carry.step) == 3


def test_step_function_refuses_a_batch():
    batch = ej.Scenario.from_arrays(**{k: np.stack([np.asarray(getattr(ej.paper_scenario("G1", s), k))
                                                    for s in (0, 1)])
                                       for k in ("laplacian", "pinning", "x", "v", "leader_x", "leader_v")})
    with pytest.raises(ValueError, match="without a batch axis"):
        ej.step_function(batch, ej.AdaptiveETM(), 1e-3)


def test_bind_batch_binds_each_scenario_as_bind_alone_does():
    # The spectral gain of the constant-threshold rule per scenario of a batch of two
    # graphs, against Mechanism.bind on each scenario alone.
    scenarios = [ej.paper_scenario(g, 0) for g in ("G1", "G2")]
    batch = ej.Scenario.from_arrays(**{k: np.stack([np.asarray(getattr(s, k)) for s in scenarios])
                                       for k in ("laplacian", "pinning", "x", "v", "leader_x", "leader_v")})
    mech = ej.ConstantThresholdETM(rho=0.1)
    bound = ej.bind_batch(batch, mech)
    for i, sc in enumerate(scenarios):
        alone = mech.prepared(sc.n_agents, sc.dtype, None).bind(sc)
        for a, b in zip(jax.tree_util.tree_leaves(alone), jax.tree_util.tree_leaves(bound)):
            np.testing.assert_allclose(np.asarray(b)[i], np.asarray(a), rtol=1e-6)
    assert jnp.asarray(jax.tree_util.tree_leaves(bound)[0]).shape[0] == 2
