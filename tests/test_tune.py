"""The smoothed simulator and the optax tuning job."""

import dataclasses
import tomllib

import jax
import numpy as np
import pytest

import etc_jax as ej
from etc_jax.simulation.smooth import smooth_rollout
from etc_jax.sweep import ConfigError, parse_config
from etc_jax.tune import Box, fit, load_tune_config, run_tuning


def prepared(mech, sc):
    return mech.prepared(sc.n_agents, sc.dtype, None)


@pytest.mark.parametrize("mech", [ej.ConstantThresholdETM(rho=0.1), ej.AdaptiveETM(), ej.Continuous()],
                         ids=["constant_threshold", "adaptive", "continuous"])
def test_cold_relaxation_is_the_exact_simulator(mech):
    # As the temperature goes to 0 the soft gate is the exact mask.
    sc = ej.paper_scenario("G1", seed=1)
    T, dt = 0.5, 1e-3
    exact = ej.simulate(sc, mech, T=T, dt=dt)
    soft = smooth_rollout(sc, prepared(mech, sc), dt, 1e-30, 0.25, 1e-2, n_steps=500)
    np.testing.assert_array_equal(np.asarray(soft.broadcasts), np.asarray(exact.triggers))
    np.testing.assert_allclose(float(soft.final_error), float(exact.final_error), rtol=1e-10)


def test_relaxation_gradient_matches_finite_differences():
    # The full gradient (frozen_gate=False) of the relaxation, over a short horizon,
    # against central differences.
    sc = ej.paper_scenario("G2", seed=2)

    def objective(rho, mu):
        mech = prepared(dataclasses.replace(ej.ConstantThresholdETM(), rho=rho, absolute_floor_mu=mu), sc)
        out = smooth_rollout(sc, mech, 1e-2, 1e-2, 0.05, 1e-3, n_steps=30, frozen_gate=False)
        return out.broadcasts.sum() + out.late_excess

    grad = jax.grad(objective, argnums=(0, 1))(0.3, 1e-3)
    for i, (rho, mu, h) in enumerate([(0.3, 1e-3, (1e-6, 0.0)), (0.3, 1e-3, (0.0, 1e-9))]):
        step = np.array(h)
        fd = (objective(rho + step[0], mu + step[1]) - objective(rho - step[0], mu - step[1])) / (2 * step[i])
        np.testing.assert_allclose(float(grad[i]), float(fd), rtol=1e-4)


def test_frozen_gate_gradient_of_the_count_is_the_direct_gate_sensitivity():
    # With the gate's state dependence cut, d(count)/d(rho) = sum_k dw_k/d(rho) at
    # the visited states, and dE/d(rho) = -(0.12 zx^2 + 0.18 zv^2) <= 0: negative.
    # (The count itself need not fall with rho over a short horizon: a higher
    # threshold lets errors grow, and the relaxation then fires more later.)
    sc = ej.paper_scenario("G1", seed=0)

    def soft_broadcasts(rho):
        mech = prepared(dataclasses.replace(ej.ConstantThresholdETM(), rho=rho), sc)
        return smooth_rollout(sc, mech, 1e-3, 1e-4, 1.0, 1e-2, n_steps=1000).broadcasts.sum()

    assert float(jax.grad(soft_broadcasts)(0.05)) < 0


@pytest.mark.parametrize("box,value", [(Box(0.0, 0.5), 0.2), (Box(1e-7, 1e-2, log=True), 3e-5)])
def test_box_round_trip(box, value):
    np.testing.assert_allclose(float(box.to_value(box.to_free(value))), value, rtol=1e-6)
    low, high = float(box.to_value(-50.0)), float(box.to_value(50.0))
    assert low < high
    np.testing.assert_allclose([low, high], [box.low, box.high], rtol=1e-12, atol=1e-15)


TUNE_TOML = """
name = "t"
seed = 0
replicates = 6
T = 0.3
dt = 0.01
[topology]
family = "ring"
agents = 4
[[mechanism]]
kind = "constant_threshold"
rho = 0.05
[tune]
parameters = { rho = [0.0, 0.5] }
target = 0.2
penalty = 1e-9
steps = 12
learning_rate = 0.3
temperature = [1e-2, 1e-4]
train_replicates = 4
"""


def write(tmp_path, text):
    path = tmp_path / "tune.toml"
    path.write_text(text)
    return path


@pytest.mark.parametrize(
    "old,new,message",
    [
        ("target = 0.2", "target = 0.5", r"tune.target = 0.5 must be below T = 0.3"),
        ("penalty = 1e-9", "penalty = 1e-9\nspeed = 1", r"tune.speed is not a known key"),
        ("parameters = { rho = [0.0, 0.5] }", "parameters = { form = [0.0, 1.0] }",
         r"tune.parameters.form is not a numeric parameter of ConstantThresholdETM"),
        ("parameters = { rho = [0.0, 0.5] }", "parameters = { rho = [-1.0, 0.5] }", r"rho must be nonnegative"),
        ("parameters = { rho = [0.0, 0.5] }", "parameters = { rho = { log = [0.0, 0.5] } }",
         r"needs a positive range on a log scale"),
        ("parameters = { rho = [0.0, 0.5] }", "parameters = {}", r"must name at least one parameter"),
        ("rho = 0.05", 'rho = { uniform = [0.0, 0.1] }', r"must have fixed values only"),
        ("temperature = [1e-2, 1e-4]", "temperature = [1e-2]", r"tune.temperature must be \[start, end\]"),
    ],
)
def test_tune_config_errors(tmp_path, old, new, message):
    assert old in TUNE_TOML
    with pytest.raises(ConfigError, match=message):
        load_tune_config(write(tmp_path, TUNE_TOML.replace(old, new)))


def test_tune_config_needs_a_tune_table(tmp_path):
    with pytest.raises(ConfigError, match=r"tune is required"):
        load_tune_config(write(tmp_path, TUNE_TOML.split("[tune]")[0]))


def test_with_no_penalty_the_optimiser_raises_the_threshold(tmp_path):
    config, settings = load_tune_config(write(tmp_path, TUNE_TOML))
    from etc_jax.sweep.plan import sample_scenarios

    scenarios, _ = sample_scenarios(config, config.topologies[0], 4, np.arange(4))
    tuned, history = fit(ej.ConstantThresholdETM(rho=0.05), scenarios, settings, T=0.3, dt=0.01, tol=1e-2)
    # The frozen-gate gradient of the count is negative in rho (see above), so with
    # no penalty Adam walks rho up at every iteration.
    rhos = [row["rho"] for row in history]
    assert np.all(np.diff(rhos) > 0)
    # The point kept broadcasts no more than the start, in the exact simulator.
    def broadcasts(rho):
        return int(ej.simulate(scenarios, ej.ConstantThresholdETM(rho=rho), T=0.3, dt=0.01).triggers.sum())
    assert broadcasts(tuned["rho"]) <= broadcasts(0.05)
    assert tuned["rho"] in rhos


def test_run_tuning_evaluates_defaults_and_tuned_on_fresh_replicates(tmp_path):
    config, settings = load_tune_config(write(tmp_path, TUNE_TOML))
    tuned, result = run_tuning(config, settings, tmp_path / "out", progress=False)
    assert set(result.runs["mechanism"]) == {"constant_threshold", "constant_threshold tuned"}
    assert sorted(result.runs["replicate"].unique()) == list(range(6))
    for name in ("history.csv", "tuned.toml", "tuning.json", "summary.csv"):
        assert (tmp_path / "out" / name).exists()
    # The tuned block can be pasted into a sweep config as it is.
    block = tomllib.loads((tmp_path / "out" / "tuned.toml").read_text())
    sweep = parse_config({"name": "x", "topology": {"family": "paper:G1"}, "mechanism": block["mechanism"]})
    assert sweep.mechanisms[0].fixed["rho"] == pytest.approx(tuned["rho"], rel=1e-5)
