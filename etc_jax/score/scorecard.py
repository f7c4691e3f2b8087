"""The scorecard (long format) and the leaderboard (one row per rule).

Cell score of a rule on a case (the figure's colour, docs/benchmark.md):

    score = settled_share * (1 - zeno_share) * min(1, r_best / r)

with r the rule's median broadcasts per agent per second over settled, unflagged
runs and r_best the smallest r on that case among the rules scored together
whose settled share is at least 90 % (among all rules where none is); 0 where the
rule has no settled, unflagged run. A rule that settles everywhere, never flagged,
with the fewest broadcasts scores 1.

Rank (the leaderboard): by the mean cell score over the battery's cases, highest
first; rules whose mean scores agree to 3 decimals share a rank.
"""

from __future__ import annotations

import math

import numpy as np
import pandas as pd

from .metrics import MARGINS, METRICS, case_metrics, margin_rows

__all__ = ["SCORECARD_COLUMNS", "LEADERBOARD_COLUMNS", "GOOD_SHARE", "scorecard_rows", "cell_scores",
           "leaderboard"]

SCORECARD_COLUMNS = ["mechanism", "parameters", "case", "metric", "value", "ci_low", "ci_high", "runs"]
LEADERBOARD_COLUMNS = ["rank", "mechanism", "parameters", "mean_score", "cases", "cases_settled_90",
                       "settled_share_min", "broadcast_rate_median", "zeno_cases", "delay_margin", "dropout_margin"]
GOOD_SHARE = 0.9  # the settled share that makes a rule's broadcast rate a reference (r_best)


def scorecard_rows(results) -> pd.DataFrame:
    """The scorecard of `results` (`protocol.CaseResult`s): `METRICS` per rule and case,
    and the robustness margins on the cases that declare one."""
    rows = []
    for res in results:
        common = {"mechanism": res.entry.label, "parameters": res.parameters, "case": res.case.name}
        rows += [{**common, **row} for row in case_metrics(res.runs, seed=res.case.seed)]
        if res.case.margin is not None:
            rows += [{**common, **row} for row in margin_rows(res.runs, res.case.margin)]
    return pd.DataFrame(rows, columns=SCORECARD_COLUMNS)


def _wide(scorecard: pd.DataFrame, metric: str) -> pd.DataFrame:
    part = scorecard[scorecard["metric"] == metric]
    return part.pivot_table(index="mechanism", columns="case", values="value", aggfunc="first", dropna=False)


def cell_scores(scorecard: pd.DataFrame) -> pd.DataFrame:
    """mechanism x case table of cell scores (module docstring)."""
    settled = _wide(scorecard, "settled_share")
    zeno = _wide(scorecard, "zeno_share").reindex_like(settled)
    rate = _wide(scorecard, "broadcast_rate_median").reindex_like(settled)
    out = pd.DataFrame(0.0, index=settled.index, columns=settled.columns)
    for case in settled.columns:
        r = rate[case]
        good = r[(settled[case] >= GOOD_SHARE) & np.isfinite(r)]
        pool = good if len(good) else r[np.isfinite(r)]
        best = pool.min() if len(pool) else math.nan
        for mech in settled.index:
            rm = r[mech]
            if not math.isfinite(rm):
                continue
            ratio = 1.0 if rm <= best else best / rm
            out.loc[mech, case] = settled.loc[mech, case] * (1.0 - zeno.loc[mech, case]) * ratio
    return out


def leaderboard(scorecard: pd.DataFrame) -> pd.DataFrame:
    """One row per rule, ranked by mean cell score (module docstring)."""
    scores = cell_scores(scorecard)
    settled = _wide(scorecard, "settled_share").reindex_like(scores)
    zeno = _wide(scorecard, "zeno_share").reindex_like(scores)
    rate = _wide(scorecard, "broadcast_rate_median").reindex_like(scores)
    params = scorecard.groupby("mechanism")["parameters"].agg(
        lambda p: p.iloc[0] if p.nunique() == 1 else "per case (scorecard.csv)")
    rows = []
    for mech in scores.index:
        row = {"mechanism": mech, "parameters": params[mech], "mean_score": float(scores.loc[mech].mean()),
               "cases": int(settled.loc[mech].notna().sum()),
               "cases_settled_90": int((settled.loc[mech] >= GOOD_SHARE).sum()),
               "settled_share_min": float(settled.loc[mech].min()),
               "broadcast_rate_median": float(np.nanmedian(rate.loc[mech])) if rate.loc[mech].notna().any()
               else math.nan,
               "zeno_cases": int((zeno.loc[mech] > 0).sum())}
        for field, metric in MARGINS.items():
            part = scorecard[(scorecard["mechanism"] == mech) & (scorecard["metric"] == metric)]["value"]
            row[metric] = float(part.iloc[0]) if len(part) else math.nan
        rows.append(row)
    board = pd.DataFrame(rows)
    board["rank"] = board["mean_score"].round(3).rank(ascending=False, method="min").astype(int)
    board = board.sort_values(["rank", "mechanism"]).reset_index(drop=True)
    return board[LEADERBOARD_COLUMNS]


def metric_names():
    return list(METRICS) + list(MARGINS.values())
