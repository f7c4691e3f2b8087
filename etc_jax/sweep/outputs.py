"""A sweep's outputs from its tables: figures, REPORT.md, and loading them back.

`write_figures_and_report` is called by the runner after the tables are written,
and by `replot`, which redraws everything from the tables a sweep left behind
(runs.csv, agents.csv, summary.csv, meta.json), without simulating.
"""

from __future__ import annotations

import json
import os
from pathlib import Path
from typing import NamedTuple

import pandas as pd

from . import labels, plots
from .report import sweep_report

__all__ = ["SweepTables", "load_sweep", "replot", "write_figures_and_report"]

TABLES = ("runs", "agents", "summary")


class SweepTables(NamedTuple):
    """What a sweep wrote: one row per run, per agent of each run, per point (pandas)."""

    runs: pd.DataFrame
    agents: pd.DataFrame
    summary: pd.DataFrame
    meta: dict


def load_sweep(path) -> SweepTables:
    """The tables and metadata of a finished sweep in folder `path` (e.g. results/default).

        import etc_jax as ej
        sweep = ej.load_sweep("results/default")
        sweep.summary[["mechanism", "rho", "topology", "settled_rate", "triggers_ok_median"]]
        sweep.runs.groupby(["mechanism", "topology"])["settled"].mean()

    runs.csv and agents.csv are not kept in the repository; where one is missing its
    table is empty (rerun the sweep to regenerate it). A missing summary.csv or
    meta.json is a one-line ValueError naming the file.
    """
    folder = Path(path)
    for required in ("summary.csv", "meta.json"):
        if not (folder / required).is_file():
            raise ValueError(f"{folder / required}: not found; is {folder} the output folder of a sweep?")
    frames = {name: pd.read_csv(folder / f"{name}.csv") if (folder / f"{name}.csv").is_file() else pd.DataFrame()
              for name in TABLES}
    for name, frame in frames.items():
        if len(frame.columns) and "events" not in frame:
            # Written before located events existed: every run was on the grid.
            frames[name] = frame.assign(events="grid")
    meta = json.loads((folder / "meta.json").read_text())
    return SweepTables(frames["runs"], frames["agents"], frames["summary"], meta)


def _remove_old_figures(out: Path, keep):
    for name in json.loads((out / "meta.json").read_text()).get("figures", []) if (out / "meta.json").exists() else []:
        if name not in keep and "/" not in name and (out / name).is_file():
            (out / name).unlink()


def write_figures_and_report(out: Path, runs, agents, summary, meta) -> list[str]:
    """Draw every figure (PNG and SVG) and write REPORT.md into `out`; the figure file names."""
    setting = labels.setting_of(meta["config"])
    figures = plots.all_figures(summary, agents, setting, seed=meta["config"]["seed"])
    # A sweep with [channel] blocks: one figure per channel effect (needs runs.csv).
    figures.update(plots.channel_figures(runs))
    names = plots.save_figures(figures, out)
    _remove_old_figures(out, set(names))
    text = sweep_report(summary, runs, meta, setting, list(figures))
    tmp = out / f"REPORT.md.{os.getpid()}.tmp"
    tmp.write_text(text)
    os.replace(tmp, out / "REPORT.md")
    return sorted(names)


def replot(path) -> list[str]:
    """Redraw the figures and REPORT.md of the sweep in `path` from its tables."""
    folder = Path(path)
    tables = load_sweep(folder)
    missing = [f"{name}.csv" for name in ("runs", "agents") if getattr(tables, name).empty]
    if missing:
        raise ValueError(f"{folder / missing[0]}: not found; --replot needs the run and agent tables "
                         f"(rerun the sweep to regenerate them)")
    names = write_figures_and_report(folder, tables.runs, tables.agents, tables.summary, tables.meta)
    meta = dict(tables.meta, figures=names)
    (folder / "meta.json").write_text(json.dumps(meta, indent=2, default=str))
    return names
