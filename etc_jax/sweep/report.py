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
from ..simulation.time_grid import grid_steps
from .labels import blocks, grid_text, point_label, setting_line, stem_of, title_of, varying_channel_columns
from .labels import percent as percent_text
from .tables import BOOTSTRAP_RESAMPLES, partner_label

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


FLAGGED_MARK = "†"
FLAGGED_NOTE = (f"{FLAGGED_MARK} includes runs flagged `zeno_suspected` or `event_overflow` (they reached the cap "
                f"of located events in a grid step, so their counts measure the cap, not the rule); the "
                f"*unflagged* columns leave them out (paired differences have no such column).")


def _flagged(row):
    """The number of a point's runs whose counts measure the event cap (0 for a table from before)."""
    count = row.get("flagged_count", np.nan)
    return int(count) if np.isfinite(count) else 0


def _has_flags(table):
    return "flagged_count" in table and table["flagged_count"].fillna(0).sum() > 0


def _own_grid(grid):
    """The grid columns a paired partner is named by (channel values are paired on)."""
    return [c for c in grid if not c.startswith("channel_")]


def partner_of(block, reference):
    """The point a block's paired differences are against (summary's `paired_with`;
    the reference for a table from before it)."""
    if reference is None or reference not in set(block["mechanism"]):
        return None
    if "paired_with" in block:
        named = [p for p in block["paired_with"] if isinstance(p, str) and p]
        if named:
            return named[0]
    return reference


def _is_partner(row, partner, grid):
    return partner_label(row["mechanism"], {c: row[c] for c in _own_grid(grid) if c in row}) == partner


def _block_table(block, grid, reference):
    header = ["mechanism", "runs", "settled", "diverged", "broadcasts (not diverged)", "broadcasts (settled)",
              "settling time (s)", "median e(T)"]
    flags = _has_flags(block)
    if flags:
        header[4:4] = ["flagged"]
        header[6:6] = ["broadcasts (not diverged, unflagged)"]
        header[8:8] = ["broadcasts (settled, unflagged)"]
    partner = partner_of(block, reference)
    paired = partner is not None and "paired_triggers_median" in block
    if paired:
        header += [f"broadcasts - {partner} (pairs)", f"settling time - {partner} (s, pairs)"]
    partner_flagged = paired and any(_flagged(r) for _, r in block.iterrows() if _is_partner(r, partner, grid))
    rows = []
    for _, row in block.iterrows():
        mark = FLAGGED_MARK if _flagged(row) else ""
        cells = [point_label(row, grid), int(row["count"]), percent(_rate(row, "settled")),
                 percent(_rate(row, "diverged")), _median(row, "triggers_ok") + mark,
                 _median(row, "triggers_settled") + mark, _median(row, "settling_time"),
                 fmt(row["final_error_median"])]
        if flags:
            cells[4:4] = [f"{_flagged(row)} ({percent_text(row['flagged_rate'])})"]
            cells[6:6] = [_median(row, "triggers_ok_unflagged")]
            cells[8:8] = [_median(row, "triggers_settled_unflagged")]
        if paired:
            if _is_partner(row, partner, grid):
                cells += ["(reference)", "(reference)"]
            else:
                # Broadcasts over the pairs where neither run diverged (a table written before
                # those columns existed: every pair).
                ok = "paired_triggers_ok_median" in row
                pair_mark = FLAGGED_MARK if (mark or partner_flagged) else ""
                cells += [(_paired(row, "paired_triggers_ok", "paired_triggers_ok_pairs") if ok
                           else _paired(row, "paired_triggers", "paired_pairs")) + pair_mark,
                          _paired(row, "paired_settling", "paired_settling_pairs")]
        rows.append([c.replace(f"n/a{FLAGGED_MARK}", "n/a") if isinstance(c, str) else c for c in cells])
    text = table(header, rows)
    if flags:
        text += "\n\n" + FLAGGED_NOTE
    return text


def _grid_values(rows, grid):
    parts = []
    for _, row in rows.iterrows():
        parts.append(grid_text(row, grid, sep=" = "))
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


def _flag_note(row, prefix):
    """' (3 of its runs flagged at the event cap; 120 [..] without them)' where a median mixes flagged runs."""
    flagged = _flagged(row)
    if not flagged:
        return ""
    return (f" ({FLAGGED_MARK} {flagged} of its {int(row['count'])} runs are flagged at the event cap; "
            f"{_median(row, prefix + '_unflagged')} without them)")


def _cheapest(block):
    """(row, whether it settles in at least MOST of its runs) of the point with the
    fewest median broadcasts among its settled runs: among the points where at least
    MOST of the runs settle, else among those with a settled run; None where no run
    settled. The first such row on a tie (as `tables._partners` picks the partner)."""
    for pick, half in ((block["settled_rate"] >= MOST, True), (block["settled_count"] > 0, False)):
        rows = block[pick & block["triggers_settled_median"].notna()]
        if len(rows):
            return rows.loc[rows["triggers_settled_median"].idxmin()], half
    return None


def _mechanisms(block, open_loops):
    return [m for m in dict.fromkeys(block["mechanism"]) if m not in open_loops]


def _values_text(rows, grid):
    """' at rho = 0.05, 0.1' for the grid values of `rows`; '' for a mechanism without a grid."""
    values = [v for v in _grid_values(rows, grid) if v]
    if not values:
        return ""
    first = values[0].split(" = ", 1)[0] if all(" = " in v and v.count(" = ") == 1 for v in values) else None
    if first and all(v.startswith(first + " = ") for v in values):
        return f" at {first} = " + ", ".join(v.split(" = ", 1)[1] for v in values)
    return " at " + ", ".join(values)


# A mechanism that never settles "ends where the open loop ends" when its median e(T)
# is within this factor of the open loop's, at every grid value.
OPEN_LOOP_FACTOR = 2.0


def _against_open_loop(errors, open_error):
    """How median final errors compare with the open loop's: 'where', 'below', 'above',
    'diverges' (every one infinite), or '' (mixed, or no open loop to compare with)."""
    errors = np.asarray(errors, float)
    if errors.size and np.isinf(errors).all():
        return "diverges"
    errors = errors[np.isfinite(errors)]
    if not errors.size or not np.isfinite(open_error) or open_error <= 0:
        return ""
    ratio = errors / open_error
    if ((ratio >= 1 / OPEN_LOOP_FACTOR) & (ratio <= OPEN_LOOP_FACTOR)).all():
        return "where"
    if (ratio < 1 / OPEN_LOOP_FACTOR).all():
        return "below"
    if (ratio > OPEN_LOOP_FACTOR).all():
        return "above"
    return ""


def _errors_text(errors):
    errors = np.asarray(errors, float)
    errors = errors[np.isfinite(errors)]
    if not errors.size:
        return "inf"
    low, high = errors.min(), errors.max()
    return fmt(low) if fmt(low) == fmt(high) else f"{fmt(low)} to {fmt(high)}"


def _open_loop_error(block, open_loops):
    rows = block[block["mechanism"].isin(open_loops)]
    return float(rows["final_error_median"].iloc[0]) if len(rows) else np.nan


def _never_text(mech, rows, grid, open_error):
    """'adaptive (median e(T) 1.2, where the open loop ends)'."""
    errors = rows["final_error_median"].to_numpy(float)
    where = _against_open_loop(errors, open_error)
    at = _values_text(rows, grid)
    if where == "diverges":
        return f"{mech}{at} (diverges in most runs)"
    text = f"{mech}{at} (median e(T) {_errors_text(errors)}"
    if np.isinf(errors).any():
        text += ", inf where most runs diverged"
    if where == "where":
        text += f", where the open loop ends, {fmt(open_error)}: within T it does no better than no control"
    elif where == "below":
        text += f", below the open loop's {fmt(open_error)}"
    elif where == "above":
        text += f", above the open loop's {fmt(open_error)}"
    elif np.isfinite(open_error):
        text += f"; the open loop ends at {fmt(open_error)}"
    return text + ")"


def _join_and(items):
    items = list(items)
    return items[0] if len(items) == 1 else ", ".join(items[:-1]) + " and " + items[-1]


def _join_or(items):
    items = list(items)
    return items[0] if len(items) == 1 else ", ".join(items[:-1]) + " or " + items[-1]


def _advice(mech, rows, mech_runs, grid, dt, open_error, events):
    """What to try for a mechanism that never settles or diverges in most runs at
    every grid value, from what the tables show; '' where it does neither."""
    diverges = bool((rows["diverged_rate"] > MOST).all())
    never = bool(rows["settled_count"].sum() == 0)
    if not (diverges or never):
        return ""
    items = []
    rho = rows["rho"].dropna() if "rho" in rows else pd.Series(dtype=float)
    gain = mech_runs["gain"].to_numpy(float) if "gain" in mech_runs else np.array([])
    gain = gain[np.isfinite(gain)]
    if diverges:
        if gain.size and "lambda_max_H" in mech_runs:
            ratio = dt * mech_runs["gain"].to_numpy(float) * mech_runs["lambda_max_H"].to_numpy(float)
            ratio = ratio[np.isfinite(ratio)]
            if ratio.size and np.median(ratio) > STEP_LIMIT:
                items.append(f"a smaller dt (dt a lambda_max(H) is {np.median(ratio):.2f} in the median run, above "
                             f"{STEP_LIMIT:g})")
        if len(rho):
            items.append(f"a lower rho range (below {rho.min():g})")
        if gain.size:
            items.append(f"a smaller `gain` (its runs use a median gain of {np.median(gain):.3g}; the default is "
                         f"`margin` x 2 rho_f / lambda_min(H + H^T), so a smaller `margin` lowers it)")
        else:
            items.append("other values of its parameters")
    else:
        if len(rho):
            items.append(f"a lower rho range (below {rho.min():g})")
            if events == "grid":
                items.append('located events (`events = ["located"]`), so that the counts of a small rho are the '
                             'rule\'s, not the grid\'s')
        where = _against_open_loop(rows["final_error_median"].to_numpy(float), open_error)
        if where == "where" and gain.size:
            items.append(f"a larger `gain` or `margin` (its runs use a median gain of {np.median(gain):.3g})")
        if not items:
            items.append("other values of its parameters, or a longer T")
    what = "diverges in most runs" if diverges else "never settles"
    if _values_text(rows, grid):
        what += " at every grid value" if diverges else " at any grid value"
    first = f"first {RERUN}, then " if rows.get("diverged_step_count", pd.Series(0.0)).fillna(0).sum() > 0 else ""
    return f"{mech} {what}: {first}try {_join_or(items)}."


def _conclusion(block, block_runs, grid, reference, open_loops, dt):
    """The block's opening sentences: which mechanisms settle, the cheapest settling
    point, which never settle and where they end against the open loop, whom the
    paired differences are against, and what to try where a mechanism fails at every
    grid value."""
    events = block["events"].iloc[0] if "events" in block else "grid"
    open_error = _open_loop_error(block, open_loops)
    mechanisms = _mechanisms(block, open_loops)
    settle = [m for m in mechanisms if block.loc[block["mechanism"] == m, "settled_count"].sum() > 0]
    never = [m for m in mechanisms if m not in settle]
    out = []
    if settle:
        out.append("Settles in some runs: " + _join_and(
            f"{m}{_values_text(block[(block['mechanism'] == m) & (block['settled_count'] > 0)], grid)}"
            for m in settle) + ".")
        best, half = _cheapest(block)
        label = point_label(best, grid)
        numbers = (f"a median {_median(best, 'triggers_settled')} broadcasts over its settled runs, which are "
                   f"{percent_text(best['settled_rate'])} of its runs{_flag_note(best, 'triggers_settled')}")
        out.append((f"The cheapest of the points where at least {100 * MOST:.0f} % of runs settle is **{label}**: "
                    if half else f"No point settles in {100 * MOST:.0f} % of its runs; the cheapest with a settled "
                                 f"run is **{label}**: ") + numbers + ".")
    else:
        out.append("No run settled, under any mechanism.")
    if never:
        out.append("Never settles: " + "; ".join(
            _never_text(m, block[block["mechanism"] == m], grid, open_error) for m in never) + ".")
    partner = partner_of(block, reference)
    if partner is not None and partner != reference:
        out.append(f"The reference, {reference}, never settles here, so paired differences are taken against the "
                   f"cheapest settling point, {partner}, instead.")
    elif reference is not None and reference in never:
        out.append(f"The reference, {reference}, never settles here" + ("" if settle else
                   ", and neither does any other point") + ": the paired differences compare with a rule that does "
                   "not settle.")
    for m in mechanisms:
        rows = block[block["mechanism"] == m]
        advice = _advice(m, rows, block_runs[block_runs["mechanism"] == m] if len(block_runs) else block_runs,
                         grid, dt, open_error, events)
        if advice:
            out.append(advice)
    return " ".join(out)


def _findings(block, block_runs, grid, reference, open_loops, dt, method="rk4"):
    open_loop = next((m for m in block["mechanism"] if m in open_loops), None)
    lines = []
    # Which points settle, the cheapest and which never settle are the opening's
    # (`_conclusion`); here the details: the highest settled rate where it is not the
    # cheapest point's, the divergences, the reference and the flagged runs.
    cheapest = _cheapest(block)
    if cheapest is not None:
        best = cheapest[0]
        top = block.loc[block["settled_rate"].idxmax()]
        if np.isfinite(best["settling_time_median"]):
            lines.append(f"{point_label(best, grid)} settles in {percent(_rate(best, 'settled'))} of runs, in a "
                         f"median {fmt(best['settling_time_median'])} s.")
        if top["settled_rate"] > best["settled_rate"]:
            lines.append(f"The highest settled rate is {point_label(top, grid)}'s, "
                         f"{percent(_rate(top, 'settled'))}, with a median {_number(top['triggers_settled_median'])} "
                         f"broadcasts among its settled runs{_flag_note(top, 'triggers_settled')}.")
    never = block[block["settled_count"] == 0]
    if len(never) and open_loop is not None:
        ol = block[block["mechanism"] == open_loop]
        if len(ol) and np.isfinite(ol["final_error_median"].iloc[0]):
            lines.append(f"The open loop ({open_loop}) ends at a median e(T) of "
                         f"{fmt(ol['final_error_median'].iloc[0])}.")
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
    partner = partner_of(block, reference)
    if partner is not None:
        ref = block[block["mechanism"] == reference].iloc[0]
        against = ("paired differences are taken against it" if partner == reference else
                   f"paired differences are taken against {partner}, the cheapest settling point")
        lines.append(f"The reference, {reference}, settles in {percent(_rate(ref, 'settled'))} of runs and diverges "
                     f"in {percent(_rate(ref, 'diverged'))}; {against}.")
    if _has_flags(block):
        flagged = block[block["flagged_count"] > 0]
        lines.append("Flagged at the event cap (`zeno_suspected` or `event_overflow`): " + _join(_points(
            flagged, grid, lambda r: f" ({_flagged(r)} of {int(r['count'])} runs)")) + f"; their medians marked "
            f"{FLAGGED_MARK} include these runs, the unflagged columns do not.")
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
            "run diverged, for settling times the pairs where both settled. In a block where the reference never "
            "settles they are taken against the block's cheapest settling point instead (named in the table's "
            "header; `paired_with` in summary.csv).",
            f"- *Flagged* runs reached the cap of located events in a grid step (`zeno_suspected` or "
            f"`event_overflow`): their counts measure the cap, not the rule. Where a point has some, its medians "
            f"that include them are marked {FLAGGED_MARK} and the *unflagged* columns leave them out.",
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
        # The step's divergences first: until they are rerun they say nothing of a mechanism.
        warning = _step_warning(block, block_grid)
        out += [f"### {title_of(values, setting)}", ""] + ([f"- {warning}", ""] if warning else []) + [
                _conclusion(block, block_runs, block_grid, reference, open_loops, dt), "",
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
