"""The public API as the README shows it."""

import re
import textwrap
from pathlib import Path

import jax
import numpy as np

import etc_jax as ej

README = Path(__file__).resolve().parents[1] / "README.md"


def python_blocks():
    """Every ```python block of the README (dedented: a block inside a list item is
    indented). A recipe that needs what a test cannot have (a batch cluster) is
    fenced ```py instead and is not run."""
    return [textwrap.dedent(b) for b in re.findall(r"```python\n(.*?)```", README.read_text(), flags=re.S)]


def test_readme_examples_run_as_written():
    blocks = python_blocks()
    assert blocks, "the README has no python example"
    for block in blocks:
        exec(compile(block, str(README), "exec"), {})


def test_dtype_follows_x64_mode():
    with jax.enable_x64(False):
        sc = ej.paper_scenario("G1", seed=0)
        res = ej.simulate(sc, ej.ConstantThresholdETM(rho=0.1), T=0.01, dt=1e-3)
        assert sc.x.dtype == np.float32 and res.final_error.dtype == np.float32
        assert res.triggers.dtype == np.int32
        x32 = np.asarray(sc.x)
    sc64 = ej.paper_scenario("G1", seed=0)
    res64 = ej.simulate(sc64, ej.ConstantThresholdETM(rho=0.1), T=0.01, dt=1e-3)
    assert sc64.x.dtype == np.float64 and res64.final_error.dtype == np.float64
    # One seed names the same initial state in both precisions.
    np.testing.assert_array_equal(np.asarray(sc64.x), x32.astype(np.float64))


def test_paper_scenario_draws_uniform_initial_states_from_the_seed():
    a, b, c = (ej.paper_scenario("G2", seed=s) for s in (0, 0, 1))
    np.testing.assert_array_equal(np.asarray(a.x), np.asarray(b.x))
    assert not np.allclose(np.asarray(a.x), np.asarray(c.x))
    for sc in (a, c):
        for leaf in (sc.x, sc.v, sc.leader_x, sc.leader_v):
            assert np.all(np.abs(np.asarray(leaf)) <= 1.0)
    np.testing.assert_array_equal(np.asarray(a.laplacian), ej.G2)
    assert ej.G2[4, 4] == 4.0 and ej.G2_PRINTED[4, 4] == 5.0


def test_registry_names_every_core_mechanism():
    kinds = ej.mechanisms.registry()
    for kind, cls in {"adaptive": ej.AdaptiveETM, "constant_threshold": ej.ConstantThresholdETM,
                      "continuous": ej.Continuous, "open_loop": ej.OpenLoop}.items():
        assert kinds[kind] is cls
        assert ej.mechanisms.get(kind) is cls


def test_other_dynamics_plug_in():
    # A pendulum with no gravity and no damping is a double integrator: under the
    # open loop x(T) = x0 + v0 T exactly (RK4 is exact on polynomials of degree <= 4).
    free = ej.Pendulum(g=0.0, k=0.0)
    L = np.array([[1.0, -1.0], [-1.0, 1.0]])
    sc = ej.Scenario.from_arrays(laplacian=L, pinning=[1.0, 0.0], x=[0.0, 1.0], v=[1.0, -2.0],
                                 leader_x=0.5, leader_v=0.25, dynamics=free)
    res = ej.simulate(sc, ej.OpenLoop(), T=2.0, dt=0.01)
    np.testing.assert_allclose(np.asarray(res.final_state.x), [2.0, -3.0], rtol=1e-12)
    np.testing.assert_allclose(float(res.final_state.leader_x), 1.0, rtol=1e-12)


def test_continuous_equals_rho_zero():
    sc = ej.paper_scenario("G1", seed=2)
    a = ej.simulate(sc, ej.Continuous(), T=0.5, dt=1e-3)
    b = ej.simulate(sc, ej.ConstantThresholdETM(rho=0.0), T=0.5, dt=1e-3)
    np.testing.assert_array_equal(np.asarray(a.triggers), np.asarray(b.triggers))
    np.testing.assert_allclose(np.asarray(a.final_state.x), np.asarray(b.final_state.x), rtol=1e-14)
