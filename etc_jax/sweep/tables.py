"""Long-format tables of a sweep: runs, agents, summary.

`run_rows` and `agent_rows` turn one chunk's results into rows; `summarize`
aggregates the runs table per mechanism, grid point and topology. The columns are
documented in the README ("Sweep outputs").
"""

from __future__ import annotations

import numpy as np
import pandas as pd

from ..reports.stats import rate

__all__ = ["RUN_COLUMNS", "AGENT_COLUMNS", "run_rows", "agent_rows", "summarize", "median_interval", "BOOTSTRAP_RESAMPLES",
           "partner_label"]

# The columns, in order; parameter columns go after `mechanism`.
RUN_COLUMNS = [
    "sweep", "mechanism", "replicate", "topology", "agents", "edges", "informed", "lambda_min_H",
    "gain", "triggers_total", "triggers_max_agent", "broadcast_rate", "min_inter_event",
    "resolution_limited_fraction", "settled", "settling_time", "final_error", "max_error",
    "diverged", "control_energy", "T", "dt", "dtype",
    # added: what the mechanism is, how the topology was drawn, when a run blew up,
    # and the graph's fastest mode (whether dt resolves it: see the README, "Sweeps")
    "kind", "family", "redraws", "repaired", "diverged_time", "lambda_max_H",
    # added: when triggers were checked (grid or located events), and whether the
    # cap of located events per step was reached (README, "Located events")
    "events", "zeno_suspected", "event_overflow",
    # added: why a run diverged ("" where it did not; "step": the integrator's step
    # did not resolve the dynamics, "state": the solution grew past the bound with
    # the step resolved) and the grid steps where method = "dopri5" forced a
    # sub-step that failed its tolerance (docs/integration.md)
    "diverged_cause", "unresolved_steps",
]
AGENT_COLUMNS = ["mechanism", "topology", "agents", "dt", "replicate", "agent", "triggers",
                 "resolution_limited", "informed", "leader_weight", "degree", "weighted_degree", "diverged",
                 "events"]
BOOTSTRAP_RESAMPLES = 1000
# A mechanism's own final metrics (`Mechanism.final_metrics`, e.g. the adaptive
# ETM's c and d) go after these columns: in runs.csv as final_<name>_min, _mean and
# _max over agents, in agents.csv as final_<name> (a metric with one value per run
# is final_<name> in runs.csv only). Rows of mechanisms without the metric are empty.
FINAL_PREFIX = "final_"


def _final_metrics(res, n):
    """name -> (n, N) per-agent or (n,) per-run values of the mechanism's final metrics."""
    out = {}
    for name in sorted(getattr(res, "extra", None) or {}):
        value = np.asarray(res.extra[name], float)
        out[name] = value.reshape(n, -1) if value.ndim > 1 else value.reshape(n)
    return out


def _final_run_columns(metrics):
    out = {}
    for name, value in metrics.items():
        if value.ndim == 1:
            out[f"{FINAL_PREFIX}{name}"] = value
        else:
            out[f"{FINAL_PREFIX}{name}_min"] = value.min(axis=1)
            out[f"{FINAL_PREFIX}{name}_mean"] = value.mean(axis=1)
            out[f"{FINAL_PREFIX}{name}_max"] = value.max(axis=1)
    return out


def _final_agent_columns(metrics, n_agents):
    return {f"{FINAL_PREFIX}{name}": value.ravel() for name, value in metrics.items()
            if value.ndim == 2 and value.shape[1] == n_agents}


def _params_frame(param_columns, params, n):
    out = {}
    for name in param_columns:
        value = params.get(name)
        if value is None:
            out[name] = np.full(n, np.nan)
        else:
            value = np.asarray(value, float)
            # Per-agent parameters are recorded as their mean over agents.
            out[name] = value.reshape(n, -1).mean(axis=1) if value.ndim > 1 else value
    return out


def run_rows(*, sweep, label, kind, topology, family, dt, T, dtype, replicates, params,
             param_columns, res, info, with_lost=False, events="grid") -> pd.DataFrame:
    triggers = np.asarray(res.triggers)
    n_agents = triggers.shape[1]
    total = triggers.sum(axis=1)
    limited = np.asarray(res.resolution_limited).sum(axis=1)
    with np.errstate(invalid="ignore", divide="ignore"):
        limited_fraction = np.where(total > 0, limited / np.maximum(total, 1), np.nan)
    n = len(total)
    data = {
        "sweep": sweep,
        "mechanism": label,
        **_params_frame(param_columns, params, n),
        "replicate": np.asarray(replicates),
        "topology": topology,
        "agents": n_agents,
        "edges": info["edges"],
        "informed": info["informed"],
        "lambda_min_H": info["lambda_min_H"],
        "lambda_max_H": info["lambda_max_H"],
        "gain": np.asarray(res.gain, float),
        "triggers_total": total,
        "triggers_max_agent": triggers.max(axis=1),
        "broadcast_rate": total / (n_agents * T),
        "min_inter_event": np.asarray(res.min_inter_event, float),
        "resolution_limited_fraction": limited_fraction,
        "settled": np.asarray(res.settled),
        "settling_time": np.asarray(res.settling_time, float),
        "final_error": np.asarray(res.final_error, float),
        "max_error": np.asarray(res.max_error, float),
        "diverged": np.asarray(res.diverged),
        "control_energy": np.asarray(res.control_energy, float),
        "T": T,
        "dt": dt,
        "dtype": dtype,
        "kind": kind,
        "family": family,
        "redraws": info["redraws"],
        "repaired": info["repaired"],
        "diverged_time": np.asarray(res.diverged_time, float),
        "events": events,
        "zeno_suspected": np.asarray(res.zeno_suspected, bool),
        "event_overflow": np.asarray(res.event_overflow, np.int64),
        "diverged_cause": np.asarray(res.diverged_cause, str),
        "unresolved_steps": np.asarray(res.unresolved_steps, np.int64),
    }
    final = _final_run_columns(_final_metrics(res, n))
    # With a channel: the broadcasts it lost (total over agents), after the columns.
    lost = {"lost": np.asarray(res.lost).sum(axis=1)} if with_lost else {}
    frame = pd.DataFrame({**data, **lost, **final})
    return frame[RUN_COLUMNS[:2] + list(param_columns) + RUN_COLUMNS[2:] + list(lost) + list(final)]


def agent_rows(*, label, topology, dt, replicates, params, param_columns, res, info,
               with_lost=False, events="grid") -> pd.DataFrame:
    triggers = np.asarray(res.triggers)
    n, n_agents = triggers.shape
    repeat = lambda a: np.repeat(np.asarray(a), n_agents)  # noqa: E731
    params_per_run = _params_frame(param_columns, params, n)
    data = {
        "mechanism": label,
        **{name: repeat(col) for name, col in params_per_run.items()},
        "topology": topology,
        "agents": n_agents,
        "dt": dt,
        "replicate": repeat(replicates),
        "agent": np.tile(np.arange(1, n_agents + 1), n),
        "triggers": triggers.ravel(),
        "resolution_limited": np.asarray(res.resolution_limited).ravel(),
        "informed": (info["leader_weight"] > 0).ravel(),
        "leader_weight": info["leader_weight"].ravel(),
        "degree": info["degree"].ravel(),
        "weighted_degree": info["weighted_degree"].ravel(),
        "diverged": repeat(res.diverged),
        "events": events,
    }
    final = _final_agent_columns(_final_metrics(res, n), n_agents)
    lost = {"lost": np.asarray(res.lost).ravel()} if with_lost else {}
    frame = pd.DataFrame({**data, **lost, **final})
    return frame[AGENT_COLUMNS[:1] + list(param_columns) + AGENT_COLUMNS[1:] + list(lost) + list(final)]


def _bootstrap_median(values, rng):
    values = values[np.isfinite(values)]
    if values.size == 0:
        return np.nan, np.nan
    idx = rng.integers(0, values.size, (BOOTSTRAP_RESAMPLES, values.size))
    medians = np.median(values[idx], axis=1)
    return tuple(np.percentile(medians, [2.5, 97.5]))


def _describe(prefix, values, rng):
    finite = values[np.isfinite(values)]
    if finite.size == 0:
        stats = dict.fromkeys(["mean", "median", "q25", "q75", "ci_low", "ci_high"], np.nan)
    else:
        low, high = _bootstrap_median(finite, rng)
        stats = {
            "mean": finite.mean(),
            "median": np.median(finite),
            "q25": np.percentile(finite, 25),
            "q75": np.percentile(finite, 75),
            "ci_low": low,
            "ci_high": high,
        }
    return {f"{prefix}_{k}": v for k, v in stats.items()}


def summarize(runs: pd.DataFrame, grid_columns, reference: str | None, seed: int,
              paired_on=()) -> pd.DataFrame:
    """Per mechanism, grid point, topology, agent count, dt and event mode: rates,
    quantiles, 95% bootstrap intervals of the median (percentile method, seeded),
    and the paired difference against `reference` on the same replicates (in the
    same event mode, and at the same values of the columns `paired_on`, e.g. the
    channel's). In a block where `reference` never settles the differences are
    taken against the block's cheapest settling point instead (`_partners`); the
    column `paired_with` names the point they are against.

    Rows come in the order of their first run in `runs`. Row i's bootstrap draws
    come from `numpy.random.default_rng([seed, i])`, one generator per row, its
    intervals drawn in the order of their columns in the table; an interval of n
    finite values draws `rng.integers(0, n, (BOOTSTRAP_RESAMPLES, n))` (nothing when
    n = 0), takes the median of each resample and the 2.5 and 97.5 percentiles of
    those (numpy's linear interpolation). tests/summary_reference.py recomputes the
    table from these definitions."""
    if "events" not in runs:  # a table written before located events existed
        runs = runs.assign(events="grid")
    keys = ["mechanism", *grid_columns, "topology", "agents", "dt", "events"]
    pair_keys = ["topology", "agents", "dt", "events", *paired_on, "replicate"]
    paired = reference is not None and bool((runs["mechanism"] == reference).any())
    partners = _partners(runs, grid_columns, reference, pair_keys, paired_on) if paired else {}
    rows = []
    for i, (key, group) in enumerate(runs.groupby(keys, dropna=False, sort=False)):
        rng = np.random.default_rng([seed, i])
        row = dict(zip(keys, key))
        partner, ref = partners.get(tuple(row[k] for k in BLOCK_KEYS), (None, None))
        row["count"] = len(group)
        row["settled_rate"] = group["settled"].mean()
        row["diverged_rate"] = group["diverged"].mean()
        row.update(_describe("triggers", group["triggers_total"].to_numpy(float), rng))
        row.update(_describe("settling_time", group["settling_time"].to_numpy(float), rng))
        row["reference"] = reference
        if paired:
            # A block without a reference run pairs nothing (NaN, no pairs).
            ref = ref if ref is not None else runs.iloc[:0][pair_keys + _PAIRED]
            joined = group.merge(ref, on=pair_keys, how="left", suffixes=("", "_ref"))
            d_trig = (joined["triggers_total"] - joined["triggers_total_ref"]).to_numpy(float)
            d_settle = (joined["settling_time"] - joined["settling_time_ref"]).to_numpy(float)
            row["paired_pairs"] = int(np.isfinite(d_trig).sum())
            row["paired_triggers_median"] = np.nanmedian(d_trig) if np.isfinite(d_trig).any() else np.nan
            row["paired_triggers_ci_low"], row["paired_triggers_ci_high"] = _bootstrap_median(d_trig, rng)
            row["paired_settling_pairs"] = int(np.isfinite(d_settle).sum())
            row["paired_settling_median"] = np.nanmedian(d_settle) if np.isfinite(d_settle).any() else np.nan
            row["paired_settling_ci_low"], row["paired_settling_ci_high"] = _bootstrap_median(d_settle, rng)
        # Added after the columns above (same generator, drawn later, so those stay as
        # they were): the counts behind the rates with their Wilson intervals, and the
        # broadcasts of the runs whose count means something: a diverged run stops
        # broadcasting when it blows up, so it is left out of `triggers_ok_*`.
        settled = group["settled"].to_numpy(bool)
        diverged = group["diverged"].to_numpy(bool)
        for name, outcome in (("settled", settled), ("diverged", diverged)):
            r = rate(outcome)
            row[f"{name}_count"] = r.successes
            row[f"{name}_rate_low"], row[f"{name}_rate_high"] = r.low, r.high
        triggers = group["triggers_total"].to_numpy(float)
        for name, pick in (("ok", ~diverged), ("settled", settled)):
            values = triggers[pick]
            row[f"triggers_{name}_median"] = np.median(values) if values.size else np.nan
            row[f"triggers_{name}_ci_low"], row[f"triggers_{name}_ci_high"] = _bootstrap_median(values, rng)
        if paired:
            # The paired broadcasts on the same footing as `triggers_ok_*`: the pairs where
            # neither run diverged (`paired_triggers_*` above keeps every pair, a run that
            # blew up counted up to its blow-up).
            diverged_ref = joined["diverged_ref"].fillna(True).astype(bool).to_numpy()  # no pair: left out
            d_ok = np.where(~joined["diverged"].astype(bool).to_numpy() & ~diverged_ref, d_trig, np.nan)
            row["paired_triggers_ok_pairs"] = int(np.isfinite(d_ok).sum())
            (row["paired_triggers_ok_median"], row["paired_triggers_ok_ci_low"],
             row["paired_triggers_ok_ci_high"]) = median_interval(d_ok, rng)
        row["final_error_median"] = np.median(group["final_error"].to_numpy(float))
        # Located events: the share of runs that reached the cap of events per step
        # at least once, and the grid steps where it happened, over all runs.
        zeno = group["zeno_suspected"].to_numpy(bool) if "zeno_suspected" in group else np.zeros(len(group), bool)
        row["zeno_suspected_rate"] = zeno.mean()
        row["event_overflow_total"] = (int(group["event_overflow"].sum()) if "event_overflow" in group else 0)
        # Why runs diverged (docs/integration.md, "Divergence causes"): the count and
        # share of each cause; NaN for a table written before the cause was recorded.
        # (An empty cause reads back from a CSV as NaN, "nan" as text.)
        cause = group["diverged_cause"].astype(str) if "diverged_cause" in group else None
        for name in ("step", "state"):
            if cause is None:
                row[f"diverged_{name}_count"], row[f"diverged_{name}_rate"] = np.nan, np.nan
            else:
                hits = (cause == name).to_numpy()
                row[f"diverged_{name}_count"] = int(hits.sum())
                row[f"diverged_{name}_rate"] = hits.mean()
        # Added last (drawn last, so the columns above stay as they were): runs whose
        # counts measure the event cap rather than the rule (`flagged`: zeno_suspected,
        # or a step where the located events overflowed the cap), and the broadcast
        # medians over the runs that are not flagged.
        flagged = zeno.copy()
        if "event_overflow" in group:
            flagged |= group["event_overflow"].to_numpy(float) > 0
        row["flagged_count"] = int(flagged.sum())
        row["flagged_rate"] = flagged.mean()
        for name, pick in (("ok", ~diverged & ~flagged), ("settled", settled & ~flagged)):
            (row[f"triggers_{name}_unflagged_median"], row[f"triggers_{name}_unflagged_ci_low"],
             row[f"triggers_{name}_unflagged_ci_high"]) = median_interval(triggers[pick], rng)
        if paired:
            row["paired_with"] = partner if partner is not None else ""
        rows.append(row)
    return pd.DataFrame(rows)


BLOCK_KEYS = ["topology", "agents", "dt", "events"]
# What a pair needs of its partner run.
_PAIRED = ["triggers_total", "settling_time", "diverged"]


def _same(frame, name, value):
    """Rows of `frame` where column `name` is `value` (NaN equal to NaN)."""
    column = frame[name]
    return np.array(column.isna() if pd.isna(value) else column == value, bool)


def partner_label(mechanism, values: dict) -> str:
    """'constant_threshold rho=0.1': a mechanism at its grid values (those not NaN)."""
    parts = [f"{name}={value:g}" for name, value in values.items() if not pd.isna(value)]
    return " ".join([str(mechanism), *parts])


def _partners(runs, grid_columns, reference, pair_keys, paired_on):
    """Per block (BLOCK_KEYS values): (the label of the point that paired
    differences are taken against, its runs), or (None, None) where the block has no
    such point.

    The partner is the configured `reference` (at its first grid point) where it
    settles in at least one run of the block. Where it never settles, differences
    against it compare with a rule that does not work, so the partner is the block's
    cheapest settling point: among the points (mechanism and grid values, the
    channel values `paired_on` aside) where at least half the runs settle, else
    among those with a settled run, the one with the fewest median broadcasts over
    its settled runs (the first in table order on a tie). Where no point settles,
    the reference stays."""
    own = [c for c in grid_columns if c not in paired_on]
    out = {}
    for block, runs_b in runs.groupby(BLOCK_KEYS, dropna=False, sort=False):
        block = block if isinstance(block, tuple) else (block,)
        mine = runs_b[runs_b["mechanism"] == reference]
        if mine.empty:
            out[block] = (None, None)
            continue
        label, chosen = reference, mine
        if not mine["settled"].astype(bool).any():
            points = []
            for point, group in runs_b.groupby(["mechanism", *own], dropna=False, sort=False):
                point = point if isinstance(point, tuple) else (point,)
                settled = group["settled"].astype(bool).to_numpy()
                if settled.any():
                    cost = float(np.median(group["triggers_total"].to_numpy(float)[settled]))
                    points.append((settled.mean() >= 0.5, cost, point))
            best = ([p for p in points if p[0]] or points)
            if best:
                _, _, point = min(best, key=lambda p: p[1])  # min keeps the first of equals
                pick = _same(runs_b, "mechanism", point[0])
                for name, value in zip(own, point[1:]):
                    pick &= _same(runs_b, name, value)
                chosen = runs_b[pick]
                label = partner_label(point[0], dict(zip(own, point[1:])))
        # A partner with a grid is paired at its first grid point.
        out[block] = (label, chosen.drop_duplicates(pair_keys)[pair_keys + _PAIRED])
    return out


def median_interval(values, rng):
    """Median of the finite values and its 95 % bootstrap interval (as in `summarize`)."""
    values = np.asarray(values, float)
    finite = values[np.isfinite(values)]
    if finite.size == 0:
        return np.nan, np.nan, np.nan
    return (np.median(finite), *_bootstrap_median(finite, rng))
