"""REPORT.md of a sweep: the setting, one table per block, the figures, and plain
sentences generated from the numbers (nothing is simulated here).

Every statistic comes from the summary table (`tables.summarize`); the step check
reads `gain` and `lambda_max_H` per run from the runs table.
"""

from __future__ import annotations

import numpy as np
import pandas as pd

from ..reports.markdown import fmt, percent, table
from ..reports.stats import Rate
from ..simulator import grid_steps
from .plots import _grid_text, blocks, point_label, setting_line, stem_of, title_of, varying_channel_columns
from .tables import BOOTSTRAP_RESAMPLES

__all__ = ["sweep_report", "STEP_LIMIT", "MOST"]

# With a constant gain a the held values make the coupling a forward-Euler step,
# unstable once dt a lambda_max(H) exceeds about 2 (README, "Reading `diverged`").
STEP_LIMIT = 2.0
# "Reaches consensus" in the sentences: settles in at least this fraction of runs.
MOST = 0.5


def _rate(row, name):
    return Rate(int(row[f"{name}_count"]), int(row["count"]), row[f"{name}_rate_low"], row[f"{name}_rate_high"])


def _number(x, digits=3):
    """Counts (and their medians, which can end in .5) to the integer from 10 on; else `digits` significant."""
    x = float(x)
    if np.isfinite(x) and abs(x) >= 10:
        return f"{x:.0f}"
    return fmt(x, digits)


def _median(row, prefix, digits=3):
    median = row.get(f"{prefix}_median", np.nan)
    if not np.isfinite(median):
        return "n/a"
    low, high = row[f"{prefix}_ci_low"], row[f"{prefix}_ci_high"]
    number = fmt if "settling" in prefix else _number  # times to 3 digits, counts to the integer
    return f"{number(median, digits)} [{number(low, digits)}, {number(high, digits)}]"


def _paired(row, prefix, pairs):
    if f"{prefix}_median" not in row or not row.get(pairs, 0):
        return "n/a"
    return f"{_median(row, prefix)} ({int(row[pairs])})"


def _block_table(block, grid, reference):
    header = ["mechanism", "runs", "settled", "diverged", "broadcasts (not diverged)", "broadcasts (settled)",
              "settling time (s)", "median e(T)"]
    paired = reference is not None and "paired_triggers_median" in block
    if paired:
        header += [f"broadcasts - {reference} (pairs)", f"settling time - {reference} (s, pairs)"]
    rows = []
    for _, row in block.iterrows():
        cells = [point_label(row, grid), int(row["count"]), percent(_rate(row, "settled")),
                 percent(_rate(row, "diverged")), _median(row, "triggers_ok"), _median(row, "triggers_settled"),
                 _median(row, "settling_time"), fmt(row["final_error_median"])]
        if paired:
            if row["mechanism"] == reference:
                cells += ["(reference)", "(reference)"]
            else:
                # Broadcasts over the pairs where neither run diverged (a table written before
                # those columns existed: every pair).
                ok = "paired_triggers_ok_median" in row
                cells += [_paired(row, "paired_triggers_ok", "paired_triggers_ok_pairs") if ok
                          else _paired(row, "paired_triggers", "paired_pairs"),
                          _paired(row, "paired_settling", "paired_settling_pairs")]
        rows.append(cells)
    return table(header, rows)


def _grid_values(rows, grid):
    parts = []
    for _, row in rows.iterrows():
        parts.append(_grid_text(row, grid, sep=" = "))
    return parts


def _points(rows, grid, what):
    """'adaptive' or 'constant_threshold at rho = 0.1, 0.2' per mechanism, with `what(row)`."""
    out = []
    for mech, group in rows.groupby("mechanism", sort=False):
        values = [v for v in _grid_values(group, grid) if v]
        details = [what(row) for _, row in group.iterrows()]
        if values:
            items = ", ".join(f"{v}{d}" for v, d in zip(values, details))
            out.append(f"{mech} at {items}")
        else:
            out.append(f"{mech}{details[0]}")
    return out


def _join(items):
    items = list(items)
    if len(items) <= 1:
        return "".join(items)
    return "; ".join(items[:-1]) + "; and " + items[-1]


def _step_sentence(mech, group, block_runs, grid, dt, method="rk4"):
    """Whether the fixed step could have caused the divergences of `mech` in this block."""
    runs = block_runs[(block_runs["mechanism"] == mech) & block_runs["diverged"].astype(bool)]
    if runs.empty:
        return ""
    gain = runs["gain"].to_numpy(float)
    if not np.isfinite(gain).any():
        if "diverged_cause" in runs and runs["diverged_cause"].astype(str).isin(["step", "state"]).all():
            return _cause_sentence(mech, runs["diverged_cause"].astype(str), method)
        return (f"{mech} has no constant gain (it adapts), so dt a lambda_max(H) cannot be read from the tables; "
                f"rerun these runs at a smaller dt before blaming the mechanism.")
    ratio = dt * gain * runs["lambda_max_H"].to_numpy(float)
    ratio = ratio[np.isfinite(ratio)]
    stiff = int((ratio > STEP_LIMIT).sum())
    n = ratio.size
    if stiff == n:
        return (f"All {n} diverged runs of {mech} have dt a lambda_max(H) > {STEP_LIMIT:g} (from "
                f"{ratio.min():.2f}), where the fixed step itself is unstable: the step could be the cause; "
                f"rerun them at a smaller dt.")
    calm = ratio[ratio <= STEP_LIMIT]
    if not stiff:
        return (f"All {n} diverged runs of {mech} have dt a lambda_max(H) <= {STEP_LIMIT:g} (at most "
                f"{calm.max():.2f}): the step resolves the coupling's fastest mode, so the step is unlikely to "
                f"be the cause; the divergence is the loop's own.")
    text = (f"Of the {n} diverged runs of {mech}, {n - stiff} have dt a lambda_max(H) <= {STEP_LIMIT:g} "
            f"(at most {calm.max():.2f}): the step resolves the coupling's fastest mode there, so the step is "
            f"unlikely to be the cause of those")
    if stiff:
        text += f"; the other {stiff} have dt a lambda_max(H) > {STEP_LIMIT:g}, where the step could be"
    return text + "."


def _has_causes(table):
    """Whether the summary records why runs diverged (tables from before do not)."""
    return "diverged_step_count" in table and table["diverged_step_count"].notna().all()


def _cause(row):
    """'; cause step in 3, state in 1' for a point with diverged runs (summary columns)."""
    parts = [f"{name} in {int(row[f'diverged_{name}_count'])}" for name in ("step", "state")
             if row[f"diverged_{name}_count"] > 0]
    return "; cause " + ", ".join(parts) if parts else ""


RERUN = 'rerun with method = "dopri5" or a smaller dt'


def _step_warning(block, grid):
    """The first finding of a block where some divergences are the integrator's step's."""
    if not _has_causes(block):
        return ""
    stepped = block[block["diverged_step_count"] > 0]
    if stepped.empty:
        return ""

    def share(row):
        return f" ({int(row['diverged_step_count'])} of {int(row['diverged_count'])} diverged runs)"

    return (f"**Divergences of the integrator's step** (`diverged_cause` = \"step\": the step did not resolve the "
            f"dynamics where the run blew up): {_join(_points(stepped, grid, share))}. These say nothing about the "
            f"mechanism yet: {RERUN}.")


def _cause_sentence(mech, causes, method="rk4"):
    """What the causes of a mechanism's diverged runs say, where dt a lambda_max(H)
    cannot (an adaptive gain)."""
    n, step = len(causes), int((causes == "step").sum())
    if method == "dopri5":
        resolved = ("grew past the bound with every sub-step within its tolerance (cause state): the solution's "
                    "divergence, not the integrator's")
    else:
        resolved = ("grew past the bound with the step resolved where it blew up (cause state): the solution's "
                    "divergence, not the integrator's at that step (an earlier, less accurate step is not ruled "
                    "out: a rerun with method = \"dopri5\" rules it out)")
    if step == 0:
        return f"All {n} diverged runs of {mech} {resolved}."
    if step == n:
        return f"All {n} diverged runs of {mech} diverged by the step (cause step): {RERUN}."
    return (f"Of the {n} diverged runs of {mech}, {step} diverged by the step (cause step: {RERUN}) and "
            f"{n - step} {resolved}.")


def _findings(block, block_runs, grid, reference, open_loops, dt, method="rk4"):
    open_loop = next((m for m in block["mechanism"] if m in open_loops), None)
    lines = []
    warning = _step_warning(block, grid)
    if warning:
        lines.append(warning)
    settled = block[block["settled_rate"] >= MOST]
    if len(settled):
        best = settled.loc[settled["triggers_settled_median"].idxmin()]
        sentence = (f"Of the points where at least {100 * MOST:.0f} % of runs settle, **{point_label(best, grid)}** reaches "
                    f"consensus with the fewest broadcasts: median {_median(best, 'triggers_settled')} among its "
                    f"settled runs, which are {percent(_rate(best, 'settled'))} of its runs")
        if np.isfinite(best["settling_time_median"]):
            sentence += f", settling in a median {fmt(best['settling_time_median'])} s"
        lines.append(sentence + ".")
        top = block.loc[block["settled_rate"].idxmax()]
        if top["settled_rate"] > best["settled_rate"]:
            lines.append(f"The highest settled rate is {point_label(top, grid)}'s, "
                         f"{percent(_rate(top, 'settled'))}, with a median {_number(top['triggers_settled_median'])} "
                         f"broadcasts among its settled runs.")
    elif block["settled_count"].sum() == 0:
        lines.append("No run settled, under any mechanism.")
    else:
        top = block.loc[block["settled_rate"].idxmax()]
        lines.append(f"No mechanism settles in {100 * MOST:.0f} % of runs or more; the highest settled rate is "
                     f"{point_label(top, grid)}'s, {percent(_rate(top, 'settled'))}.")
    never = block[block["settled_count"] == 0]
    if len(never):
        ol = block[block["mechanism"] == open_loop] if open_loop else block.iloc[:0]
        ol_error = ol["final_error_median"].iloc[0] if len(ol) else np.nan

        def error(row):
            e = row["final_error_median"]
            if row["mechanism"] in open_loops or not np.isfinite(e):
                return ""
            return f" (median e(T) {fmt(e)})"

        text = f"Never settles (0 runs of {int(never['count'].iloc[0])}): {_join(_points(never, grid, error))}."
        if np.isfinite(ol_error):
            text += f" The open loop ({open_loop}) ends at a median e(T) of {fmt(ol_error)}."
        lines.append(text)
    diverging = block[block["diverged_count"] > 0]
    if len(diverging):
        causes = _has_causes(diverging)

        def share(row):
            return f" ({int(row['diverged_count'])} of {int(row['count'])}{_cause(row) if causes else ''})"

        lines.append(f"Diverges in some runs: {_join(_points(diverging, grid, share))}.")
        for mech in dict.fromkeys(diverging["mechanism"]):
            sentence = _step_sentence(mech, diverging[diverging["mechanism"] == mech], block_runs, grid, dt,
                                      method)
            if sentence:
                lines.append(sentence)
    else:
        lines.append("No run diverged.")
    if reference is not None and reference in set(block["mechanism"]):
        ref = block[block["mechanism"] == reference].iloc[0]
        lines.append(f"The reference, {reference}, settles in {percent(_rate(ref, 'settled'))} of runs and diverges "
                     f"in {percent(_rate(ref, 'diverged'))}; paired differences are taken against it.")
    return "\n".join(f"- {line}" for line in lines)


def _setting(meta, setting):
    config = meta["config"]
    lines = [f"- Config: `{meta.get('config_file', '?')}` (hash `{meta.get('config_hash', '?')}`, of the config "
             f"alone), seed "
             f"{config['seed']}; {setting_line(setting)}."]
    # A run takes round(T / dt) steps: where T is not a multiple of dt it ends elsewhere.
    ends = [(dt, grid_steps(config["T"], dt) * dt) for dt in config["dt"]]
    off = [(dt, end) for dt, end in ends if abs(end - config["T"]) > 1e-9 * config["T"]]
    if off:
        lines.append(f"- T = {config['T']:g} s is not a multiple of every dt: a run takes round(T / dt) steps, so "
                     + ", ".join(f"at dt = {dt:g} s it ends at t = {end:.6g} s" for dt, end in off) + ".")
    for m in config["mechanisms"]:
        parts = [f"{k} = {v}" for k, v in m["fixed"].items()]
        parts += [f"{k} drawn {v}" for k, v in m["drawn"].items()]
        parts += [f"grid {k} = {v}" for k, v in m["grid"].items()]
        lines.append(f"- Mechanism `{m['label']}` ({m['kind']})" + (f": {', '.join(parts)}" if parts else
                                                                    " with its defaults"))
    for t in config["topologies"]:
        name = t["label"] or t["family"]
        if t["family"].startswith("paper:"):
            lines.append(f"- Topology `{name}`: the paper's graph and pinning, 6 followers.")
        else:
            kind = ", directed" if t.get("directed") else ""
            if t.get("switching"):
                graphs, dwell, order = t["switching"]
                kind += f", switching between {graphs} graphs every {dwell:g} s ({order} order)"
            lines.append(f"- Topology `{name}` ({t['family']}{kind}): agents {t['agents']}, p = {t['p']}, "
                         f"weights {t['weights']}, informed {t['informed']}, leader weights {t['leader_weight']}"
                         + (f", neighbours {t['neighbours']}" if t["family"] == "small_world" else "") + ".")
    lines.append(f"- Initial states uniform in position {config['initial_position']}, velocity "
                 f"{config['initial_velocity']}; dynamics {config['dynamics_model']}"
                 + (f" with {config['dynamics_fixed']}" if config["dynamics_fixed"] else " (defaults)")
                 + (f", drawn {config['dynamics_drawn']}" if config["dynamics_drawn"] else "") + ".")
    lines.append(_run_line(meta))
    return "\n".join(lines)


def _run_line(meta):
    """The setting's line of what ran: scenarios, and the source version. Nothing
    that changes from run to run (times, machine, commit): those are run.json's,
    beside the report, which git does not keep."""
    return (f"- Ran {meta.get('scenarios', '?')} scenarios with etc-jax {meta.get('source_version', '?')}; "
            f"the commit, versions, machine, devices and timings of the run are in `run.json`.")


def _zeno_sentence(block, grid, setting):
    """Located events: the points where some runs reached the cap of events per step."""
    if "zeno_suspected_rate" not in block:
        return ""
    hit = block[block["zeno_suspected_rate"] > 0]
    if hit.empty:
        return ""
    cap = setting.get("max_events_per_step")
    parts = [f"{point_label(row, grid)}: {round(row['zeno_suspected_rate'] * row['count'])} of {int(row['count'])} runs, "
             f"{int(row['event_overflow_total'])} steps in all" for _, row in hit.iterrows()]
    return (f"Runs that reached the cap of {cap} located events in a grid step (`zeno_suspected`; the rest of "
            f"such a step falls back to the grid rule, so their counts no longer measure the continuous-time "
            f"rule): " + "; ".join(parts) + ".")


def sweep_report(summary: pd.DataFrame, runs: pd.DataFrame, meta: dict, setting: dict, figures) -> str:
    """The Markdown text of REPORT.md. `figures`: the file stems that were written."""
    grid = setting["grid_columns"]
    reference = setting.get("reference")
    kinds = runs.drop_duplicates("mechanism").set_index("mechanism")["kind"] if len(runs) else pd.Series()
    open_loops = {m for m, k in kinds.items() if k == "open_loop"}
    out = [f"# Sweep `{setting['name']}`", ""]
    if setting.get("description"):
        out += [setting["description"][0].upper() + setting["description"][1:] + ".", ""]
    out += ["Written by the sweep itself from `summary.csv` and `runs.csv` (and redrawn by `--replot`); "
            "every number below is in those tables.", "", "## Setting", "", _setting(meta, setting), "",
            "## How to read it", "",
            f"- Rates are fractions of the runs of a point with a 95 % Wilson interval. Medians carry a 95 % "
            f"bootstrap interval ({BOOTSTRAP_RESAMPLES} resamples, percentile method, seeded from the config).",
            "- *Broadcasts (not diverged)* is over the runs that did not diverge: a diverged run stops "
            "broadcasting when it blows up, so its count says nothing. *Broadcasts (settled)* and the settling "
            "time are over the settled runs only; a mechanism that never settles has no such numbers.",
            "- Paired differences are this mechanism minus the reference on the same replicates (the same "
            "graph, initial state and draws), with the number of pairs: for broadcasts the pairs where neither "
            "run diverged, for settling times the pairs where both settled.",
            "- Points are never pooled: each block is one topology, agent count, dt and event mode."]
    if _has_causes(summary) and summary["diverged_count"].sum() > 0:
        out += [f"- A diverged run's cause (`diverged_cause`, docs/integration.md): *step* where the integrator's step "
                f"did not resolve the dynamics at the blow-up (with a fixed step, one step of dt against two of dt/2 "
                f"from the last finite state; with method = \"dopri5\", a sub-step forced past its tolerance), "
                f"*state* where the solution itself grew past the bound with the step resolved. A divergence of the "
                f"step is the integrator's, not the mechanism's: {RERUN}."]
        stepped = int(summary["diverged_step_count"].sum())
        if stepped:
            out += [f"- **{stepped} of the {int(summary['diverged_count'].sum())} diverged runs of this sweep diverged "
                    f"with cause step: {RERUN} before reading them as a mechanism's.**"]
    out += [""]
    out += ["## Results by block", ""]
    for values, block in blocks(summary):
        pick = np.ones(len(runs), bool)
        for name, value in values.items():
            if name in runs:
                pick &= (runs[name] == value).to_numpy()
        block_runs = runs[pick]
        topology, n, dt = values["topology"], values["agents"], values["dt"]
        # Points that differ in the channel are told apart by it (as in the figures).
        block_grid = list(grid) + varying_channel_columns(block)
        out += [f"### {title_of(values, setting)}", "",
                _findings(block, block_runs, block_grid, reference, open_loops, dt, setting.get("method", "rk4")),
                "",
                _block_table(block, block_grid, reference), ""]
        zeno = _zeno_sentence(block, block_grid, setting)
        if zeno:
            out += [zeno, ""]
        stem = stem_of(values, setting)
        if stem in figures:
            out += [f"![trade-off, {topology}, N = {n}]({stem}.png)", ""]
    curves = [s for s in figures if not s.startswith("tradeoff_")]
    if curves:
        out += ["## Curves over the grid", ""]
        out += [f"![{stem}]({stem}.png)\n" for stem in curves]
    out += ["## Files", "",
            "`summary.csv` (these tables), `meta.json` (the config as run, its hash, the source version), and each "
            "figure as PNG and SVG; `runs.csv`, `agents.csv` (one row per run and per agent) and `run.json` (how "
            "this run went: commit, versions, machine, timings) are regenerated by rerunning the sweep. Load them "
            "with `etc_jax.load_sweep`.", ""]
    return "\n".join(out)
