"""The plain-numpy simulator of benchmarks/numpy_sim.py against etc_jax (float64).

Two implementations written separately from docs/model.md must agree: the same
broadcasts, agent by agent, and the same final states to rounding."""

import numpy as np
import pytest

import etc_jax as ej
from benchmarks import numpy_sim

T, DT = 1.0, 1e-3


def batch(n, seed, shared):
    rng = np.random.default_rng(seed)
    graphs = [ej.paper_graph("G1" if i % 2 == 0 else "G2") for i in range(n)]
    lap = graphs[0][0] if shared else np.stack([g[0] for g in graphs])
    pin = graphs[0][1] if shared else np.stack([g[1] for g in graphs])
    return dict(laplacian=lap, pinning=pin, x=rng.uniform(-1, 1, (n, 6)), v=rng.uniform(-1, 1, (n, 6)),
                leader_x=rng.uniform(-1, 1, n), leader_v=rng.uniform(-1, 1, n))


@pytest.mark.parametrize("shared", [False, True], ids=["per_scenario_graph", "shared_graph"])
@pytest.mark.parametrize("kind", ["adaptive", "constant_threshold"])
def test_numpy_matches_etc_jax(kind, shared):
    arrays = batch(8, seed=3, shared=shared)
    mech = ej.AdaptiveETM() if kind == "adaptive" else ej.ConstantThresholdETM(rho=0.1)
    lap = arrays["laplacian"]
    sc = ej.Scenario.from_arrays(**{**arrays, "laplacian": np.broadcast_to(lap, (8, 6, 6)),
                                    "pinning": np.broadcast_to(arrays["pinning"], (8, 6))})
    ours = ej.simulate(sc, mech, T=T, dt=DT)
    ref = numpy_sim.simulate(**arrays, mechanism=kind, T=T, dt=DT)
    assert np.asarray(ours.triggers).sum() > 8 * 6  # more than the t = 0 broadcasts
    np.testing.assert_array_equal(np.asarray(ours.triggers), ref["triggers"])
    np.testing.assert_array_equal(np.asarray(ours.resolution_limited), ref["resolution_limited"])
    np.testing.assert_array_equal(np.asarray(ours.diverged), ref["diverged"])
    for field in ("final_error", "max_error", "control_energy", "min_inter_event"):
        np.testing.assert_allclose(np.asarray(getattr(ours, field)), ref[field], rtol=1e-9, err_msg=field)
    np.testing.assert_allclose(np.asarray(ours.final_state.x), ref["x"], rtol=1e-9, atol=1e-12)
    np.testing.assert_allclose(np.asarray(ours.final_state.v), ref["v"], rtol=1e-9, atol=1e-12)


def test_numpy_euler_and_divergence_freezing():
    arrays = batch(4, seed=5, shared=False)
    # A huge rho-free gain is outside RK4/Euler stability: every scenario diverges.
    out = numpy_sim.simulate(**arrays, mechanism="constant_threshold", T=0.2, dt=DT, method="euler",
                             params=dict(margin=5e4))
    assert out["diverged"].all()
    assert np.isfinite(out["x"]).all() and np.isinf(out["final_error"]).all()
    sc = ej.Scenario.from_arrays(**arrays)
    ours = ej.simulate(sc, ej.ConstantThresholdETM(rho=0.1, margin=5e4), T=0.2, dt=DT, method="euler")
    np.testing.assert_array_equal(np.asarray(ours.triggers), out["triggers"])
    np.testing.assert_allclose(np.asarray(ours.final_state.x), out["x"], rtol=1e-9)
