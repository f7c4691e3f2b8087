"""A sweep's tables against independent computations: summary.csv recomputed from
runs.csv (`summary_reference.py`, written from the documented definitions), and the
rows of runs.csv against the plain-numpy simulator (`benchmarks/numpy_sim.py`) on
the replicates' documented initial states.

The sweep is small and in float64: the paper's graphs, the adaptive ETM (the
reference of the paired differences) and the constant-threshold rule at a point
where it chatters (rho = 1e-6: most broadcasts one step after the agent's previous
one, yet fewer than one per step) and at one where it broadcasts rarely (rho = 0.2;
half of its runs on G1 diverge within T), from initial states within 0.05 of 0, so
that some runs settle within T = 2 s and some do not.
"""

import json

import jax
import numpy as np
import pandas as pd
import pytest

from benchmarks import numpy_sim
from etc_jax.sweep import parse_config, run_sweep, tables
import summary_reference as S
from reference import spectral_gain

SPAN = 0.05
CONFIG = {
    "name": "stats", "seed": 7, "replicates": 12, "T": 2.0, "dt": 0.001, "dtype": "float64", "chunk": 64,
    "topology": [{"family": "paper:G1"}, {"family": "paper:G2"}],
    "initial": {"position": [-SPAN, SPAN], "velocity": [-SPAN, SPAN]},
    "mechanism": [{"kind": "adaptive"}, {"kind": "constant_threshold", "grid": {"rho": [1e-6, 0.2]}}],
}


@pytest.fixture(scope="module")
def sweep(tmp_path_factory):
    out = tmp_path_factory.mktemp("stats")
    import etc_jax.sweep.runner as runner

    # The tables only: the figures are checked on other sweeps (tests/figure_data.py),
    # and the report's tables are written from these below.
    with pytest.MonkeyPatch.context() as patch:
        patch.setattr(runner, "write_figures_and_report", lambda *args, **kwargs: [])
        run_sweep(parse_config(CONFIG, source="stats.toml"), out, progress=False)
    return out


def written(out):
    return pd.read_csv(out / "runs.csv"), pd.read_csv(out / "summary.csv")


# -- summary.csv from runs.csv -------------------------------------------------------------


def test_every_summary_column_is_recomputed_from_runs_csv(sweep):
    runs, summary = written(sweep)
    meta = json.loads((sweep / "meta.json").read_text())
    assert meta["config"]["reference"] == "adaptive"
    expected = S.recompute(runs, ["rho"], "adaptive", CONFIG["seed"])
    S.compare(summary, expected)
    # The table has what makes each definition matter: settled runs beside unsettled
    # ones, diverged beside not diverged, points whose medians have a spread.
    assert 0 < summary["settled_rate"].max() and summary["settled_rate"].min() < 1
    assert ((summary["diverged_rate"] > 0) & (summary["diverged_rate"] < 1)).any()
    assert (summary["settled_rate"] + summary["diverged_rate"] < 1).any()
    assert (summary["triggers_ok_median"] != summary["triggers_median"]).any()
    assert (summary["paired_triggers_ok_pairs"] < summary["paired_pairs"]).any()
    assert (summary["triggers_ci_high"] > summary["triggers_ci_low"]).all()


def test_an_unknown_summary_column_fails_by_its_name(sweep):
    runs, summary = written(sweep)
    expected = S.recompute(runs, ["rho"], "adaptive", CONFIG["seed"])
    with pytest.raises(AssertionError, match=r"columns that tests/summary_reference.py does not define: "
                                             r"\['diverged_cause_share'\]"):
        S.compare(summary.assign(diverged_cause_share=0.0), expected)
    with pytest.raises(AssertionError, match="triggers_ci_low"):
        S.compare(summary.assign(triggers_ci_low=summary["triggers_ci_low"] + 1), expected)


def _hand_runs():
    """Runs of two event modes and a channel axis: a reference with a grid (paired at
    its first point), a point where every run diverged, one where none settled, one
    without a pair for some replicates, located runs at the cap."""
    rng = np.random.default_rng(3)
    rows = []
    for events in ("grid", "located"):
        for dropout in (0.0, 0.5):
            for mech, grid in (("ref", (1.0, 2.0)), ("ct", (0.1, 0.3, 0.5)), ("open", (np.nan,))):
                for g in grid:
                    for r in range(7 if mech != "ref" else 5):  # replicates 5, 6: no reference run
                        diverged = (mech == "ct" and g == 0.5) or bool(rng.random() < 0.2)
                        settled = not diverged and g != 0.3 and bool(rng.random() < 0.6)
                        rows.append(dict(
                            mechanism=mech, rho=g if mech != "ref" else np.nan, gamma=g if mech == "ref" else np.nan,
                            topology="g", agents=4, dt=0.01, events=events, channel_dropout=dropout, replicate=r,
                            triggers_total=float(rng.integers(4, 400)) if mech != "open" else 0.0,
                            settling_time=float(rng.uniform(0.5, 2.0)) if settled else np.nan,
                            settled=settled, diverged=diverged,
                            final_error=np.inf if diverged else float(rng.uniform(0, 1)),
                            zeno_suspected=events == "located" and bool(rng.random() < 0.3),
                            event_overflow=int(rng.integers(0, 5)) if events == "located" else 0))
    runs = pd.DataFrame(rows)
    runs.loc[runs["zeno_suspected"] == False, "event_overflow"] = 0  # noqa: E712
    return runs


def test_hand_made_runs_give_the_recomputed_summary():
    runs = _hand_runs()
    grid = ["rho", "gamma", "channel_dropout"]
    summary = tables.summarize(runs, grid, "ref", seed=11, paired_on=["channel_dropout"])
    S.compare(summary, S.recompute(runs, grid, "ref", 11, paired_on=["channel_dropout"]))
    # Without a reference, and from a table written before event modes existed.
    old = runs[runs["events"] == "grid"].drop(columns=["events", "zeno_suspected", "event_overflow"])
    S.compare(tables.summarize(old, grid, None, seed=2), S.recompute(old, grid, None, 2))
    assert summary["zeno_suspected_rate"].max() > 0
    everything_diverged = summary[(summary["mechanism"] == "ct") & (summary["rho"] == 0.5)]
    assert (everything_diverged["triggers_ok_median"].isna()).all()


# -- runs.csv against the numpy simulator -------------------------------------------------


def initial_states(seed, replicates, n, span):
    """Replicate r's (x, v, x0, v0) as sweep/plan.py documents it: from
    fold_in(fold_in(key(seed), r), 1), split into a position and a velocity key,
    N + 1 uniforms each in float32, the leader first."""
    out = []
    for r in range(replicates):
        kx, kv = jax.random.split(jax.random.fold_in(jax.random.fold_in(jax.random.key(seed), r), 1))
        pos = np.asarray(jax.random.uniform(kx, (n + 1,), np.float32, -span, span), float)
        vel = np.asarray(jax.random.uniform(kv, (n + 1,), np.float32, -span, span), float)
        out.append((pos[1:], vel[1:], pos[0], vel[0]))
    return [np.array(a) for a in zip(*out)]


def _reference(L, k, x, v, x0, v0, kind, rho):
    """numpy_sim's runs and their spread when the initial positions and velocities
    move by one ulp (up, down, and velocities up): the reference's own conditioning."""
    copies = [(x, v), (np.nextafter(x, np.inf), v), (np.nextafter(x, -np.inf), v), (x, np.nextafter(v, np.inf))]
    b = len(x)
    params = {} if kind == "adaptive" else dict(rho=rho)
    out = numpy_sim.simulate(L, k, np.concatenate([c[0] for c in copies]), np.concatenate([c[1] for c in copies]),
                             np.tile(x0, 4), np.tile(v0, 4), kind, T=CONFIG["T"], dt=CONFIG["dt"], params=params)
    split = {name: np.asarray(value).reshape((4, b) + np.shape(value)[1:]) for name, value in out.items()
             if name != "mechanism_state"}
    split["c"] = np.asarray(out["mechanism_state"][1]).reshape(4, b, -1) if kind == "adaptive" else None
    stable = np.all(split["triggers"] == split["triggers"][0], axis=(0, 2))
    with np.errstate(invalid="ignore"):
        spread = np.nan_to_num(np.max(np.abs(split["final_error"] / split["final_error"][0] - 1), axis=0))
    return {name: (a[0] if a is not None else None) for name, a in split.items()}, stable, spread


def test_rows_agree_with_the_numpy_simulator(sweep):
    import etc_jax as ej

    runs, _ = written(sweep)
    n, T = 6, CONFIG["T"]
    x, v, x0, v0 = initial_states(CONFIG["seed"], CONFIG["replicates"], n, SPAN)
    checked, chattering = 0, []
    for (topology, mech, rho), rows in runs.groupby(["topology", "mechanism", "rho"], dropna=False):
        rows = rows.sort_values("replicate")
        assert rows["replicate"].tolist() == list(range(CONFIG["replicates"]))
        L, k = (np.asarray(a, float) for a in ej.paper_graph(topology.split(":")[1]))
        H = L + np.diag(k)
        ref, stable, spread = _reference(L, k, x, v, x0, v0, mech, rho)
        # What does not depend on the run: the graph and the gain.
        assert (rows["edges"] == np.count_nonzero(np.triu(L, 1))).all() and (rows["informed"] == (k > 0).sum()).all()
        np.testing.assert_allclose(rows["lambda_min_H"], np.linalg.eigvalsh(H)[0], rtol=1e-12)
        np.testing.assert_allclose(rows["lambda_max_H"], np.linalg.eigvalsh(H)[-1], rtol=1e-12)
        gain = np.nan if mech == "adaptive" else spectral_gain(L, k)
        np.testing.assert_allclose(rows["gain"], gain, rtol=1e-12)
        assert (rows["T"] == T).all() and (rows["dt"] == CONFIG["dt"]).all() and (rows["dtype"] == "float64").all()
        # A run whose broadcasts the reference itself changes under a 1-ulp move of
        # its initial state has no count to compare; every other must agree exactly.
        assert stable.sum() >= 10, (topology, mech, rho, stable)
        for i, row in enumerate(rows.itertuples()):
            if not stable[i]:
                continue
            checked += 1
            counts = ref["triggers"][i]
            assert row.triggers_total == counts.sum() and row.triggers_max_agent == counts.max()
            np.testing.assert_allclose(row.broadcast_rate, counts.sum() / (n * T), rtol=1e-12)
            limited = ref["resolution_limited"][i].sum() / counts.sum()
            np.testing.assert_allclose(row.resolution_limited_fraction, limited, rtol=1e-12)
            np.testing.assert_allclose(row.min_inter_event, ref["min_inter_event"][i], rtol=1e-12)
            assert row.settled == ref["settled"][i] and row.diverged == ref["diverged"][i]
            for name in ("settling_time", "diverged_time"):
                np.testing.assert_allclose(getattr(row, name), ref[name][i], rtol=1e-12, err_msg=name)
            # States to ten times the reference's own spread (and 1e-9 at least).
            tol = 1e-9 + 10 * spread[i]
            for name in ("final_error", "max_error", "control_energy"):
                np.testing.assert_allclose(getattr(row, name), ref[name][i], rtol=tol, err_msg=name)
            if mech == "adaptive":
                c = ref["c"][i]
                np.testing.assert_allclose([row.final_c_min, row.final_c_mean, row.final_c_max],
                                           [c.min(), c.mean(), c.max()], rtol=tol)
            if mech != "adaptive" and rho < 1e-3:
                chattering.append(limited)
    assert checked >= 0.9 * len(runs)
    # The chattering point chatters: most of its broadcasts one step after the previous one.
    assert np.median(chattering) > 0.5, chattering


def _shown(value, cell_number):
    """Whether `value` rounds to the number as a table shows it (to its last digit)."""
    import doc_blocks

    return abs(value - float(cell_number)) <= max(doc_blocks.half_unit(cell_number), 1e-12) * (1 + 1e-9)


def test_the_report_tables_show_the_recomputed_numbers(sweep):
    # REPORT.md's table of each block, row by row, against summary.csv as recomputed
    # from runs.csv: rates and Wilson intervals in percent, medians with their
    # bootstrap intervals, e(T), the paired differences and their pairs.
    import doc_blocks
    from etc_jax.sweep import labels, report

    runs, summary = written(sweep)
    meta = json.loads((sweep / "meta.json").read_text())
    text = report.sweep_report(summary, runs, meta, labels.setting_of(meta["config"]), [])
    expected = S.recompute(runs, ["rho"], "adaptive", CONFIG["seed"])
    sections = dict(part.split("\n", 1) for part in text.split("\n### ")[1:])
    for _, row in expected.iterrows():
        label = row["mechanism"] + (f" rho={row['rho']:g}" if pd.notna(row["rho"]) else "")
        lines = [line for line in sections[f"{row['topology']}, N = 6"].splitlines()
                 if line.startswith(f"| {label} |")]
        assert len(lines) == 1, label
        cells = [c.strip() for c in lines[0].strip("|").split("|")][1:]
        wanted = [[row["count"]],
                  [100 * row["settled_rate"], 100 * row["settled_rate_low"], 100 * row["settled_rate_high"]],
                  [100 * row["diverged_rate"], 100 * row["diverged_rate_low"], 100 * row["diverged_rate_high"]]]
        wanted += [[row[f"{p}_median"], row[f"{p}_ci_low"], row[f"{p}_ci_high"]]
                   for p in ("triggers_ok", "triggers_settled", "settling_time")]
        wanted += [[row["final_error_median"]]]
        # The partner of the paired differences (the adaptive ETM where it settles, else
        # the block's cheapest settling point) has "(reference)" in their columns.
        if label != row["paired_with"]:
            wanted += [[row["paired_triggers_ok_median"], row["paired_triggers_ok_ci_low"],
                        row["paired_triggers_ok_ci_high"], row["paired_triggers_ok_pairs"]],
                       [row["paired_settling_median"], row["paired_settling_ci_low"], row["paired_settling_ci_high"],
                        row["paired_settling_pairs"]] if row["paired_settling_pairs"] else [np.nan]]
        else:
            assert cells[-2:] == ["(reference)", "(reference)"]
            cells = cells[:-2]
        assert len(cells) == len(wanted), (label, cells)
        for cell, values in zip(cells, wanted):
            if not np.isfinite(values[0]):
                assert cell == ("inf" if values[0] == np.inf else "n/a"), (label, cell, values)
                continue
            numbers = doc_blocks.NUMBER.findall(cell)
            assert len(numbers) == len(values) and all(_shown(v, n) for v, n in zip(values, numbers)), \
                (label, cell, values)
