"""REPORT.md states its conclusion, by rules drawn from the table, and keeps runs
flagged at the event cap apart; summary.csv's flagged share, unflagged medians and
paired partner. Small hand-made tables (no simulation)."""

import numpy as np
import pandas as pd
import pytest

from etc_jax.sweep import report, tables
import summary_reference as S
import synthetic_points as P

RERUN = 'rerun with method = "dopri5" or a smaller dt'
CONFIG = dict(seed=0, T=20.0, dt=[0.001], mechanisms=[], topologies=[], initial_position=[-1, 1],
              initial_velocity=[-1, 1], dynamics_model="pendulum", dynamics_fixed={}, dynamics_drawn={})
KINDS = {"ct": "constant_threshold", "adaptive": "adaptive", "open_loop": "open_loop"}


def runs_of(summary, gain=np.nan, lambda_max=4.0):
    """A runs table the report can read the kinds, gains and divergences from."""
    rows = []
    for _, p in summary.iterrows():
        for r in range(int(p["count"])):
            rows.append(dict(mechanism=p["mechanism"], rho=p["rho"], topology=p["topology"], agents=p["agents"],
                             dt=p["dt"], events=p["events"], replicate=r, kind=KINDS[p["mechanism"]],
                             gain=gain if p["mechanism"] == "ct" else np.nan, lambda_max_H=lambda_max,
                             diverged=r < p["diverged_count"]))
    return pd.DataFrame(rows)


def block_text(summary, runs=None, setting=P.SETTING):
    text = report.sweep_report(summary, runs_of(summary) if runs is None else runs, dict(config=CONFIG), setting, [])
    return text[text.index("## Results by block"):].split("\n### ", 1)[1]


def opening(text):
    """The paragraph that opens a block (after the step warning, if any)."""
    paragraphs = text.split("\n\n")[1:]
    return next(p for p in paragraphs if not p.startswith("- "))


def row_cells(text, label):
    lines = text.splitlines()
    header = next(line for line in lines if line.startswith("| mechanism |"))
    (line,) = [line for line in lines if line.startswith(f"| {label} |")]
    split = lambda s: [c.strip() for c in s.strip().strip("|").split("|")]  # noqa: E731
    return dict(zip(split(header), split(line)))


# -- the conclusion ------------------------------------------------------------------------


def test_a_block_opens_with_which_settle_the_cheapest_and_which_never_settle():
    summary = P.issue_block()
    text = block_text(summary)
    first = opening(text)
    assert text.split("\n\n")[1] == first  # nothing before it but the heading
    # The rule, from the table: the settling points; the cheapest of those where at least
    # half the runs settle (rho = 0.05: 6000 against 90000 and 40000; rho = 0.1 settles
    # in 20 of 64); never settling, the adaptive ETM, whose e(T) 1.1 is within a factor
    # of 2 of the open loop's 1.2.
    settles = summary[summary["settled_count"] > 0]
    assert list(settles["rho"]) == [0.01, 0.02, 0.05, 0.1]
    half = summary[summary["settled_count"] >= 32]
    cheapest = half.loc[half["triggers_settled_median"].idxmin()]
    assert cheapest["rho"] == 0.05
    sentences = first.split(". ")
    assert sentences[0] == "Settles in some runs: ct at rho = 0.01, 0.02, 0.05, 0.1"
    assert sentences[1].startswith("The cheapest of the points where at least 50 % of runs settle is "
                                   "**ct rho=0.05**: a median 6000 [5400, 6600] broadcasts over its settled runs, "
                                   "which are 62 % of its runs")
    # Its median mixes flagged runs: said, with the median without them.
    assert "10 of its 64 runs are flagged at the event cap; 7000 [6300, 7700] without them" in sentences[1]
    assert ("Never settles: adaptive (median e(T) 1.1, where the open loop ends, 1.2: within T it does no better "
            "than no control)") in first
    assert "open_loop" not in first.split("Never settles:")[1].split(".")[0]


@pytest.mark.parametrize("error, words", [(1.1, "where the open loop ends"), (0.3, "below the open loop's 1.2"),
                                          (5.0, "above the open loop's 1.2"), (np.inf, "diverges in most runs")])
def test_a_mechanism_that_never_settles_is_placed_against_the_open_loop(error, words):
    summary = P.issue_block()
    pick = summary["mechanism"] == "adaptive"
    summary.loc[pick, "final_error_median"] = error
    if np.isinf(error):
        summary.loc[pick, ["diverged_count", "diverged_rate"]] = [40, 40 / 64]
    never = opening(block_text(summary)).split("Never settles: ", 1)[1]
    assert never.startswith("adaptive") and words in never.split("). ")[0], never


def test_no_settled_run_is_said_and_the_reference_is_not_praised():
    summary = P.table([P.point("ct", r, settled=0, triggers=100 / r, final_error=0.2) for r in (0.05, 0.1)]
                      + [P.point("adaptive", triggers=12.0, final_error=1.1),
                         P.point("open_loop", triggers=0.0, final_error=1.2)])
    first = opening(block_text(summary))
    assert first.startswith("No run settled, under any mechanism.")
    assert "The reference, adaptive, never settles here, and neither does any other point" in first


def test_paired_differences_are_against_the_cheapest_settling_point_where_the_reference_never_settles():
    summary = P.issue_block().assign(paired_with="ct rho=0.05")
    text = block_text(summary)
    assert ("The reference, adaptive, never settles here, so paired differences are taken against the cheapest "
            "settling point, ct rho=0.05, instead.") in opening(text)
    cells = row_cells(text, "ct rho=0.05")
    assert cells["broadcasts - ct rho=0.05 (pairs)"] == "(reference)"
    assert "broadcasts - adaptive (pairs)" not in text
    # Where the reference settles it stays the reference.
    settling = P.issue_block().assign(paired_with="adaptive")
    settling.loc[settling["mechanism"] == "adaptive", ["settled_count", "settled_rate"]] = [8, 8 / 64]
    text = block_text(settling)
    assert row_cells(text, "adaptive")["broadcasts - adaptive (pairs)"] == "(reference)"
    assert "cheapest settling point" not in opening(text)


# -- what to try next ------------------------------------------------------------------------


def _diverging(step=0):
    """A realistic config: small world, 20 agents, rho in {0.05, 0.1, 0.2}, 60-64 of 64
    runs diverged at every rho with the default gain of about 20."""
    return P.table([P.point("ct", r, diverged=d, step=min(step, d), triggers=50.0)
                    for r, d in ((0.05, 60), (0.1, 63), (0.2, 64))]
                   + [P.point("adaptive", settled=30, triggers=12.0), P.point("open_loop", triggers=0.0)])


def test_a_rule_that_diverges_at_every_rho_is_told_to_try_a_lower_rho_and_a_smaller_gain():
    summary = _diverging()
    # dt a lambda_max = 0.001 * 20 * 4 = 0.08: the step resolves the coupling, no smaller dt advised.
    first = opening(block_text(summary, runs_of(summary, gain=20.0)))
    assert ("ct diverges in most runs at every grid value: try a lower rho range (below 0.05) or a smaller `gain` "
            "(its runs use a median gain of 20;") in first
    assert "smaller dt" not in first
    # dt a lambda_max = 0.001 * 800 * 4 = 3.2 > 2: a smaller dt first.
    first = opening(block_text(summary, runs_of(summary, gain=800.0)))
    assert "ct diverges in most runs at every grid value: try a smaller dt (dt a lambda_max(H) is 3.20" in first


def test_divergences_of_the_step_say_rerun_first():
    summary = _diverging(step=60)
    text = block_text(summary, runs_of(summary, gain=20.0))
    assert text.split("\n\n")[1].startswith("- **Divergences of the integrator's step**")
    first = opening(text)
    assert f"ct diverges in most runs at every grid value: first {RERUN}, then try a lower rho range" in first


def test_a_threshold_that_never_settles_on_the_grid_is_told_lower_rho_and_located_events():
    summary = P.table([P.point("ct", r, settled=0, triggers=100 / r, final_error=0.05) for r in (0.05, 0.1)]
                      + [P.point("adaptive", settled=40, triggers=12.0), P.point("open_loop", triggers=0.0)])
    first = opening(block_text(summary))
    assert "ct never settles at any grid value: try a lower rho range (below 0.05) or located events" in first
    located = opening(block_text(summary.assign(events="located")))
    assert "located events" not in located and "try a lower rho range (below 0.05)." in located


def test_no_advice_where_a_rule_works_somewhere():
    first = opening(block_text(P.issue_block()))
    assert " try " not in first.replace("adaptive never settles: try", "")  # only the adaptive ETM's
    assert "ct never settles" not in first and "ct diverges" not in first


# -- flagged runs ------------------------------------------------------------------------------


def test_the_table_shows_the_flagged_share_and_marks_every_median_that_includes_flagged_runs():
    summary = P.issue_block().assign(paired_with="adaptive")
    summary.loc[summary["mechanism"] == "adaptive", ["settled_count", "settled_rate"]] = [8, 8 / 64]
    summary["paired_triggers_ok_median"] = 5.0
    summary["paired_triggers_ok_pairs"] = 64
    text = block_text(summary)
    flagged = row_cells(text, "ct rho=0.05")
    assert flagged["flagged"] == "10 (16 %)"
    assert flagged["broadcasts (not diverged)"].endswith(report.FLAGGED_MARK)
    assert flagged["broadcasts (settled)"].endswith(report.FLAGGED_MARK)
    assert flagged["broadcasts - adaptive (pairs)"].endswith(report.FLAGGED_MARK)
    assert flagged["broadcasts (not diverged, unflagged)"].startswith("7000 [6300, 7700]")
    clean = row_cells(text, "ct rho=0.01")
    assert clean["flagged"] == "0 (0 %)" and not any(c.endswith(report.FLAGGED_MARK) for c in clean.values())
    assert report.FLAGGED_NOTE in text
    assert "Flagged at the event cap (`zeno_suspected` or `event_overflow`): ct at rho = 0.05 (10 of 64 runs)" in text


def test_a_block_without_flagged_runs_has_no_flagged_columns():
    summary = P.issue_block()
    summary["flagged_count"], summary["flagged_rate"] = 0, 0.0
    text = block_text(summary)
    assert "flagged" not in text.split("\n| mechanism |")[1].splitlines()[0]
    assert report.FLAGGED_MARK not in text


# -- summary.csv ---------------------------------------------------------------------------------


def _runs():
    """A block where the reference never settles: ct at rho 0.1 settles in 3 of 4 runs
    with 40, 60, 80 broadcasts (median 60), at rho 0.2 in 2 of 4 with 10, 30 (median 20,
    the cheapest of the points where half settle), at rho 0.3 in 1 of 4 with 5 (cheaper,
    but below half). Replicate 0 at rho 0.2 is zeno_suspected, replicate 1 overflowed."""
    rows = []
    for r in range(4):
        rows.append(dict(mechanism="ref", rho=np.nan, replicate=r, triggers_total=12.0 + r, settled=False,
                         settling_time=np.nan, diverged=False))
    for rho, counts, settled in ((0.1, [40, 60, 80, 100], [1, 1, 1, 0]), (0.2, [10, 30, 50, 70], [1, 1, 0, 0]),
                                 (0.3, [5, 90, 95, 99], [1, 0, 0, 0])):
        for r, (c, s) in enumerate(zip(counts, settled)):
            rows.append(dict(mechanism="ct", rho=rho, replicate=r, triggers_total=float(c), settled=bool(s),
                             settling_time=1.0 + r if s else np.nan, diverged=False))
    runs = pd.DataFrame(rows).assign(topology="g", agents=4, dt=0.01, events="located", final_error=0.1,
                                     zeno_suspected=False, event_overflow=0)
    pick = runs["rho"] == 0.2
    runs.loc[pick & (runs["replicate"] == 0), "zeno_suspected"] = True
    runs.loc[pick & (runs["replicate"] == 1), "event_overflow"] = 3
    return runs


def test_summary_keeps_flagged_runs_apart_and_pairs_against_the_cheapest_settling_point():
    runs = _runs()
    summary = tables.summarize(runs, ["rho"], "ref", seed=4)
    S.compare(summary, S.recompute(runs, ["rho"], "ref", 4))
    by = summary.set_index(pd.Index([f"{m} {r:g}" for m, r in zip(summary["mechanism"], summary["rho"])]))
    assert (summary["paired_with"] == "ct rho=0.2").all()
    # ct at 0.1 minus ct at 0.2, replicate by replicate: 30, 30, 30, 30.
    assert by.loc["ct 0.1", "paired_triggers_median"] == 30 and by.loc["ct 0.1", "paired_pairs"] == 4
    assert by.loc["ref nan", "paired_triggers_median"] == np.median([2, -17, -36, -55])  # 12, 13, 14, 15 less 10, 30, 50, 70
    # Settling times of pairs where both settled: rho 0.1 against 0.2, replicates 0 and 1: 0 and 0.
    assert by.loc["ct 0.1", "paired_settling_pairs"] == 2 and by.loc["ct 0.1", "paired_settling_median"] == 0
    flagged = by.loc["ct 0.2"]
    assert flagged["flagged_count"] == 2 and flagged["flagged_rate"] == 0.5
    assert flagged["triggers_ok_median"] == 40 and flagged["triggers_ok_unflagged_median"] == 60
    assert flagged["triggers_settled_median"] == 20 and np.isnan(flagged["triggers_settled_unflagged_median"])
    assert by.loc["ct 0.1", "flagged_count"] == 0
    assert by.loc["ct 0.1", "triggers_ok_unflagged_median"] == by.loc["ct 0.1", "triggers_ok_median"]


def test_a_reference_that_settles_stays_the_partner():
    runs = _runs()
    runs.loc[(runs["mechanism"] == "ref") & (runs["replicate"] == 3), ["settled", "settling_time"]] = [True, 2.0]
    summary = tables.summarize(runs, ["rho"], "ref", seed=4)
    S.compare(summary, S.recompute(runs, ["rho"], "ref", 4))
    assert (summary["paired_with"] == "ref").all()
    # Below half everywhere: the cheapest point with a settled run (rho 0.3, 5 broadcasts).
    few = _runs()
    few.loc[few["mechanism"] == "ct", "settled"] = few.loc[few["mechanism"] == "ct", "replicate"] == 0
    summary = tables.summarize(few, ["rho"], "ref", seed=4)
    S.compare(summary, S.recompute(few, ["rho"], "ref", 4))
    assert (summary["paired_with"] == "ct rho=0.3").all()
