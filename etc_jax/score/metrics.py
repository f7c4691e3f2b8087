"""The scorecard's metrics: per case from its runs, and robustness margins per rule.

Every function takes runs.csv rows (`etc_jax.sweep`) and returns long-format rows
(metric, value, ci_low, ci_high, runs). Shares carry 95 % Wilson intervals,
medians 95 % bootstrap intervals (percentile method, seeded, as a sweep's
summary.csv); extremes and percentiles have no interval (NaN).
"""

from __future__ import annotations

import numpy as np
import pandas as pd

from ..reports.stats import rate
from ..sweep.tables import median_interval

__all__ = ["METRICS", "MARGINS", "MARGIN_SHARE", "case_metrics", "margin", "margin_rows"]

# name -> what it measures; the order of the scorecard's rows.
METRICS = {
    "settled_share": "share of runs that settled (tracking error within the tolerance up to T)",
    "diverged_share": "share of runs that diverged",
    "diverged_step_share": "share of runs that diverged because the integrator's step did not resolve the "
                           "dynamics (diverged_cause = step): the step's, not the rule's",
    "zeno_share": "share of runs flagged Zeno-suspect (events accumulating)",
    "settling_time_median": "median settling time over settled runs (s)",
    "broadcast_rate_median": "median broadcasts per agent per second over settled, unflagged runs",
    "min_inter_event_min": "smallest per-run minimum inter-event time over runs that did not diverge (s)",
    "min_inter_event_p05": "5th percentile over runs (not diverged) of the per-run minimum inter-event time (s)",
    "control_energy_median": "median control energy over settled, unflagged runs",
}
# The robustness margins: the channel field of a case's `margin` -> metric name.
MARGINS = {"delay": "delay_margin", "dropout": "dropout_margin"}
MARGIN_SHARE = 0.9  # the settled share a margin must keep


def _row(metric, value, low=np.nan, high=np.nan, runs=0):
    return {"metric": metric, "value": float(value), "ci_low": float(low), "ci_high": float(high), "runs": int(runs)}


def _share(metric, flags):
    r = rate(flags)
    return _row(metric, r.value, r.low, r.high, r.n)


def _median(metric, values, rng):
    values = np.asarray(values, float)
    finite = values[np.isfinite(values)]
    median, low, high = median_interval(finite, rng)
    return _row(metric, median, low, high, finite.size)


def case_metrics(runs: pd.DataFrame, seed: int = 0) -> list[dict]:
    """The rows of `METRICS` over `runs` (every run of one rule on one case)."""
    rng = np.random.default_rng(seed)
    settled = runs["settled"].astype(bool).to_numpy()
    diverged = runs["diverged"].astype(bool).to_numpy()
    zeno = runs["zeno_suspected"].astype(bool).to_numpy()
    good = settled & ~zeno
    gaps = runs["min_inter_event"].to_numpy(float)[~diverged]
    gaps = gaps[np.isfinite(gaps)]  # a run without two events has no inter-event time
    return [
        _share("settled_share", settled),
        _share("diverged_share", diverged),
        _share("diverged_step_share", diverged & (runs["diverged_cause"].astype(object) == "step").to_numpy()),
        _share("zeno_share", zeno),
        _median("settling_time_median", runs["settling_time"].to_numpy(float)[settled], rng),
        _median("broadcast_rate_median", runs["broadcast_rate"].to_numpy(float)[good], rng),
        _row("min_inter_event_min", gaps.min() if gaps.size else np.nan, runs=gaps.size),
        _row("min_inter_event_p05", np.percentile(gaps, 5) if gaps.size else np.nan, runs=gaps.size),
        _median("control_energy_median", runs["control_energy"].to_numpy(float)[good], rng),
    ]


def margin(values, shares, share=MARGIN_SHARE) -> float:
    """The largest tested value up to which the settled share stays >= `share`: the
    values sorted, the last one before the first whose share falls below; 0.0
    where already the smallest value falls below (the margin is below every
    tested value)."""
    best = 0.0
    for value, s in sorted(zip(values, shares)):
        if s < share:
            break
        best = float(value)
    return best


def margin_rows(runs: pd.DataFrame, field: str) -> list[dict]:
    """The margin row of channel `field` (delay, dropout) over a margin case's runs:
    the settled share per tested value of channel_<field>."""
    column = f"channel_{field}"
    groups = runs.groupby(column)["settled"]
    values = groups.mean()
    value = margin(values.index.to_numpy(float), values.to_numpy(float))
    return [_row(MARGINS[field], value, runs=len(runs))]
