"""The sweep runner: config errors, common random numbers, chunk-size invariance,
resume after a crash (also after kill -9), tables and plots."""

import hashlib
import json
import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

import etc_jax as ej
from etc_jax.sweep import ConfigError, check_default_gains, load_config, parse_config, provenance, report, run_sweep, runner
from etc_jax.sweep.tables import AGENT_COLUMNS, RUN_COLUMNS

ROOT = Path(__file__).resolve().parents[1]

TINY = {
    "name": "tiny",
    "seed": 3,
    "replicates": 9,
    "T": 0.3,
    "dt": 0.01,
    "chunk": 64,
    "topology": [
        {"family": "paper:G1"},
        {"family": "erdos_renyi", "agents": 5, "p": 0.5, "informed": 2},
    ],
    "mechanism": [
        {"kind": "adaptive", "c0": {"uniform": [0.5, 2.0]}},
        {"kind": "constant_threshold", "grid": {"rho": [0.0, 0.3]}},
        {"kind": "open_loop"},
        {"kind": "open_loop", "label": "open_loop twin"},
    ],
}


def tiny(**changes):
    return parse_config({**TINY, **changes}, source="tiny.toml")


def tables_of(out):
    return {name: pd.read_csv(out / f"{name}.csv") for name in ("runs", "agents", "summary")}


def assert_same_tables(a, b):
    for name in ("runs", "agents", "summary"):
        pd.testing.assert_frame_equal(a[name], b[name], check_exact=True, obj=name)


# -- config ----------------------------------------------------------------------


ISSUE_EXAMPLE = '''
name = "rho_curve_g1"
seed = 0
replicates = 256          # Monte Carlo draws
T = 30.0
dt = 0.001
dtype = "float32"         # or "float64"
chunk = 1024              # scenarios per compiled call; bounds memory

[topology]
family = "paper:G1"       # paper:G1, paper:G2, erdos_renyi, geometric, small_world, ring, path, star, random_tree
agents = 6                # ignored by paper:*; a list makes it a grid axis
p = 0.4                   # the family's parameters
weights = [1.0, 5.0]      # edge weights uniform in this range (paper:* keep theirs)
informed = 1              # followers linked to the leader, chosen at random
leader_weight = [1.0, 5.0]

[initial]
position = [-1.0, 1.0]
velocity = [-1.0, 1.0]

[dynamics]
model = "pendulum"
g = 9.8
l = 4.0
k = 0.1
m = 1.0

[[mechanism]]
kind = "adaptive"                       # the paper's defaults
c0 = { uniform = [0.5, 2.0] }           # any parameter may be drawn per replicate

[[mechanism]]
kind = "constant_threshold"
grid = { rho = [0.0, 0.05, 0.1, 0.2, 0.5, 1.0] }   # cartesian product over all grid keys
'''


def test_the_issue_example_config_parses(tmp_path):
    path = tmp_path / "example.toml"
    path.write_text(ISSUE_EXAMPLE)
    config = load_config(path)
    assert config.name == "rho_curve_g1" and config.replicates == 256 and config.dt == (0.001,)
    adaptive, baseline = config.mechanisms
    assert adaptive.drawn["c0"].distribution == "uniform" and adaptive.drawn["c0"].values == (0.5, 2.0)
    assert len(baseline.grid_points()) == 6
    assert config.reference == "adaptive"
    assert config.dynamics_fixed == {"g": 9.8, "l": 4.0, "k": 0.1, "m": 1.0}


def test_every_shipped_config_parses():
    for path in sorted((ROOT / "sweeps").glob("*.toml")):
        check_default_gains(load_config(path))


@pytest.mark.parametrize(
    "changes,message",
    [
        (dict(colour="red"), r"tiny.toml: colour is not a known key"),
        (dict(T="long"), r"tiny.toml: T must be a number, got 'long'"),
        (dict(T=-1.0), r"tiny.toml: T must be positive"),
        (dict(dt=[0.01, 0.5]), r"tiny.toml: dt = 0.5 is larger than T = 0.3"),
        (dict(T=1e9), r"tiny.toml: T is too long for dt = 0.01: T / dt = .* is 100000000000 steps, more than the "
                      r"2147483647 a run can take"),
        (dict(replicates=0), r"tiny.toml: replicates must be at least 1"),
        (dict(replicates=2.5), r"tiny.toml: replicates must be an integer"),
        (dict(dtype="float16"), r"tiny.toml: dtype must be one of 'float32', 'float64'"),
        (dict(method="rk45"), r"tiny.toml: method must be one of"),
        (dict(name="../up"), r"tiny.toml: name must be a plain folder name"),
        (dict(reference="zhao"), r"tiny.toml: reference must be one of 'adaptive'"),
        (dict(topology={"family": "scale_free"}), r"tiny.toml: topology.family must be one of"),
        (dict(topology={"family": "ring", "size": 5}), r"tiny.toml: topology.size is not a known key"),
        (dict(topology={"family": "ring", "agents": 0}), r"topology.agents must be a positive integer"),
        (dict(topology={"family": "paper:G2", "agents": [6, 12]}),
         r"topology.agents must be 6 for paper:G2 \(the paper's graph has 6 followers\), got \[6, 12\]"),
        (dict(topology={"family": "ring", "agents": 4, "informed": 5}), r"topology.informed = 5 is more than agents = 4"),
        (dict(topology={"family": "ring", "informed": 1.5}), r"topology.informed must be a count \(integer >= 1\) or a fraction"),
        (dict(topology={"family": "ring", "weights": [5.0, 1.0]}), r"topology.weights must have low <= high"),
        (dict(topology={"family": "erdos_renyi", "p": 1.5}), r"topology.p is a probability"),
        (dict(initial={"position": [-1.0]}), r"initial.position must be a range"),
        (dict(initial={"speed": [0, 1]}), r"initial.speed is not a known key"),
        (dict(dynamics={"model": "cartpole"}), r"dynamics.model must be one of .*'pendulum'"),
        (dict(dynamics={"length": 2.0}), r"dynamics.length is not a known key"),
        (dict(dynamics={"l": -2.0}), r"dynamics Pendulum.l must be positive"),
        (dict(mechanism=[{"kind": "zhao"}]), r"mechanism\[0\].kind unknown mechanism kind 'zhao'"),
        (dict(mechanism=[{"rho": 0.1}]), r"mechanism\[0\].kind is required"),
        (dict(mechanism=[{"kind": "adaptive", "foo": 1.0}]), r"mechanism\[0\] \(adaptive\): AdaptiveETM has no option 'foo'"),
        (dict(mechanism=[{"kind": "open_loop", "rho": 0.1}]), r"OpenLoop has no option 'rho'; it takes no options$"),
        (dict(events=["grid", "located"], mechanism=[{"kind": "periodic", "period": 0.015}]),
         r"mechanism\[0\].period \(periodic\): Periodic.period must be a multiple of the step dt = 0.01"),
        (dict(mechanism=[{"kind": "constant_threshold", "rho": -1.0}]), r"ConstantThresholdETM.rho must be nonnegative"),
        (dict(mechanism=[{"kind": "constant_threshold", "grid": {"rho": [0.1, -0.2]}}]), r"rho must be nonnegative"),
        (dict(mechanism=[{"kind": "constant_threshold", "grid": {"rho": []}}]), r"grid.rho must be a non-empty list"),
        # A repeated grid value ran the same replicates twice and counted them twice.
        (dict(mechanism=[{"kind": "constant_threshold", "grid": {"rho": [0.1, 0.2, 0.1]}}]),
         r"mechanism\[0\].grid.rho has 0.1 twice; a grid axis lists each value once"),
        (dict(dt=[0.01, 0.005, 0.01]), r"tiny.toml: dt has 0.01 twice"),
        (dict(channel={"delay": [0.0, 0.0]}), r"tiny.toml: channel.delay has 0.0 twice"),
        (dict(mechanism=[{"kind": "constant_threshold", "rho": 0.1, "grid": {"rho": [0.2]}}]), r"rho is set and is also a grid axis"),
        (dict(mechanism=[{"kind": "constant_threshold", "grid": {"form": [1.0]}}]), r"grid.form is a fixed option"),
        (dict(mechanism=[{"kind": "constant_threshold", "form": "absolute"}]), r"form = 'absolute' is not an option"),
        (dict(mechanism=[{"kind": "adaptive", "c0": {"normal": [0, 1]}}]), r"mechanism\[0\].c0 must be a value or one of"),
        (dict(mechanism=[{"kind": "adaptive", "beta": {"loguniform": [0.0, 1.0]}}]), r"beta.loguniform needs a positive range"),
        (dict(mechanism=[{"kind": "adaptive"}, {"kind": "adaptive"}]), r"two blocks labelled 'adaptive'"),
        # A list of a scalar parameter was a batch of scenarios: paired with the replicates.
        (dict(mechanism=[{"kind": "exponential", "c0": [0.1, 0.2]}]),
         r"mechanism\[0\].c0 must be a number, got the list \[0.1, 0.2\] \(a list is for per-agent"),
        (dict(mechanism=[{"kind": "adaptive", "xi": [0.4] * 6}]),
         r"mechanism\[0\].xi has 6 values, one per agent, but topology erdos_renyi\(p=0.5\) has agents = 5"),
        (dict(events="continuous"), r"tiny.toml: events must be one of 'grid', 'located', got 'continuous'"),
        (dict(events=["grid", 1]), r"tiny.toml: events must be a string, got 1"),
        (dict(events=[]), r"tiny.toml: events must not be an empty list"),
        (dict(max_events_per_step=0), r"tiny.toml: max_events_per_step must be at least 1, got 0"),
        (dict(max_events_per_step=True), r"tiny.toml: max_events_per_step must be an integer, got True"),
        (dict(max_events_per_step=8.0), r"tiny.toml: max_events_per_step must be an integer, got 8.0"),
        (dict(events="located", channel={"delay": 0.01}), r"tiny.toml: events = 'located' cannot be combined with \[channel\]"),
    ],
)
def test_config_errors_name_the_file_and_key(changes, message):
    with pytest.raises(ConfigError, match=message):
        tiny(**changes)


NO_DEFAULT_GAIN = {
    # rho_f = 0: the spectral default would be a gain of 0 (an open loop)
    "double_integrator": (dict(dynamics={"model": "double_integrator"}),
                          r"the Lipschitz constant rho_f of DoubleIntegrator's f is 0"),
    # b != 0 at a corner of the draw: no global Lipschitz constant
    "duffing_drawn": (dict(dynamics={"model": "duffing", "b": {"uniform": [0.0, 0.5]}}),
                      r"Duffing's f has no global Lipschitz constant, .* \(at dynamics.b = 0.5\); set gain"),
    "switching_digraph": (dict(topology={"family": "erdos_renyi", "directed": True,
                                         "switching": {"graphs": 2, "dwell": 0.1}}),
                          r"topology erdos_renyi\(p=0.5,directed,switching=.*\): a directed switching scenario "
                          r"has no common spectral default gain"),
}


@pytest.mark.parametrize("name", sorted(NO_DEFAULT_GAIN))
def test_a_rule_whose_default_gain_cannot_exist_is_a_config_error_before_any_chunk(name, tmp_path):
    changes, message = NO_DEFAULT_GAIN[name]
    config = tiny(**changes)  # parsing alone starts no JAX backend: it accepts the config
    with pytest.raises(ConfigError, match=r"tiny.toml: mechanism\[1\].gain is required \(constant_threshold\): "
                       + message):
        check_default_gains(config)
    with pytest.raises(ConfigError, match=message):
        run_sweep(config, tmp_path, progress=False)
    assert not (tmp_path / "chunks").exists()
    # With the gain given, or only rules that need none (the adaptive ETM, the open loop),
    # nothing to say.
    mechanisms = [dict(m, gain=2.0) if m["kind"] == "constant_threshold" else m for m in TINY["mechanism"]]
    check_default_gains(tiny(**changes, mechanism=mechanisms))
    check_default_gains(tiny(**changes, mechanism=[{"kind": "adaptive"}, {"kind": "open_loop"}]))


def test_a_period_need_not_be_a_multiple_of_dt_with_located_events_only():
    # Time-triggered rules fire at exact multiples of their period in located mode, whatever
    # dt (on the grid, a config error: see the list above).
    config = tiny(events="located", mechanism=[{"kind": "periodic", "period": 0.015}])
    assert config.mechanisms[0].fixed == {"period": 0.015}


def test_events_is_a_grid_axis_like_dt():
    from etc_jax.simulation.simulator import MAX_EVENTS_PER_STEP
    from etc_jax.sweep.plan import plan

    assert tiny().events == ("grid",) and tiny().max_events_per_step == MAX_EVENTS_PER_STEP
    config = tiny(events=["grid", "located"], dt=[0.01, 0.005], max_events_per_step=4)
    assert config.events == ("grid", "located") and config.max_events_per_step == 4
    assert parse_config({**TINY, "events": "located"}).events == ("located",)
    groups = plan(config)
    # 2 topologies x 2 steps x 2 modes x 4 mechanism blocks, every combination once
    assert len(groups) == 2 * 2 * 2 * 4
    combos = {(g.topology.name(), g.dt, g.events, g.mechanism.label) for g in groups}
    assert len(combos) == len(groups)
    assert {g.events for g in groups} == {"grid", "located"}


def test_missing_and_broken_files(tmp_path):
    with pytest.raises(ConfigError, match=r"no such config file"):
        load_config(tmp_path / "nope.toml")
    bad = tmp_path / "bad.toml"
    bad.write_text("name = \n")
    with pytest.raises(ConfigError, match=r"bad.toml: not valid TOML"):
        load_config(bad)


# -- running ---------------------------------------------------------------------


@pytest.fixture(scope="module")
def reference_run(tmp_path_factory):
    out = tmp_path_factory.mktemp("ref")
    return run_sweep(tiny(), out, progress=False)


def test_tables_have_the_documented_columns_and_rows(reference_run):
    runs, agents, summary = reference_run.runs, reference_run.agents, reference_run.summary
    params = ["c0", "rho"]
    # The adaptive ETM's final c_i and d_i (its `final_metrics`) come last.
    final = [f"final_{m}_{s}" for m in ("c", "d") for s in ("min", "mean", "max")]
    assert list(runs.columns) == RUN_COLUMNS[:2] + params + RUN_COLUMNS[2:] + final
    assert list(agents.columns) == AGENT_COLUMNS[:1] + params + AGENT_COLUMNS[1:] + ["final_c", "final_d"]
    # 2 topologies x (1 + 2 + 1 + 1 mechanism points) x 9 replicates
    assert len(runs) == 2 * 5 * 9
    assert len(agents) == 9 * 5 * (6 + 5)
    assert len(summary) == 2 * 5
    assert set(summary.columns) >= {"count", "settled_rate", "diverged_rate", "triggers_median",
                                    "triggers_ci_low", "triggers_ci_high", "settling_time_median",
                                    "paired_triggers_median"}
    assert (summary["count"] == 9).all()
    # On the grid there is no cap of located events: never flagged.
    assert (runs["events"] == "grid").all() and (agents["events"] == "grid").all()
    assert not runs["zeno_suspected"].any() and (runs["event_overflow"] == 0).all()
    assert (summary["events"] == "grid").all()
    assert (summary["zeno_suspected_rate"] == 0).all() and (summary["event_overflow_total"] == 0).all()
    meta = json.loads((reference_run.out_dir / "meta.json").read_text())
    assert set(meta) == {"config", "config_file", "config_hash", "source_version", "dtype", "scenarios", "figures"}
    assert meta["scenarios"] == len(runs)
    # How the run went: run.json (not committed), the report says where.
    run = json.loads((reference_run.out_dir / "run.json").read_text())
    for key in ("versions", "devices", "git_commit", "wall_seconds", "scenarios_per_second", "source", "resume_key"):
        assert key in run
    assert 0 < run["tables_seconds"] <= run["wall_seconds"]
    assert run["source"].startswith(ej.__version__) and meta["source_version"] == ej.__version__
    report = (reference_run.out_dir / "REPORT.md").read_text()
    assert f"with etc-jax {ej.__version__}; the commit" in report and "run.json" in report


def test_runs_agree_with_a_direct_simulation(reference_run):
    # Plumbing: replicate r of paper:G1 is ej.simulate on G1 with the initial state
    # drawn from fold_in(key(seed), r), stream 1, as sweep/plan.py documents, in the
    # sweep's float32. At rho = 0 every count is 6 x 30 whatever the trigger does: the
    # rows against an independent simulator, where the trigger decides, are in
    # tests/test_sweep_statistics.py.
    import jax

    import etc_jax as ej

    with jax.enable_x64(False):
        r = 4
        key = jax.random.fold_in(jax.random.fold_in(jax.random.key(3), r), 1)
        x, v, x0, v0 = ej.draw_initial_state(key, 6)
        L, k = ej.paper_graph("G1")
        sc = ej.Scenario.from_arrays(laplacian=L, pinning=k, x=np.asarray(x), v=np.asarray(v),
                                     leader_x=float(x0), leader_v=float(v0))
        # rho = 0: a stable run (at rho = 0.3 this one grows, and growth would
        # amplify rounding differences between the two execution paths).
        res = ej.simulate(sc, ej.ConstantThresholdETM(rho=0.0), T=0.3, dt=0.01)
    runs = reference_run.runs
    row = runs[(runs.mechanism == "constant_threshold") & (runs.rho == 0.0) & (runs.topology == "paper:G1")
               & (runs.replicate == r)].iloc[0]
    assert row.triggers_total == int(res.triggers.sum())
    np.testing.assert_allclose(row.final_error, float(res.final_error), rtol=1e-6)
    np.testing.assert_allclose(row.gain, float(res.gain), rtol=1e-6)
    np.testing.assert_allclose(row.lambda_min_H, np.linalg.eigvalsh(L + np.diag(k)).min(), rtol=1e-12)
    np.testing.assert_allclose(row.lambda_max_H, np.linalg.eigvalsh(L + np.diag(k)).max(), rtol=1e-12)


def test_replicates_are_paired_across_mechanisms(reference_run):
    runs = reference_run.runs
    facts = ["edges", "informed", "lambda_min_H", "lambda_max_H", "repaired"]
    for _, group in runs.groupby(["topology", "replicate"]):
        assert len(group[facts].drop_duplicates()) == 1
    # Two open-loop blocks see the same initial states: identical results.
    a = runs[runs.mechanism == "open_loop"].reset_index(drop=True)
    b = runs[runs.mechanism == "open_loop twin"].reset_index(drop=True)
    np.testing.assert_array_equal(a.final_error, b.final_error)
    # Different replicates are different scenarios.
    assert a.final_error.nunique() == len(a)
    # Paired differences against the reference: the reference against itself is 0.
    summary = reference_run.summary
    assert (summary.loc[summary.mechanism == "adaptive", "paired_triggers_median"] == 0).all()


def test_chunk_size_does_not_change_the_tables(reference_run, tmp_path, no_sweep_figures):
    small = run_sweep(tiny(chunk=7), tmp_path / "c7", progress=False)
    assert small.meta["chunks"] > reference_run.meta["chunks"]
    assert_same_tables(tables_of(reference_run.out_dir), tables_of(small.out_dir))


def test_group_chunk_shrinks_with_the_agents_to_fit_the_budget():
    from etc_jax.sweep.plan import chunk_bytes_per_scenario, group_chunk, plan

    topology = [{"family": "erdos_renyi", "agents": [6, 50, 400, 3000], "p": 0.1}]
    config = tiny(chunk=1024, replicates=4096, topology=topology)
    groups = {g.agents: g for g in plan(config)}
    budget = 2**30
    chunks = {n: group_chunk(config, g, budget) for n, g in groups.items()}
    # The bound by hand: N = 400 in float32 is 64 * 400^2 + (3 * 400^2 + 128 * 400) * 4 bytes.
    assert chunk_bytes_per_scenario(400, 4) == 64 * 160000 + (480000 + 51200) * 4
    assert chunks[6] == chunks[50] == 1024  # the configured chunk where it fits
    assert chunks[400] == (budget // chunk_bytes_per_scenario(400, 4)) // 16 * 16 == 80
    assert chunks[3000] == 1  # never below one scenario
    assert all(chunks[n] * chunk_bytes_per_scenario(n, 4) <= budget for n in (6, 50, 400, 3000))
    # float64 needs more: a smaller chunk.
    wide = tiny(chunk=1024, replicates=4096, dtype="float64", topology=topology)
    wide_group = next(g for g in plan(wide) if g.agents == 400)
    assert group_chunk(wide, wide_group, budget) == 64 < chunks[400]


def test_a_chunk_that_shrinks_to_fit_memory_gives_the_same_tables_and_never_mixes(
        reference_run, tmp_path, monkeypatch, no_sweep_figures):
    from etc_jax.sweep.plan import chunk_bytes_per_scenario

    # A budget that fits 7 scenarios of 6 agents (paper:G1) and 8 of 5 (erdos_renyi).
    monkeypatch.setenv("ETC_JAX_MEMORY_BUDGET", str(7 * chunk_bytes_per_scenario(6, 4) + 1))
    calls = []

    def crash(group, start, stop):
        calls.append((group.index, start, stop))
        if len(calls) == 2:
            raise KeyboardInterrupt("simulated crash")

    with pytest.raises(KeyboardInterrupt):
        run_sweep(tiny(), tmp_path, progress=False, on_chunk=crash)
    assert calls == [(0, 0, 7), (0, 7, 9)]  # 9 replicates in chunks of 7, not one of 64
    names = sorted(p.name for p in (tmp_path / "chunks").glob("*/*.runs.csv"))
    assert names == ["g000-u0000000-0000007.runs.csv", "g000-u0000007-0000009.runs.csv"]
    # Resumed with the budget that fits the configured chunk: other ranges, none reused.
    monkeypatch.undo()
    resumed = run_sweep(tiny(), tmp_path, progress=False)
    assert resumed.meta["chunks_reused"] == 0
    assert resumed.meta["chunks"] == reference_run.meta["chunks"]
    assert_same_tables(tables_of(reference_run.out_dir), tables_of(tmp_path))
    # And the shrunk chunks, run to the end, give the same tables too.
    monkeypatch.setenv("ETC_JAX_MEMORY_BUDGET", str(7 * chunk_bytes_per_scenario(6, 4) + 1))
    small = run_sweep(tiny(), tmp_path / "small", progress=False)
    assert small.meta["chunks"] > reference_run.meta["chunks"]
    assert_same_tables(tables_of(reference_run.out_dir), tables_of(tmp_path / "small"))


def test_pack_calls_by_hand():
    from etc_jax.sweep.plan import pack_calls

    keys = ["a", "a", None, "a", "b", "a"]
    units = [3, 3, 5, 3, 2, 1]
    # a: 3 + 3 fit 7, the third 3 opens a new call, which the last 1 joins; None alone.
    assert pack_calls(keys, units, {"a": 7, "b": 4}) == [[0, 1], [2], [3, 5], [4]]
    assert pack_calls(keys, units, {"a": 3, "b": 4}) == [[0], [1], [2], [3], [4], [5]]


def test_topology_blocks_share_calls_and_that_changes_no_number(tmp_path, monkeypatch, no_sweep_figures):
    # Two random families at the same sizes (5 and 20 agents: written-out sums and
    # the blocked loops beyond 16): each (size, mechanism) is one call of both
    # families' chunks. The tables must equal those of every chunk run alone (the
    # behaviour before calls were shared), also after a crash between the chunks
    # of one call.
    import etc_jax.sweep.runner as runner

    config = tiny(topology=[{"family": "erdos_renyi", "agents": [5, 20], "p": 0.5, "informed": 2},
                            {"family": "random_tree", "agents": [5, 20], "informed": 2}],
                  mechanism=[{"kind": "adaptive", "c0": {"uniform": [0.5, 2.0]}},
                             {"kind": "constant_threshold", "grid": {"rho": [0.05, 0.3]}}])
    written = []

    def crash(group, start, stop):
        written.append((group.topology.family, group.agents, group.mechanism.kind))
        if len(written) == 1:
            raise KeyboardInterrupt("simulated crash")

    with pytest.raises(KeyboardInterrupt):
        run_sweep(config, tmp_path / "shared", progress=False, on_chunk=crash)
    assert written == [("erdos_renyi", 5, "adaptive")]  # random_tree's chunk of that call is lost
    shared = run_sweep(config, tmp_path / "shared", progress=False, on_chunk=crash)
    # 8 groups; the rho grid's 18 units are chunks of 16 and 2 (`group_chunk`).
    assert (shared.meta["chunks"], shared.meta["chunks_reused"], shared.meta["calls"]) == (12, 1, 4)
    fresh = run_sweep(config, tmp_path / "fresh", progress=False)
    assert (fresh.meta["chunks"], fresh.meta["calls"]) == (12, 4)
    monkeypatch.setattr(runner, "call_key", lambda config, group: None)
    alone = run_sweep(config, tmp_path / "alone", progress=False)
    assert alone.meta["calls"] == 12
    for other in (shared, fresh):
        assert_same_tables(tables_of(alone.out_dir), tables_of(other.out_dir))
    assert alone.runs.triggers_total.nunique() > 10  # the rows are not all alike


def test_resume_after_a_crash_gives_the_same_tables(reference_run, tmp_path, no_sweep_figures):
    config = tiny(chunk=7)
    calls = []

    def crash(group, start, stop):
        calls.append((group.index, start))
        if len(calls) == 3:
            raise KeyboardInterrupt("simulated crash")

    with pytest.raises(KeyboardInterrupt):
        run_sweep(config, tmp_path, progress=False, on_chunk=crash)
    assert not (tmp_path / "runs.csv").exists()
    resumed = run_sweep(config, tmp_path, progress=False)
    assert resumed.meta["chunks_reused"] == 3
    assert_same_tables(tables_of(reference_run.out_dir), tables_of(tmp_path))
    again = run_sweep(config, tmp_path, progress=False)
    assert again.meta["chunks_reused"] == again.meta["chunks"]
    fresh = run_sweep(config, tmp_path, progress=False, resume=False)
    assert fresh.meta["chunks_reused"] == 0


def test_a_changed_config_never_mixes_with_old_chunks(tmp_path, no_sweep_figures):
    first = run_sweep(tiny(seed=5, mechanism=[{"kind": "open_loop"}]), tmp_path, progress=False)
    second = run_sweep(tiny(seed=6, mechanism=[{"kind": "open_loop"}]), tmp_path, progress=False)
    assert second.meta["chunks_reused"] == 0
    assert first.meta["config_hash"] != second.meta["config_hash"]
    assert not np.array_equal(first.runs.final_error, second.runs.final_error)


def test_a_diverging_scenario_is_a_row_not_a_crash(tmp_path):
    config = tiny(mechanism=[{"kind": "continuous", "grid": {"gain": [1.0, 1e6]}}], replicates=3)
    result = run_sweep(config, tmp_path, progress=False)
    runs = result.runs
    assert len(runs) == 2 * 2 * 3
    assert runs.loc[runs.gain == 1e6, "diverged"].all()
    assert not runs.loc[runs.gain == 1.0, "diverged"].any()
    assert np.isinf(runs.loc[runs.gain == 1e6, "final_error"]).all()


def test_plots_are_written_and_non_empty(reference_run):
    stems = ["rho_triggers", "rho_agent1_events", "tradeoff_paper_G1_N6", "tradeoff_erdos_renyi_p0.5_N5"]
    for stem in stems:
        data = (reference_run.out_dir / f"{stem}.png").read_bytes()
        assert data[:8] == b"\x89PNG\r\n\x1a\n" and len(data) > 5000, stem
        assert (reference_run.out_dir / f"{stem}.svg").read_text().lstrip().startswith("<?xml"), stem
    assert sorted(reference_run.meta["figures"]) == sorted(f"{s}.{e}" for s in stems for e in ("png", "svg"))
    assert (reference_run.out_dir / "REPORT.md").exists()


def test_figures_draw_the_tables(reference_run):
    # What the files show, read back from the figures drawn again from the tables on
    # disk (line data, markers, bands, error bars, reference lines: tests/figure_data.py).
    import figure_data
    from etc_jax.sweep import plots

    checked = figure_data.check_sweep_figures(reference_run.out_dir, plots)
    assert checked == sorted(["rho_triggers", "rho_agent1_events", "tradeoff_paper_G1_N6",
                              "tradeoff_erdos_renyi_p0.5_N5"])


def test_kill_9_in_the_middle_then_resume(tmp_path):
    """A real interrupted process: kill -9 once a chunk is on disk, rerun the same
    command, and compare with an uninterrupted run."""
    config = tmp_path / "k.toml"
    config.write_text(
        'name = "k"\nseed = 1\nreplicates = 40\nT = 2.0\ndt = 0.001\nchunk = 8\n'
        '[topology]\nfamily = "paper:G2"\n'
        '[[mechanism]]\nkind = "constant_threshold"\ngrid = { rho = [0.05, 0.1] }\n'
    )
    out = tmp_path / "out"
    command = [sys.executable, "-m", "benchmarks.sweep", str(config), "--out", str(out), "--quiet"]
    # The three runs share a compilation cache: the rerun and the fresh run load the
    # executable the killed run compiled (the same machine code: tables still equal bit
    # for bit) instead of compiling it twice more.
    env = {**os.environ, "JAX_PLATFORMS": "cpu", "JAX_COMPILATION_CACHE_DIR": str(tmp_path / "xla-cache"),
           "JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS": "0"}
    # The killed run waits after its first chunk until the kill comes (held_sweep.py).
    held = [sys.executable, str(ROOT / "tests" / "held_sweep.py"), *command[3:]]
    proc = subprocess.Popen(held, cwd=ROOT, env=env, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    deadline = time.time() + 120
    while time.time() < deadline and proc.poll() is None:
        if list(out.glob("chunks/*/*.runs.csv")):
            break
        time.sleep(0.05)
    assert proc.poll() is None, "the sweep finished before it could be killed: " + proc.stderr.read().decode()
    proc.send_signal(signal.SIGKILL)
    proc.wait()
    done = len(list(out.glob("chunks/*/*.runs.csv")))
    assert done == 1 and not (out / "runs.csv").exists()
    subprocess.run(command, cwd=ROOT, env=env, check=True, capture_output=True)
    fresh = tmp_path / "fresh"
    subprocess.run(command[:5] + [str(fresh), "--quiet"], cwd=ROOT, env=env, check=True, capture_output=True)
    assert_same_tables(tables_of(out), tables_of(fresh))


def test_both_event_modes_meet_the_same_draws(tmp_path):
    config = parse_config({**TINY, "T": 0.05, "replicates": 4, "events": ["grid", "located"],
                           "topology": {"family": "erdos_renyi", "agents": 5, "p": 0.5, "informed": 2},
                           "mechanism": [{"kind": "open_loop"},
                                         {"kind": "constant_threshold", "grid": {"rho": [0.3]}}]},
                          source="tiny.toml")
    runs = run_sweep(config, tmp_path, progress=False).runs
    assert set(runs["events"]) == {"grid", "located"}
    grid, located = (runs[runs["events"] == m].set_index(["mechanism", "replicate"]).sort_index()
                     for m in ("grid", "located"))
    # The same replicate: the same graph in both modes, and the open loop (which never
    # broadcasts after t = 0) ends in the same state: the same draws. Up to a few ulps
    # of float32: located runs go through jax.vmap (libm's sin in the pendulum), the
    # grid through the batch-last evaluator (its vectorised sin, within 2 ulp of libm);
    # another draw would move the error by O(1).
    for column in ("edges", "lambda_min_H", "lambda_max_H", "informed"):
        np.testing.assert_array_equal(grid[column].to_numpy(), located[column].to_numpy())
    np.testing.assert_allclose(grid.loc["open_loop", "final_error"], located.loc["open_loop", "final_error"],
                               rtol=1e-6)
    # Every agent broadcasts at t = 0 under the threshold rule; the open loop never does.
    for table in (grid, located):
        assert (table.loc["constant_threshold", "triggers_total"] >= 5).all()
        assert (table.loc["open_loop", "triggers_total"] == 0).all()


@pytest.mark.skipif(shutil.which("git") is None, reason="needs git")
def test_git_state_says_when_the_package_differs_from_its_commit(tmp_path):
    # A throwaway repository: its commit as git prints it; clean, then a tracked file
    # under the directory modified (a change elsewhere or an untracked file does
    # not count); outside any checkout, nothing.
    repo, package = tmp_path / "repo", tmp_path / "repo" / "pkg"
    package.mkdir(parents=True)
    (package / "core.py").write_text("x = 1\n")
    (repo / "NOTES.md").write_text("notes\n")
    git = lambda *a: subprocess.run(["git", *a], cwd=repo, check=True, capture_output=True, text=True)  # noqa: E731
    git("init", "-q")
    git("-c", "user.name=t", "-c", "user.email=t@t", "add", ".")
    git("-c", "user.name=t", "-c", "user.email=t@t", "commit", "-q", "-m", "first")
    head = git("rev-parse", "HEAD").stdout.strip()
    assert provenance.git_state(package) == (head, False)
    (repo / "NOTES.md").write_text("edited\n")
    (package / "new.py").write_text("y = 2\n")
    assert provenance.git_state(package) == (head, False)
    (package / "core.py").write_text("x = 2\n")
    assert provenance.git_state(package) == (head, True)
    outside = tmp_path / "outside"
    outside.mkdir()
    assert provenance.git_state(outside) == (None, None)


def test_the_committed_files_are_the_same_at_every_rerun(reference_run, tmp_path):
    # A rerun (here from scratch, elsewhere) writes meta.json and REPORT.md byte for
    # byte alike: nothing in them changes with the time, machine or commit. The
    # config's own hash is the same whatever the source; the resume key covers it.
    again = run_sweep(tiny(), tmp_path, progress=False)
    for name in ("meta.json", "REPORT.md", "summary.csv"):
        assert (tmp_path / name).read_bytes() == (reference_run.out_dir / name).read_bytes(), name
    meta = json.loads((tmp_path / "meta.json").read_text())
    content = json.dumps({"config": tiny().as_dict()}, sort_keys=True).encode()
    assert meta["config_hash"] == hashlib.sha256(content).hexdigest()[:16]
    assert f"(hash `{meta['config_hash']}`, of the config alone)" in (tmp_path / "REPORT.md").read_text()
    assert again.meta["resume_key"] != meta["config_hash"]
    assert (tmp_path / "chunks" / again.meta["resume_key"]).is_dir()
