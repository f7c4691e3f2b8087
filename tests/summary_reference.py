"""summary.csv recomputed from runs.csv, written again from its documented definitions.

Nothing here imports etc_jax: this is what `etc_jax.sweep.tables.summarize` is
checked against. The definitions are the README's ("Sweep outputs") and the
bootstrap's seeding in `summarize`'s docstring:

- one row per (mechanism, grid columns, topology, agents, dt, events), in the order
  of each row's first run in runs.csv;
- rates are shares of runs; their 95 % intervals are Wilson's (z = the normal
  distribution's 97.5 % quantile, from scipy);
- `_mean`, `_median`, `_q25`, `_q75` are over the finite values (linear
  interpolation between order statistics);
- every bootstrap interval of a median: 1000 resamples with replacement of the n
  finite values, drawn as `rng.integers(0, n, (1000, n))` (nothing drawn when n = 0),
  the median of each resample, and the 2.5 % and 97.5 % points of those medians;
  `rng = numpy.random.default_rng([seed, i])` for row i, one generator per row,
  its intervals drawn in the order of their columns in the table;
- paired differences: each run minus the partner's run on the same
  (topology, agents, dt, events, channel values, replicate), the partner at its
  first grid point (its first run in runs.csv for that pair). The partner of a
  block (topology, agents, dt, events) is the reference mechanism where one of its
  runs in the block settled; else the cheapest settling point of the block: of the
  points (mechanism and grid values other than the channel's) where at least half
  the runs settled, or if there is none those with one settled run, the lowest
  median broadcasts over its settled runs, the first such point in runs.csv on a
  tie; where no run of the block settled, the reference. `paired_with` names it
  ("ct rho=0.1");
- flagged runs: `zeno_suspected` or `event_overflow` > 0.

Each column (or family of columns) is one small function in `COLUMNS`, in the
table's order. A column of summary.csv that no function defines fails the
comparison (`compare`) and names itself: a column added to the table needs its
definition here.
"""

from __future__ import annotations

import math

import numpy as np
import pandas as pd
from scipy.stats import norm

RESAMPLES = 1000
Z = float(norm.ppf(0.975))
BLOCK = ["topology", "agents", "dt", "events"]


# -- statistics, from their definitions -------------------------------------------------


def percentile(values, q):
    """The q % point of `values` by linear interpolation between order statistics
    (position (n - 1) q / 100 in the sorted values)."""
    x = np.sort(np.asarray(values, float))
    h = (len(x) - 1) * q / 100
    lo = math.floor(h)
    hi = min(lo + 1, len(x) - 1)
    return x[lo] + (h - lo) * (x[hi] - x[lo])


def median(values):
    return percentile(values, 50) if len(values) else np.nan


def finite(values):
    values = np.asarray(values, float)
    return values[np.isfinite(values)]


def bootstrap(values, rng):
    """(low, high): the 95 % percentile interval of the median of the finite values."""
    x = finite(values)
    if x.size == 0:
        return np.nan, np.nan
    rows = rng.integers(0, x.size, (RESAMPLES, x.size))
    medians = np.array([median(x[row]) for row in rows])
    return percentile(medians, 2.5), percentile(medians, 97.5)


def wilson(successes, n):
    """The 95 % Wilson score interval of successes / n."""
    p = successes / n
    centre = (p + Z**2 / (2 * n)) / (1 + Z**2 / n)
    half = Z / (1 + Z**2 / n) * math.sqrt(p * (1 - p) / n + Z**2 / (4 * n**2))
    return max(0.0, centre - half), min(1.0, centre + half)


# -- what a row's columns see ------------------------------------------------------------


class Row:
    """One row's runs (`runs`) and, where the table has a reference, each run
    joined with its reference run (`ref_*` arrays, NaN where there is none)."""

    def __init__(self, runs, reference, ref_runs, pair_keys, rng, partner=None):
        self.runs = runs
        self.reference = reference
        self.partner = partner
        self.rng = rng
        self.paired = ref_runs is not None
        if self.paired:
            index = {key: pos for pos, key in reversed(list(enumerate(_tuples(ref_runs, pair_keys))))}
            found = [index.get(key) for key in _tuples(runs, pair_keys)]
            pick = lambda name, empty: np.array([ref_runs[name].iloc[j] if j is not None else empty  # noqa: E731
                                                 for j in found], dtype=float)
            self.ref_triggers = pick("triggers_total", np.nan)
            self.ref_settling = pick("settling_time", np.nan)
            self.ref_diverged = pick("diverged", np.nan)  # NaN: no pair

    def column(self, name):
        return self.runs[name].to_numpy()

    @property
    def triggers(self):
        return self.column("triggers_total").astype(float)

    @property
    def settled(self):
        return self.column("settled").astype(bool)

    @property
    def diverged(self):
        return self.column("diverged").astype(bool)

    @property
    def flagged(self):
        out = np.zeros(len(self.runs), bool)
        if "zeno_suspected" in self.runs:
            out |= self.column("zeno_suspected").astype(bool)
        if "event_overflow" in self.runs:
            out |= self.column("event_overflow").astype(float) > 0
        return out


def _tuples(frame, keys):
    return [tuple(_key(v) for v in row) for row in frame[keys].itertuples(index=False, name=None)]


def _key(value):
    """A hashable key value in which NaN equals NaN (an empty grid column)."""
    return "nan" if isinstance(value, float) and math.isnan(value) else value


# -- the columns, in the table's order -----------------------------------------------------


def count(row):
    return {"count": len(row.runs)}


def rates(row):
    return {"settled_rate": row.settled.mean(), "diverged_rate": row.diverged.mean()}


def described(prefix, name):
    """`<prefix>_mean`, `_median`, `_q25`, `_q75`, `_ci_low`, `_ci_high` of the finite values."""
    def columns(row):
        x = finite(row.column(name))
        if x.size == 0:
            return dict.fromkeys([f"{prefix}_{s}" for s in ("mean", "median", "q25", "q75", "ci_low", "ci_high")],
                                 np.nan)
        low, high = bootstrap(x, row.rng)
        return {f"{prefix}_mean": x.mean(), f"{prefix}_median": median(x), f"{prefix}_q25": percentile(x, 25),
                f"{prefix}_q75": percentile(x, 75), f"{prefix}_ci_low": low, f"{prefix}_ci_high": high}
    return columns


def reference(row):
    return {"reference": row.reference}


def paired(row):
    """Every pair: broadcasts and settling times, each run minus its reference run."""
    if not row.paired:
        return {}
    d_trig = row.triggers - row.ref_triggers
    d_settle = row.column("settling_time").astype(float) - row.ref_settling
    out = {"paired_pairs": int(np.isfinite(d_trig).sum()), "paired_triggers_median": median(finite(d_trig))}
    out["paired_triggers_ci_low"], out["paired_triggers_ci_high"] = bootstrap(d_trig, row.rng)
    out["paired_settling_pairs"] = int(np.isfinite(d_settle).sum())
    out["paired_settling_median"] = median(finite(d_settle))
    out["paired_settling_ci_low"], out["paired_settling_ci_high"] = bootstrap(d_settle, row.rng)
    return out


def counted_rates(row):
    out = {}
    for name, outcome in (("settled", row.settled), ("diverged", row.diverged)):
        out[f"{name}_count"] = int(outcome.sum())
        out[f"{name}_rate_low"], out[f"{name}_rate_high"] = wilson(int(outcome.sum()), len(outcome))
    return out


def triggers_of(name, pick):
    """`triggers_<name>_median` and its interval, over the runs `pick(row)` selects."""
    def columns(row):
        x = row.triggers[pick(row)]
        low, high = bootstrap(x, row.rng)
        return {f"triggers_{name}_median": median(x), f"triggers_{name}_ci_low": low,
                f"triggers_{name}_ci_high": high}
    return columns


def paired_ok(row):
    """The pairs where neither run diverged (and a pair exists)."""
    if not row.paired:
        return {}
    both = ~row.diverged & (row.ref_diverged == 0)
    d = np.where(both, row.triggers - row.ref_triggers, np.nan)
    x = finite(d)
    low, high = bootstrap(x, row.rng)
    return {"paired_triggers_ok_pairs": int(x.size), "paired_triggers_ok_median": median(x),
            "paired_triggers_ok_ci_low": low, "paired_triggers_ok_ci_high": high}


def final_error(row):
    # Over every run: a diverged run's e(T) is inf.
    return {"final_error_median": float(np.median(row.column("final_error").astype(float)))}


def located_cap(row):
    runs = row.runs
    zeno = runs["zeno_suspected"].to_numpy(bool) if "zeno_suspected" in runs else np.zeros(len(runs), bool)
    overflow = int(runs["event_overflow"].sum()) if "event_overflow" in runs else 0
    return {"zeno_suspected_rate": zeno.mean(), "event_overflow_total": overflow}


def causes(row):
    """diverged_<cause>_count and _rate (share of all the point's runs) for the
    causes "step" and "state"; NaN where runs.csv has no cause column."""
    runs = row.runs
    out = {}
    for name in ("step", "state"):
        if "diverged_cause" not in runs:
            out[f"diverged_{name}_count"] = out[f"diverged_{name}_rate"] = np.nan
            continue
        hits = np.array([str(c) == name for c in runs["diverged_cause"]])
        out[f"diverged_{name}_count"] = int(hits.sum())
        out[f"diverged_{name}_rate"] = hits.sum() / len(runs)
    return out


def flagged(row):
    return {"flagged_count": int(row.flagged.sum()), "flagged_rate": row.flagged.sum() / len(row.runs)}


def paired_with(row):
    return {"paired_with": row.partner or ""} if row.paired else {}


COLUMNS = (
    count,
    rates,
    described("triggers", "triggers_total"),
    described("settling_time", "settling_time"),
    reference,
    paired,
    counted_rates,
    triggers_of("ok", lambda row: ~row.diverged),
    triggers_of("settled", lambda row: row.settled),
    paired_ok,
    final_error,
    located_cap,
    causes,
    flagged,
    triggers_of("ok_unflagged", lambda row: ~row.diverged & ~row.flagged),
    triggers_of("settled_unflagged", lambda row: row.settled & ~row.flagged),
    paired_with,
)


def recompute(runs: pd.DataFrame, grid_columns, reference_label, seed, paired_on=()) -> pd.DataFrame:
    """summary.csv from runs.csv (see the module docstring)."""
    if "events" not in runs:
        runs = runs.assign(events="grid")
    keys = ["mechanism", *grid_columns, *BLOCK]
    pair_keys = ["topology", "agents", "dt", "events", *paired_on, "replicate"]
    paired = reference_label is not None and (runs["mechanism"] == reference_label).any()
    own = [c for c in grid_columns if c not in paired_on]
    order = {}
    for pos, key in enumerate(_tuples(runs, keys)):
        order.setdefault(key, []).append(pos)
    partners = {}
    if paired:
        for block in dict.fromkeys(_tuples(runs, BLOCK)):
            partners[block] = _partner(runs, block, own, reference_label)
    rows = []
    for i, (key, positions) in enumerate(order.items()):
        group = runs.iloc[positions]
        label, ref_runs = partners.get(_tuples(group.iloc[:1], BLOCK)[0], (None, None)) if paired else (None, None)
        if paired and ref_runs is None:
            ref_runs = runs.iloc[:0]
        row = Row(group, reference_label, ref_runs, pair_keys, np.random.default_rng([seed, i]), label)
        out = {name: group[name].iloc[0] for name in keys}
        for definition in COLUMNS:
            out.update(definition(row))
        rows.append(out)
    return pd.DataFrame(rows)


def _partner(runs, block, own, reference_label):
    """(label, runs) of the point a block's paired differences are against (module docstring)."""
    in_block = np.array([t == block for t in _tuples(runs, BLOCK)])
    runs = runs[in_block]
    mine = runs[runs["mechanism"] == reference_label]
    if len(mine) == 0:
        return None, None
    if mine["settled"].astype(bool).any():
        return reference_label, mine
    points = {}
    for pos, point in enumerate(_tuples(runs, ["mechanism", *own])):
        points.setdefault(point, []).append(pos)
    half, some = [], []
    for point, positions in points.items():
        settled = runs["settled"].iloc[positions].astype(bool).to_numpy()
        if not settled.any():
            continue
        cost = median(runs["triggers_total"].iloc[positions].to_numpy(float)[settled])
        (half if settled.sum() * 2 >= len(settled) else some).append((cost, point))
    candidates = half or some
    if not candidates:
        return reference_label, mine
    best = candidates[0]
    for candidate in candidates[1:]:
        if candidate[0] < best[0]:
            best = candidate
    point = best[1]
    pick = [t == point for t in _tuples(runs, ["mechanism", *own])]
    label = " ".join([str(point[0])] + [f"{name}={value:g}" for name, value in zip(own, point[1:])
                                         if value != "nan"])
    return label, runs[np.array(pick)]


def compare(written: pd.DataFrame, expected: pd.DataFrame, rtol=1e-12, atol=1e-12):
    """Every column and row of `written` (summary.csv as read back) against
    `expected` (`recompute`); a column only one of them has is an error that
    names it."""
    unknown = [c for c in written.columns if c not in expected.columns]
    assert not unknown, (f"summary.csv has columns that tests/summary_reference.py does not define: {unknown}; "
                         "add their definition to COLUMNS there")
    missing = [c for c in expected.columns if c not in written.columns]
    assert not missing, f"summary.csv lacks the documented columns {missing}"
    assert list(written.columns) == list(expected.columns), "summary.csv's columns are not in the documented order"
    assert len(written) == len(expected), f"{len(written)} rows written, {len(expected)} expected"
    for name in expected.columns:
        a, b = written[name].to_numpy(), expected[name].to_numpy()
        if pd.api.types.is_numeric_dtype(written[name]) and pd.api.types.is_numeric_dtype(expected[name]) \
                and not pd.api.types.is_bool_dtype(written[name]):
            x, y = a.astype(float), b.astype(float)
            with np.errstate(invalid="ignore"):
                same = (np.isnan(x) & np.isnan(y)) | (x == y) | (np.abs(x - y) <= atol + rtol * np.abs(y))
        else:
            same = np.array([(x == y) or (pd.isna(x) and pd.isna(y)) for x, y in zip(a, b)])
        if not same.all():
            i = int(np.flatnonzero(~same)[0])
            raise AssertionError(f"summary.csv's {name} is not its definition's in {int((~same).sum())} of "
                                 f"{len(same)} rows (row {i}: written {a[i]!r}, defined {b[i]!r})")
