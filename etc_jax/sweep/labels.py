"""The words of a sweep's figures and report: its setting line, the titles, file
stems and keys of its blocks, a grid point's label, a divergence's causes.

Shared by `plots` (figure titles, legends, file names) and `report` (REPORT.md);
text only, no figures (no matplotlib) and no JAX.
"""

from __future__ import annotations

import re

import numpy as np
import pandas as pd

__all__ = ["BLOCK", "CHANNEL_AXES", "setting_of", "setting_line", "method_text", "block_title", "block_keys", "blocks",
           "title_of", "grid_text", "varying_channel_columns", "point_label", "cause_text", "diverged_text",
           "percent", "block_stem", "stem_of"]

# The keys of a block: the rows of a summary that share one figure and one report section.
BLOCK = ["topology", "agents", "dt", "events"]
# The channel columns and the axis label a figure gives each.
CHANNEL_AXES = {
    "channel_delay": "delay tau (s)",
    "channel_dropout": "dropout probability p",
    "channel_quantisation": "quantisation step Delta",
    "channel_noise": "measurement noise sigma",
}


def setting_of(config: dict) -> dict:
    """What the figures and the report need from a config (as in meta.json's "config")."""
    grid = list(dict.fromkeys(name for m in config["mechanisms"] for name in m["grid"]))
    return {
        "name": config["name"], "description": config.get("description", ""),
        "T": config["T"], "dt": list(config["dt"]), "dtype": config["dtype"],
        "method": config["method"], "tol": config["tol"], "replicates": config["replicates"],
        "seed": config["seed"], "reference": config.get("reference"), "grid_columns": grid,
        "mechanisms": [m["label"] for m in config["mechanisms"]],
        "grids": {m["label"]: list(m["grid"]) for m in config["mechanisms"]},
        # Configs written before located events existed ran on the grid.
        "events": list(config.get("events", ["grid"])),
        "max_events_per_step": config.get("max_events_per_step"),
        # method = "dopri5": its tolerances (None: simulate's defaults; absent before they existed)
        "rtol": config.get("rtol"), "atol": config.get("atol"),
    }


def method_text(setting):
    """'rk4', or 'dopri5 (rtol = 1e-06, atol = 1e-08)'."""
    method = setting["method"]
    if method != "dopri5":
        return method
    # Imported here: etc_jax.simulation.methods imports JAX, which a figure alone does not need.
    from ..simulation.methods import DEFAULT_ATOL, DEFAULT_RTOL

    rtol = setting.get("rtol") if setting.get("rtol") is not None else DEFAULT_RTOL
    atol = setting.get("atol") if setting.get("atol") is not None else DEFAULT_ATOL
    return f"{method} (rtol = {rtol:g}, atol = {atol:g})"


def cause_text(row):
    """The causes of a summary row's divergences: 'step' (every diverged run's cause
    the step), 'state', 'step 3, state 1'; '' where none diverged or the summary has
    no causes (a table from before them)."""
    if "diverged_step_count" not in row or not np.isfinite(row["diverged_step_count"]):
        return ""
    step, state = int(row["diverged_step_count"]), int(row["diverged_state_count"])
    if step and state:
        return f"step {step}, state {state}"
    return "step" if step else "state" if state else ""


def diverged_text(row):
    """'25 % diverged', with the cause where the summary has it: '25 % diverged: step'."""
    cause = cause_text(row)
    return f"{percent(row['diverged_rate'])} diverged" + (f": {cause}" if cause else "")


def _modes(setting):
    return setting.get("events", ["grid"])


def _events_text(setting):
    """'' on the grid only; else the modes and the cap of located events."""
    modes = _modes(setting)
    if modes == ["grid"]:
        return ""
    cap = setting.get("max_events_per_step")
    cap = f" (at most {cap} per step)" if cap else ""
    return f", {' and '.join(modes)} events{cap if 'located' in modes else ''}"


def setting_line(setting) -> str:
    dts = setting["dt"]
    dt = f"dt = {dts[0]:g} s" if len(dts) == 1 else f"dt in {{{', '.join(f'{d:g}' for d in dts)}}} s"
    return (f"T = {setting['T']:g} s, {dt}{_events_text(setting)}, {setting['replicates']} runs per point, "
            f"{setting['dtype']}, {method_text(setting)}; settled: e(t) <= {setting['tol']:g} from some time to T")


def block_title(topology, agents, dt, setting, events="grid"):
    # dt None: the block spans every dt (a curve against dt).
    extra = f", dt = {dt:g} s" if len(setting["dt"]) > 1 and dt is not None else ""
    extra += f", {events} events" if len(_modes(setting)) > 1 else ""
    return f"{topology}, N = {agents}{extra}"


def block_keys(table, drop=()):
    """The keys of BLOCK that `table` has (a table written before located events
    existed has no `events` column), less `drop`."""
    return [k for k in BLOCK if k in table and k not in drop]


def blocks(table, drop=()):
    """(values of the block keys as a dict, rows) of every block of `table`."""
    keys = block_keys(table, drop)
    for key, rows in table.groupby(keys, sort=False):
        yield dict(zip(keys, key if isinstance(key, tuple) else (key,))), rows


def title_of(values, setting):
    return block_title(values.get("topology"), values.get("agents"), values.get("dt"), setting,
                       values.get("events", "grid"))


def grid_text(row, columns, sep="="):
    """'rho=0.1'. Channel columns (channel_*) name only the effects that are on
    ('delay=0.004'), or say 'ideal' when every one listed is off."""
    parts, channel, effects = [], False, []
    for c in columns:
        if c not in row or pd.isna(row[c]):
            continue
        if c.startswith("channel_"):
            channel = True
            if row[c] != 0:
                effects.append(f"{c[len('channel_'):]}{sep}{row[c]:g}")
        else:
            parts.append(f"{c}{sep}{row[c]:g}")
    if channel:
        parts += effects or ["ideal"]
    return " ".join(parts)


def varying_channel_columns(block) -> list:
    """The channel columns whose values differ between the points of `block`."""
    return [c for c in CHANNEL_AXES if c in block and block[c].nunique(dropna=True) > 1]


def point_label(row, grid_columns) -> str:
    """'constant_threshold rho=0.05', or the label alone for a mechanism without a grid."""
    text = grid_text(row, grid_columns)
    return f"{row['mechanism']} {text}" if text else str(row["mechanism"])


def percent(rate):
    """A rate as a percentage that never rounds a nonzero rate to "0 %" or a rate below 1 to "100 %"."""
    if 0 < rate < 0.01:
        return "<1 %"
    if 0.99 < rate < 1:
        return ">99 %"
    return f"{100 * rate:.0f} %"


def _slug(text):
    return re.sub(r"[^A-Za-z0-9._-]+", "_", str(text).replace("=", "")).strip("_")


def block_stem(topology, agents, dt, setting, events="grid"):
    stem = f"tradeoff_{_slug(topology)}_N{agents}"
    stem += f"_dt{dt:g}" if len(setting["dt"]) > 1 else ""
    return stem + (f"_{events}" if len(_modes(setting)) > 1 else "")


def stem_of(values, setting):
    return block_stem(values.get("topology"), values.get("agents"), values.get("dt", setting["dt"][0]), setting,
                      values.get("events", "grid"))
