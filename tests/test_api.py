"""The public API as the README shows it."""

import shutil
import textwrap
from pathlib import Path

import jax
import numpy as np
import pytest

import doc_blocks
import etc_jax as ej

ROOT = Path(__file__).resolve().parents[1]
README = ROOT / "README.md"


def test_documentation_examples_print_what_they_show(tmp_path, monkeypatch):
    """Every ```python block of README.md and docs/*.md runs as written, as a user runs
    it (float32, JAX's default), and prints what its ```text block shows
    (tests/doc_blocks.py). The blocks run in a folder holding what a clean clone has
    of results/default (its summary.csv and meta.json; runs.csv is not kept in git)."""
    shutil.copytree(ROOT / "results" / "default", tmp_path / "results" / "default",
                    ignore=shutil.ignore_patterns("runs.csv", "agents.csv", "chunks"))
    monkeypatch.chdir(tmp_path)
    found = [b for page in doc_blocks.pages(ROOT) for b in doc_blocks.blocks(page)]
    # (the tutorials' and other subfolder pages' blocks are tests/test_docs.py's)
    assert len(found) >= 5 and sum(b.shown is not None for b in found) >= 4
    for block in found:
        doc_blocks.check(block)  # every block that prints shows what it prints


def test_the_output_convention_compares_to_the_digits_shown(tmp_path):
    page = tmp_path / "page.md"
    page.write_text(textwrap.dedent("""\
        ```python
        print([1, 2], 0.123456, 150073)
        ```

        <!-- output: numbers 4: 2 digits -->
        ```text
        [1,  2] 0.1235 150073
        ```

        ```python
        x = 1
        ```
        """))
    (printing, quiet) = doc_blocks.blocks(page)
    assert printing.shown == "[1,  2] 0.1235 150073\n" and printing.rules == {4: 2} and quiet.shown is None
    assert doc_blocks.mismatch(doc_blocks.run(printing), printing.shown, printing.rules) is None
    # Half a unit of the last digit shown, counts exactly, words exactly.
    assert doc_blocks.mismatch("[1, 2] 0.12355 154999", printing.shown, printing.rules) is None
    assert "numbers differ" in doc_blocks.mismatch("[1, 2] 0.12356 150073", printing.shown, printing.rules)
    assert "numbers differ" in doc_blocks.mismatch("[1, 3] 0.1235 150073", printing.shown, printing.rules)
    assert "numbers differ" in doc_blocks.mismatch("[1, 2] 0.1235 155100", printing.shown, printing.rules)
    assert "text differs" in doc_blocks.mismatch("[1, 2] 0.1235 150073 True", printing.shown, printing.rules)
    assert doc_blocks.mismatch("[1, 2] 0.1235 0", printing.shown, {4: None}) is None
    assert doc_blocks.half_unit("1.25e-05") == pytest.approx(5e-8)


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


def test_requires_python_is_what_the_code_and_its_dependencies_need():
    # tomllib (sweep configs, two test files) came with Python 3.11, and the jax
    # releases the project allows require 3.11: the stated lower bound must say so,
    # here and in the README's install line.
    import importlib.metadata
    import sys
    import tomllib

    project = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]
    bound = project["requires-python"]
    assert bound.startswith(">=")
    lowest = tuple(int(p) for p in bound[2:].split("."))
    sources = [p for folder in ("etc_jax", "benchmarks", "tests") for p in (ROOT / folder).rglob("*.py")]
    if any("import tomllib" in p.read_text() for p in sources):
        assert lowest >= (3, 11), bound
    jax_needs = importlib.metadata.metadata("jax").get("Requires-Python")
    if jax_needs:
        assert lowest >= tuple(int(p) for p in jax_needs.lstrip(">=").split(".")), (bound, jax_needs)
    assert sys.version_info[:2] >= lowest
    assert f"Python >= {bound[2:]}" in README.read_text()
