"""The extension contract: every registered mechanism, and rules, dynamics and
topologies defined outside the package (tests/plugins, named by import path),
bind under jit, batch like a loop, take a grid axis and run in a sweep; the
README's own-mechanism example as written, against a hand-computed first steps;
and every error a user's class or plugin path can cause."""

import dataclasses
import textwrap
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import etc_jax as ej
from etc_jax.mechanisms import BaselineControlled, measurement_error, sampled_errors
from etc_jax.sweep import ConfigError, parse_config, run_sweep
from etc_jax.sweep.runner import config_hash, resume_key

import reference as ref
from test_hand_steps import DT, K, L, V, V0, X, X0, run_reference, scenario

BUILT_IN = sorted(ej.mechanisms.registry())
PLUGIN = "plugins.relative_position:RelativePosition"
KINDS = BUILT_IN + [PLUGIN]


# The README's example, exactly as written there (and as in tests/plugins).
class RelativePosition(BaselineControlled):
    kind = "relative_position"
    sigma: Any = 0.05
    def trigger_function(self, sc, s, since):
        zx, _ = sampled_errors(sc, s)
        return measurement_error(s) - self.sigma * zx**2


def grid_axis(cls):
    """A positive float parameter of `cls` (its own first), or None if it has none."""
    fields = [f for f in dataclasses.fields(cls)
              if not f.metadata.get("static") and isinstance(f.default, float) and f.default > 0]
    own = [f for f in fields if f.name in cls.__dict__.get("__annotations__", {})]
    return (own or fields or [None])[0]


def three_scenarios():
    scs = [ej.paper_scenario("G1", seed=s) for s in range(3)]
    return scs, jax.tree_util.tree_map(lambda *a: np.stack(a), *scs)


# -- the contract, for every mechanism ------------------------------------------------


@pytest.mark.parametrize("kind", KINDS)
def test_binds_under_jit_and_answers_with_agent_shapes(kind):
    cls = ej.mechanisms.get(kind)
    assert issubclass(cls, ej.Mechanism)
    sc = ej.paper_scenario("G1", seed=0)
    mech = cls().prepared(sc.n_agents, sc.dtype, None)

    @jax.jit
    def first(sc, mech):
        bound = mech.bind(sc)
        held = bound.broadcast(sc.x, sc.v)
        s = ej.mechanisms.Snapshot(0.0, sc.x, sc.v, sc.leader_x, sc.leader_v, held, bound.init(sc), DT)
        u, _ = bound.derivatives(sc, s)
        return bound, bound.trigger_function(sc, s, jnp.zeros(sc.n_agents)), u

    bound, trigger, u = first(sc, mech)
    assert type(bound) is cls
    assert trigger.shape == (sc.n_agents,) and u.shape == (sc.n_agents,)
    assert np.all(np.isfinite(np.asarray(u)))


@pytest.mark.parametrize("kind", KINDS)
def test_batch_equals_loop(kind):
    cls = ej.mechanisms.get(kind)
    singles, batch = three_scenarios()
    res = ej.simulate(batch, cls(), T=0.1, dt=DT)
    for b, sc in enumerate(singles):
        one = ej.simulate(sc, cls(), T=0.1, dt=DT)
        np.testing.assert_array_equal(np.asarray(res.triggers[b]), np.asarray(one.triggers))
        np.testing.assert_allclose(np.asarray(res.final_state.x[b]), np.asarray(one.final_state.x),
                                   rtol=1e-10, atol=1e-12)


@pytest.mark.parametrize("kind", KINDS)
def test_a_parameter_grid_axis_is_a_batch_of_single_runs(kind):
    cls = ej.mechanisms.get(kind)
    axis = grid_axis(cls)
    if axis is None:
        assert not [f for f in dataclasses.fields(cls) if not f.metadata.get("static")]
        return  # nothing numeric to grid over (the open loop)
    values = [axis.default, 2 * axis.default]
    sc = ej.paper_scenario("G1", seed=1)
    grid = ej.simulate(sc, cls(**{axis.name: values}), T=0.1, dt=DT)
    for i, value in enumerate(values):
        one = ej.simulate(sc, cls(**{axis.name: value}), T=0.1, dt=DT)
        np.testing.assert_array_equal(np.asarray(grid.triggers[i]), np.asarray(one.triggers))
        np.testing.assert_allclose(np.asarray(grid.final_state.x[i]), np.asarray(one.final_state.x),
                                   rtol=1e-10, atol=1e-12)


@pytest.mark.parametrize("kind", KINDS)
def test_sweep_round_trip(kind, tmp_path, request):
    if kind != KINDS[0]:
        # Tables only; the first kind's run draws the figures and REPORT.md.
        request.getfixturevalue("no_sweep_figures")
    cls = ej.mechanisms.get(kind)
    axis = grid_axis(cls)
    block = {"kind": kind}
    if axis is not None:
        block["grid"] = {axis.name: [axis.default, 2 * axis.default]}
    config = parse_config({"name": "contract", "seed": 1, "replicates": 2, "T": 0.2, "dt": 0.01,
                           "topology": {"family": "paper:G1"}, "mechanism": [block]},
                          source="contract.toml")
    result = run_sweep(config, tmp_path, progress=False)
    points = 1 if axis is None else 2
    runs = result.runs
    assert len(runs) == points * 2 and len(result.summary) == points
    assert (runs["kind"] == kind).all()
    if cls.initial_broadcast:
        assert (runs["triggers_total"] >= 6).all()
    # Replicate 0 at the first grid point is a direct simulation of that scenario.
    key = jax.random.fold_in(jax.random.fold_in(jax.random.key(1), 0), 1)
    with jax.enable_x64(False):
        x, v, x0, v0 = ej.draw_initial_state(key, 6)
        lap, pin = ej.paper_graph("G1")
        sc = ej.Scenario.from_arrays(laplacian=lap, pinning=pin, x=np.asarray(x), v=np.asarray(v),
                                     leader_x=float(x0), leader_v=float(v0))
        direct = ej.simulate(sc, cls(), T=0.2, dt=0.01)
    row = runs[runs["replicate"] == 0].iloc[0]
    assert row["triggers_total"] == int(direct.triggers.sum())
    np.testing.assert_allclose(row["final_error"], float(direct.final_error), rtol=1e-5)


# -- the README's example --------------------------------------------------------------


@pytest.mark.parametrize("sigma", [None, 1e-3])
@pytest.mark.parametrize("cls", [RelativePosition, PLUGIN], ids=["as_written", "by_import_path"])
def test_relative_position_first_steps_by_hand(cls, sigma):
    cls = ej.mechanisms.get(cls) if isinstance(cls, str) else cls
    mech = cls() if sigma is None else cls(sigma=sigma)
    sigma = 0.05 if sigma is None else sigma  # the example's default
    a = ref.spectral_gain(L, K)
    y = {"x": X, "v": V, "x0": X0, "v0": V0, "energy": 0.0}

    def fires(z, h):
        zx = L @ h["x"] + K * (h["x"] - z["x0"])
        return (h["x"] - z["x"]) ** 2 + (h["v"] - z["v"]) ** 2 >= sigma * zx**2

    steps = 5
    expected, counts = run_reference(lambda z, h: ref.baseline_rhs(L, K, a, z, h), fires, y,
                                     lambda z: {"x": z["x"], "v": z["v"]}, steps, ref.rk4)
    res = ej.simulate(scenario(), mech, T=steps * DT, dt=DT)
    np.testing.assert_array_equal(np.asarray(res.triggers), counts)
    assert counts.sum() > 3, "the case should fire after t = 0"
    for name in ("x", "v"):
        np.testing.assert_allclose(np.asarray(getattr(res.final_state, name)), expected[name],
                                   rtol=1e-12, atol=1e-14, err_msg=name)
    np.testing.assert_allclose(float(res.control_energy), expected["energy"], rtol=1e-12)
    np.testing.assert_allclose(float(res.gain), a, rtol=1e-12)


def test_inherited_fields_are_declared_once():
    for cls in (ej.ConstantThresholdETM, ej.Continuous, ej.DynamicETM, ej.ExponentialETM, ej.Periodic):
        assert "gain" not in cls.__dict__.get("__annotations__", {})
        assert cls().margin == ej.mechanisms.GAIN_MARGIN and cls().gain is None
    for cls in (ej.AdaptiveETM, ej.AdaptiveLocalETM, ej.ConstantThresholdETM):
        assert "absolute_floor_mu" not in cls.__dict__.get("__annotations__", {})
    assert "alpha" not in ej.AdaptiveETM.__dict__.get("__annotations__", {})
    assert RelativePosition().margin == ej.mechanisms.GAIN_MARGIN


# -- plugins in a sweep: mechanism, dynamics and topology outside the package ---------


PLUGIN_CONFIG = {
    "name": "plugins", "seed": 2, "replicates": 2, "T": 0.2, "dt": 0.01,
    "topology": [{"family": "plugins.models:complete_minus_one", "agents": 4, "informed": 1}],
    "dynamics": {"model": "plugins.models:Spring", "stiffness": {"uniform": [1.0, 3.0]}},
    "mechanism": [{"kind": PLUGIN, "grid": {"sigma": [0.05, 0.2]}}, {"kind": "adaptive"}],
}


def test_a_sweep_of_plugins_runs_and_reports_final_metrics(tmp_path):
    config = parse_config(PLUGIN_CONFIG, source="plugins.toml")
    result = run_sweep(config, tmp_path, progress=False)
    runs, agents = result.runs, result.agents
    assert len(runs) == 3 * 2
    assert (runs["topology"] == "plugins.models:complete_minus_one").all()
    assert (runs["edges"] == 6 - 2).all()  # K4 less two edges of one agent
    assert runs["dynamics_stiffness"].between(1.0, 3.0).all()
    # The spectral gain 1.5 * 2 rho_f / lambda_min(H + H^T), H symmetric, with the
    # plugin's Lipschitz constant rho_f = the drawn stiffness.
    mine = runs[runs["kind"] == PLUGIN]
    np.testing.assert_allclose(mine["gain"], 1.5 * mine["dynamics_stiffness"] / mine["lambda_min_H"],
                               rtol=1e-5)
    # final_metrics: the adaptive ETM's final c and d, per run and per agent.
    adaptive = runs[runs["kind"] == "adaptive"]
    per_agent = agents[agents["mechanism"] == "adaptive"].groupby("replicate")["final_c"]
    np.testing.assert_allclose(adaptive["final_c_mean"], per_agent.mean().to_numpy(), rtol=1e-6)
    np.testing.assert_allclose(adaptive["final_c_max"], per_agent.max().to_numpy(), rtol=1e-6)
    assert adaptive["final_d_min"].notna().all() and mine["final_c_mean"].isna().all()


def test_the_resume_hash_covers_each_plugin_source(tmp_path, monkeypatch):
    monkeypatch.syspath_prepend(str(tmp_path))
    source = tmp_path / "hashed_rule.py"
    rule = textwrap.dedent('''
        from typing import Any
        from etc_jax.mechanisms import BaselineControlled, measurement_error

        class HashedRule(BaselineControlled):
            kind = "hashed_rule"
            level: Any = {level}
            def trigger_function(self, sc, s, since):
                return measurement_error(s) - self.level
    ''')
    source.write_text(rule.format(level=0.1))
    config = parse_config({"name": "h", "topology": {"family": "paper:G1"},
                           "mechanism": [{"kind": "hashed_rule:HashedRule"}]}, source="h.toml")
    before, own = resume_key(config), config_hash(config)
    assert resume_key(config) == before
    source.write_text(rule.format(level=0.2))
    assert resume_key(config) != before
    # Located runs round differently with and without `use_loop_kernels` (the conftest's).
    after = resume_key(config)
    monkeypatch.setenv("XLA_FLAGS", "")
    assert resume_key(config) != after
    assert config_hash(config) == own  # the config's own hash: the config alone


# -- errors -------------------------------------------------------------------------------


def test_a_rule_without_trigger_function_fails_at_class_definition():
    with pytest.raises(TypeError, match=r"mechanism NoTrigger \(kind 'no_trigger'\) must implement trigger_function"):
        class NoTrigger(BaselineControlled):
            kind = "no_trigger"
    with pytest.raises(TypeError, match=r"must implement broadcast, derivatives, trigger_function"):
        class Empty(ej.Mechanism):
            kind = "empty_rule"
    with pytest.raises(TypeError, match=r"must implement gain_rate"):
        class NoGainLaw(ej.mechanisms.AdaptiveProtocol):
            kind = "no_gain_law"


def test_a_base_without_members_fails_at_construction():
    class Base(BaselineControlled):  # no kind: a base for rules, accepted
        pass
    with pytest.raises(TypeError, match=r"mechanism .*Base must implement trigger_function"):
        Base()


@pytest.mark.parametrize("value", ["0.05", {"a": 1}, ["x", "y"], object()])
def test_a_non_numeric_parameter_fails_at_construction(value):
    with pytest.raises(ValueError, match=r"^RelativePosition.sigma must be a number or an array of numbers, got"):
        RelativePosition(sigma=value)


def test_an_unhashable_option_and_an_annotated_kind():
    with pytest.raises(ValueError, match=r"ConstantThresholdETM.form is a fixed option and must be hashable"):
        ej.ConstantThresholdETM(form=["relative"])

    class Annotated(BaselineControlled):
        kind: str = "annotated_kind"  # a class setting, not a field, even when annotated
        def trigger_function(self, sc, s, since):
            return measurement_error(s)
    assert "kind" not in {f.name for f in dataclasses.fields(Annotated)}
    # Defining a class registers nothing: only the package's own rules are config names.
    with pytest.raises(ValueError, match=r"unknown mechanism kind 'annotated_kind'; known kinds: adaptive"):
        ej.mechanisms.get("annotated_kind")
    assert ej.mechanisms.MECHANISMS.register("annotated_kind", Annotated).get("annotated_kind") is Annotated


def test_dynamics_subclass_is_a_pytree_and_needs_f_and_lipschitz():
    from etc_jax.problem.dynamics import Dynamics

    with pytest.raises(TypeError, match=r"dynamics NoLipschitz must implement lipschitz"):
        class NoLipschitz(Dynamics):
            def f(self, x, v):
                return -x
    from plugins.models import Spring

    with pytest.raises(ValueError, match=r"Spring.stiffness must be a number"):
        Spring(stiffness="2")
    assert ej.problem.dynamics.get("pendulum") is ej.Pendulum
    leaves = jax.tree_util.tree_leaves(Spring(stiffness=3.0))
    assert leaves == [3.0, 0.5]


@pytest.mark.parametrize(
    "changes,message",
    [
        (dict(mechanism=[{"kind": "no_such_module_xyz:Rule"}]),
         r"plugins.toml: mechanism\[0\].kind 'no_such_module_xyz:Rule': cannot import module 'no_such_module_xyz'"),
        (dict(mechanism=[{"kind": "plugins.relative_position:Nope"}]),
         r"mechanism\[0\].kind 'plugins.relative_position:Nope': module 'plugins.relative_position' has no attribute 'Nope'"),
        (dict(mechanism=[{"kind": "plugins.broken_rule:Broken"}]),
         r"mechanism\[0\].kind 'plugins.broken_rule:Broken': importing module 'plugins.broken_rule' failed: "
         r"TypeError: mechanism Broken \(kind 'broken_rule'\) must implement trigger_function"),
        (dict(mechanism=[{"kind": "plugins.models:Spring"}]),
         r"mechanism\[0\].kind 'plugins.models:Spring' is not a Mechanism subclass"),
        (dict(mechanism=[{"kind": PLUGIN, "sigma": "big"}]),
         r"plugins.toml: mechanism\[0\].sigma must be a number or a list of numbers, got 'big'"),
        (dict(dynamics={"model": "plugins.models:Nope"}),
         r"dynamics.model 'plugins.models:Nope': module 'plugins.models' has no attribute 'Nope'"),
        (dict(dynamics={"model": PLUGIN}), r"dynamics.model '.*RelativePosition' is not a Dynamics subclass"),
        (dict(dynamics={"model": "plugins.models:Spring", "length": 1.0}), r"dynamics.length is not a known key"),
        (dict(topology=[{"family": "plugins.models:wrong_shape", "agents": 4}]),
         r"topology\[0\].family 'plugins.models:wrong_shape' must return an \(4, 4\) adjacency"),
        (dict(topology=[{"family": "plugins.models:NOT_CALLABLE", "agents": 4}]),
         r"topology\[0\].family 'plugins.models:NOT_CALLABLE' is not a callable topology builder"),
        (dict(topology=[{"family": "no_such_module_xyz:build"}]),
         r"topology\[0\].family 'no_such_module_xyz:build': cannot import module"),
        (dict(topology=[{"family": "lattice"}]), r"topology\[0\].family must be one of 'erdos_renyi'"),
    ],
)
def test_plugin_errors_name_the_file_and_key(changes, message):
    with pytest.raises(ConfigError, match=message):
        parse_config({**PLUGIN_CONFIG, **changes}, source="plugins.toml")
