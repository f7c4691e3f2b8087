"""Sweeps with an integration method: the config keys method, rtol, atol and
max_substeps, runs.csv's diverged_cause and unresolved_steps, summary.csv's cause
columns, and what REPORT.md and the figures say about divergences of the step."""

import numpy as np
import pandas as pd
import pytest

from etc_jax.sweep import ConfigError, parse_config, run_sweep
from etc_jax.sweep import labels
from etc_jax.sweep.report import sweep_report
from etc_jax.sweep.runner import config_hash
from etc_jax.sweep.tables import summarize

# The paper's graphs at dt = 1e-2: RK4 cannot follow the adaptive law's fast modes
# there (every run diverges, cause step); dopri5's sub-steps do (none diverges).
STIFF = {
    "name": "stiff_step", "seed": 1, "replicates": 3, "T": 0.3, "dt": 0.01, "dtype": "float64",
    "topology": [{"family": "paper:G1"}],
    "mechanism": [{"kind": "adaptive"}, {"kind": "open_loop"}],
}


def config(**changes):
    return parse_config({**STIFF, **changes}, source="s.toml")


@pytest.mark.parametrize("changes,message", [
    (dict(rtol=1e-6), "s.toml: rtol is for method = 'dopri5' (error control); method = 'rk4' has a fixed step"),
    (dict(method="euler", max_substeps=4), "s.toml: max_substeps is for method = 'dopri5'"),
    (dict(method="dopri5", rtol=0.0), "s.toml: rtol must be positive, got 0.0"),
    (dict(method="dopri5", atol=-1e-9), "s.toml: atol must be positive, got -1e-09"),
    (dict(method="dopri5", atol="1e-9"), "s.toml: atol must be a number, got '1e-9'"),
    (dict(method="dopri5", max_substeps=0), "s.toml: max_substeps must be at least 1, got 0"),
    (dict(method="dopri5", max_substeps=2.0), "s.toml: max_substeps must be an integer, got 2.0"),
    (dict(method="dopri5", dtype="float32", rtol=1e-7), "s.toml: rtol = 1e-07 is below 4 machine epsilons of float32"),
    (dict(method="rk45"), "s.toml: method must be one of 'rk4', 'euler', 'dopri5', got 'rk45'"),
])
def test_method_keys_are_checked(changes, message):
    with pytest.raises(ConfigError) as err:
        config(**changes)
    assert str(err.value).startswith(message), str(err.value)


def test_method_keys_reach_simulate_and_the_hash():
    assert config().method_arguments() == dict(method="rk4")
    dopri = config(method="dopri5", rtol=1e-7, max_substeps=64)
    assert dopri.method_arguments() == dict(method="dopri5", rtol=1e-7, max_substeps=64)
    hashes = {config_hash(c) for c in (config(), dopri, config(method="dopri5"), config(method="dopri5", rtol=1e-7))}
    assert len(hashes) == 4


@pytest.fixture(scope="module")
def swept(tmp_path_factory):
    out = {}
    for method in ("rk4", "dopri5"):
        folder = tmp_path_factory.mktemp(method)
        out[method] = run_sweep(config(method=method), folder, progress=False)
    return out


def test_runs_say_why_they_diverged(swept):
    runs = swept["rk4"].runs
    adaptive = runs[runs["mechanism"] == "adaptive"]
    assert adaptive["diverged"].all() and (adaptive["diverged_cause"] == "step").all()
    open_loop = runs[runs["mechanism"] == "open_loop"]
    assert not open_loop["diverged"].any() and not (open_loop["diverged_cause"].astype(str).isin(["step", "state"])).any()
    assert (runs["unresolved_steps"] == 0).all()
    dopri = swept["dopri5"].runs
    assert not dopri["diverged"].any() and (dopri["unresolved_steps"] == 0).all()
    # Read back from runs.csv (an empty cause is an empty field).
    back = pd.read_csv(swept["rk4"].out_dir / "runs.csv")
    assert list(back["diverged_cause"].astype(str)) == list(runs["diverged_cause"].astype(str))


def test_summary_counts_each_cause_after_the_other_columns(swept):
    summary = swept["rk4"].summary.set_index("mechanism")
    assert summary.loc["adaptive", "diverged_step_count"] == 3 and summary.loc["adaptive", "diverged_step_rate"] == 1
    assert summary.loc["adaptive", "diverged_state_count"] == 0
    assert summary.loc["open_loop", "diverged_step_rate"] == 0
    columns = list(swept["rk4"].summary.columns)
    # After the other columns, and before the flagged runs' (issue 37), which come last.
    causes = columns.index("diverged_step_count")
    assert columns[causes:causes + 4] == ["diverged_step_count", "diverged_step_rate", "diverged_state_count",
                                          "diverged_state_rate"]
    assert columns[causes + 4] == "flagged_count"


def test_the_report_says_rerun_before_anything_about_the_mechanism(swept):
    text = (swept["rk4"].out_dir / "REPORT.md").read_text()
    rerun = 'rerun with method = "dopri5" or a smaller dt'
    block = text[text.index("## Results by block"):]
    # The block's first finding is the step's warning, before its consensus sentences.
    first = block.split("\n- ")[1]
    assert first.startswith("**Divergences of the integrator's step**") and rerun in first
    assert block.index(rerun) < block.index("Diverges in some runs")
    assert "adaptive (3 of 3; cause step in 3)" in block
    # And at the top, in how to read the report.
    assert text.index(rerun) < text.index("## Results by block")
    assert "3 of the 3 diverged runs of this sweep diverged with cause step" in text
    quiet = (swept["dopri5"].out_dir / "REPORT.md").read_text()
    assert rerun not in quiet and "No run diverged" in quiet
    assert "dopri5 (rtol = 1e-06, atol = 1e-08)" in quiet


def test_a_report_of_tables_from_before_the_causes_reads_as_before(swept):
    result = swept["rk4"]
    runs = result.runs.drop(columns=["diverged_cause", "unresolved_steps"])
    summary = summarize(runs, [], "adaptive", seed=1)
    assert summary["diverged_step_count"].isna().all()
    setting = labels.setting_of(result.meta["config"])
    text = sweep_report(summary, runs, result.meta, setting, [])
    assert "cause" not in text and "Diverges in some runs: adaptive (3 of 3)." in text


def test_figure_labels_name_the_cause():
    row = pd.Series(dict(diverged_rate=0.75, diverged_step_count=2.0, diverged_state_count=1.0))
    assert labels.diverged_text(row) == "75 % diverged: step 2, state 1"
    assert labels.diverged_text(row.drop(["diverged_step_count", "diverged_state_count"])) == "75 % diverged"
    assert labels.diverged_text(pd.Series({**row, "diverged_state_count": 0.0})) == "75 % diverged: step"
    assert labels.diverged_text(pd.Series({**row, "diverged_step_count": np.nan})) == "75 % diverged"


def test_the_step_sentence_of_an_adaptive_gain_reads_the_causes():
    from etc_jax.sweep.report import _step_sentence

    runs = pd.DataFrame({"mechanism": "a", "diverged": True, "gain": np.nan, "lambda_max_H": 5.0,
                         "diverged_cause": ["state", "step", "state"]})
    text = _step_sentence("a", None, runs, [], 1e-3)
    assert text.startswith("Of the 3 diverged runs of a, 1 diverged by the step (cause step: rerun with method = "
                           '"dopri5" or a smaller dt) and 2 grew past the bound with the step resolved')
    assert _step_sentence("a", None, runs.assign(diverged_cause="state"), [], 1e-3).startswith(
        "All 3 diverged runs of a grew past the bound with the step resolved where it blew up (cause state)")
    assert "diverged by the step (cause step)" in _step_sentence("a", None, runs.assign(diverged_cause="step"), [],
                                                                  1e-3)
    assert "every sub-step within its tolerance" in _step_sentence(
        "a", None, runs.assign(diverged_cause="state"), [], 1e-3, method="dopri5")
    # Without the causes (a table from before them): as before.
    assert "no constant gain" in _step_sentence("a", None, runs.drop(columns="diverged_cause"), [], 1e-3)


def test_perf_integration_part_writes_its_own_table(tmp_path, monkeypatch):
    # The workers stubbed (no timing here): the part's cases, its CSV, and its ratios.
    from benchmarks import perf

    monkeypatch.setenv("ETC_JAX_HOST_DEVICES", "off")
    monkeypatch.setenv("ETC_JAX_LOOP_KERNELS", "off")
    calls = []

    def spawn(case, timeout=300, retry=True):
        calls.append(case)
        rate = 2e5 if case["method"] == "rk4" else 1e5
        return dict(case, rate=rate, run_s=0.1, run_min_s=0.1, compile_s=1.0, load_start=0.5, load_end=0.5,
                    peak_rss_mb=300.0, triggers_total=10, diverged=0, diverged_step=0, zeno_suspected=0,
                    unresolved_steps=0, device="stub")

    monkeypatch.setattr(perf.workers, "spawn", spawn)
    perf.main(["--quick", "--only", "integration", "--out", str(tmp_path)])
    assert {c["method"] for c in calls} == {"rk4", "dopri5"} and {c["case"] for c in calls} == {"perf", "stiff"}
    rows = perf.read_csv(tmp_path / "integration.csv")
    assert len(rows) == len(calls) and not (tmp_path / "perf.csv").exists()
    assert {float(r["ratio_vs_rk4"]) for r in rows} == {1.0, 0.5}
