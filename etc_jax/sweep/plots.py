"""Figures of a sweep, from its tables (no simulation here). Each function takes
DataFrames and returns a matplotlib Figure, or None when the table has nothing to
draw (e.g. no mechanism has the parameter on its grid)."""

from __future__ import annotations

import matplotlib

matplotlib.use("Agg")

import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
import pandas as pd  # noqa: E402

__all__ = ["parameter_curve", "rates_curve", "settling_distributions", "triggers_vs_settling", "all_figures",
           "channel_figures", "CHANNEL_AXES"]

SCATTER_POINTS = 4000


def _curve_data(table, x, y):
    return (
        table.groupby(["mechanism", "topology", x])[y]
        .quantile([0.25, 0.5, 0.75])
        .unstack()
        .reset_index()
    )


def _reference_band(ax, table, reference, y, colour_of):
    if reference is None:
        return
    ref = table[table["mechanism"] == reference]
    for topology, group in ref.groupby("topology"):
        q25, q50, q75 = np.nanpercentile(group[y].to_numpy(float), [25, 50, 75])
        colour = colour_of(topology)
        ax.axhspan(q25, q75, color=colour, alpha=0.12)
        ax.axhline(q50, color=colour, ls="--", lw=1.2, label=f"{reference}, {topology} (median, IQR)")


def _colours(names):
    cycle = plt.rcParams["axes.prop_cycle"].by_key()["color"]
    table = {name: cycle[i % len(cycle)] for i, name in enumerate(sorted(names))}
    return table.__getitem__


def parameter_curve(table: pd.DataFrame, x: str, y: str, *, reference=None, ylabel=None, title=None):
    """Median of `y` against grid parameter `x`, with an interquartile band per
    mechanism and topology; the reference mechanism as a horizontal band."""
    curves = table[table[x].notna()] if x in table else table.iloc[:0]
    if curves.empty or curves[x].nunique() < 2:
        return None
    fig, ax = plt.subplots(figsize=(7, 4.5))
    colour_of = _colours(table["topology"].unique())
    markers = dict(zip(sorted(curves["mechanism"].unique()), "osD^v<>"))
    diverged = curves.groupby(["mechanism", "topology", x])["diverged"].mean()
    marked = False
    for (mech, topology), group in _curve_data(curves, x, y).groupby(["mechanism", "topology"]):
        colour = colour_of(topology)
        ax.plot(group[x], group[0.5], marker=markers.get(mech, "o"), color=colour, label=f"{mech}, {topology}")
        ax.fill_between(group[x], group[0.25], group[0.75], color=colour, alpha=0.2)
        # Diverged runs stop broadcasting when they blow up: their counts are not
        # comparable, so grid points where most runs diverged are crossed out.
        rate = diverged.loc[(mech, topology)].reindex(group[x]).to_numpy()
        bad = rate > 0.5
        if bad.any():
            ax.scatter(group[x][bad], group[0.5][bad], marker="x", s=90, color="k", zorder=5,
                       label=None if marked else "most runs diverged (counted until blow-up)")
            marked = True
    if reference not in set(curves["mechanism"]):
        _reference_band(ax, table, reference, y, colour_of)
    if (curves[y] > 0).all():
        ax.set_yscale("log")
    ax.set_xlabel(x if x != "dt" else "time step dt (s)")
    ax.set_ylabel(ylabel or y)
    ax.set_title(title or f"{ylabel or y} against {x} (median and interquartile range)")
    ax.legend(fontsize=7)
    ax.grid(alpha=0.3)
    fig.tight_layout()
    return fig


def rates_curve(runs: pd.DataFrame, x: str, *, reference=None):
    """Settled and diverged rates against grid parameter `x`."""
    curves = runs[runs[x].notna()] if x in runs else runs.iloc[:0]
    if curves.empty or curves[x].nunique() < 2:
        return None
    fig, axes = plt.subplots(1, 2, figsize=(10, 4), sharex=True)
    colour_of = _colours(runs["topology"].unique())
    rates = curves.groupby(["mechanism", "topology", x])[["settled", "diverged"]].mean().reset_index()
    for ax, column in zip(axes, ["settled", "diverged"]):
        for (mech, topology), group in rates.groupby(["mechanism", "topology"]):
            ax.plot(group[x], group[column], marker="o", color=colour_of(topology), label=f"{mech}, {topology}")
        if reference is not None and reference not in set(curves["mechanism"]):
            ref = runs[runs["mechanism"] == reference]
            for topology, group in ref.groupby("topology"):
                ax.axhline(group[column].mean(), color=colour_of(topology), ls="--",
                           label=f"{reference}, {topology}")
        ax.set_xlabel(x if x != "dt" else "time step dt (s)")
        ax.set_ylabel(f"{column} rate (fraction of runs)")
        ax.set_ylim(-0.03, 1.03)
        ax.set_title(f"{column} rate against {x}")
        ax.grid(alpha=0.3)
    axes[0].legend(fontsize=7)
    fig.tight_layout()
    return fig


def _run_label(runs, grid_columns):
    labels = runs["mechanism"].astype(str)
    for column in grid_columns:
        has = runs[column].notna()
        labels = labels.where(~has, labels + f" {column}=" + runs[column].map("{:g}".format))
    return labels


def settling_distributions(runs: pd.DataFrame, grid_columns=()):
    """Settling-time distribution of the settled runs, per mechanism and grid point."""
    labels = _run_label(runs, grid_columns)
    settled = runs["settled"].astype(bool)
    names = list(dict.fromkeys(labels))
    data = [runs.loc[settled & (labels == name), "settling_time"].to_numpy(float) for name in names]
    fig, ax = plt.subplots(figsize=(max(6, 0.6 * len(names) + 2), 4.5))
    positions = np.arange(1, len(names) + 1)
    nonempty = [i for i, d in enumerate(data) if d.size]
    if nonempty:
        ax.boxplot([data[i] for i in nonempty], positions=positions[nonempty], showfliers=False)
    rates = [settled[labels == name].mean() for name in names]
    ax.set_xticks(positions, [f"{n}\n(settled {r:.0%})" for n, r in zip(names, rates)], rotation=45,
                  ha="right", fontsize=7)
    ax.set_ylabel("settling time (s), settled runs only")
    ax.set_title("Settling-time distributions")
    ax.grid(alpha=0.3, axis="y")
    fig.tight_layout()
    return fig


def triggers_vs_settling(runs: pd.DataFrame, grid_columns=(), seed=0):
    """Total broadcasts against settling time, one point per settled run."""
    settled = runs[runs["settled"].astype(bool)]
    if len(settled) > SCATTER_POINTS:
        settled = settled.sample(SCATTER_POINTS, random_state=seed)
    labels = _run_label(settled, grid_columns)
    fig, ax = plt.subplots(figsize=(7, 4.5))
    for name in dict.fromkeys(labels):
        pick = labels == name
        ax.scatter(settled.loc[pick, "settling_time"], settled.loc[pick, "triggers_total"], s=8,
                   alpha=0.5, label=name)
    if (settled["triggers_total"] > 0).all() and len(settled):
        ax.set_yscale("log")
    ax.set_xlabel("settling time (s)")
    ax.set_ylabel("broadcasts, all agents")
    ax.set_title("Broadcasts against settling time (settled runs)")
    if len(settled):
        ax.legend(fontsize=7, markerscale=2)
    else:
        ax.text(0.5, 0.5, "no run settled", transform=ax.transAxes, ha="center")
    ax.grid(alpha=0.3)
    fig.tight_layout()
    return fig


def all_figures(runs, agents, grid_columns, reference, has_dt_axis, seed=0) -> dict:
    """File name -> Figure for every figure the tables support."""
    figures = {}
    axes = list(grid_columns) + (["dt"] if has_dt_axis else [])
    first_agent = agents[agents["agent"] == 1]
    for x in axes:
        figures[f"{x}_triggers.png"] = parameter_curve(
            runs, x, "triggers_total", reference=reference, ylabel="broadcasts, all agents")
        figures[f"{x}_agent1_events.png"] = parameter_curve(
            first_agent, x, "triggers", reference=reference, ylabel="broadcasts of agent 1 (R)",
            title=f"Events R of agent 1 against {x}")
        figures[f"{x}_rates.png"] = rates_curve(runs, x, reference=reference)
    figures["settling_time.png"] = settling_distributions(runs, grid_columns)
    figures["triggers_vs_settling.png"] = triggers_vs_settling(runs, grid_columns, seed)
    return {name: fig for name, fig in figures.items() if fig is not None}


CHANNEL_AXES = {
    "channel_delay": "delay tau (s)",
    "channel_dropout": "dropout probability p",
    "channel_quantisation": "quantisation step Delta",
    "channel_noise": "measurement noise sigma",
}


def _one_effect(runs, x):
    """The runs where every channel effect but `x` is off (at its smallest value)."""
    pick = runs[x].notna()
    for other in CHANNEL_AXES:
        if other != x and other in runs:
            pick &= runs[other] == runs[other].min()
    return runs[pick]


def channel_curve(runs: pd.DataFrame, x: str):
    """Against one channel effect (the others off): settled rate, median broadcasts
    per agent among settled runs, and median minimum inter-event time, per
    mechanism and topology."""
    if x not in runs:
        return None
    table = _one_effect(runs, x)
    if table[x].nunique() < 2:
        return None
    fig, axes = plt.subplots(1, 3, figsize=(15, 4.5), sharex=True)
    mechanisms = sorted(table["mechanism"].unique())
    colour_of = _colours(mechanisms)
    styles = dict(zip(sorted(table["topology"].unique()), ["-", "--", ":", "-."]))
    settled = table[table["settled"].astype(bool)]
    for (mech, topology), group in table.groupby(["mechanism", "topology"]):
        style = dict(color=colour_of(mech), ls=styles.get(topology, "-"), marker="o", ms=4,
                     label=f"{mech}, {topology}")
        rate = group.groupby(x)["settled"].mean()
        axes[0].plot(rate.index, rate.to_numpy(), **style)
        ok = settled[(settled["mechanism"] == mech) & (settled["topology"] == topology)]
        if len(ok):
            per_agent = (ok["triggers_total"] / ok["agents"]).groupby(ok[x]).median()
            axes[1].plot(per_agent.index, per_agent.to_numpy(), **style)
        gap = group.assign(gap=group["min_inter_event"].replace(np.inf, np.nan)).groupby(x)["gap"].median()
        axes[2].plot(gap.index, gap.to_numpy(), **style)
    dt = table["dt"].min()
    axes[2].axhline(dt, color="k", lw=0.8, ls=":", label=f"grid step dt = {dt:g} s")
    axes[0].set_ylabel("settled rate (fraction of runs)")
    axes[0].set_ylim(-0.03, 1.03)
    axes[1].set_ylabel("broadcasts per agent, settled runs (median)")
    axes[2].set_ylabel("minimum inter-event time (s, median)")
    for ax in axes[1:]:
        ax.set_yscale("log")
    for ax in axes:
        ax.set_xlabel(CHANNEL_AXES[x])
        ax.grid(alpha=0.3)
        if (table[x] > 0).all():
            ax.set_xscale("log")
        elif (table[x] >= 0).all() and np.unique(table[x]).size > 2:
            ax.set_xscale("symlog", linthresh=np.unique(table[x])[1])
    axes[2].legend(fontsize=7)
    fig.suptitle(f"Robustness against {CHANNEL_AXES[x]} (other channel effects off)")
    fig.tight_layout()
    return fig


def channel_figures(runs: pd.DataFrame) -> dict:
    """File name -> Figure: one `channel_curve` per channel effect with several values."""
    figures = {f"{x}.png": channel_curve(runs, x) for x in CHANNEL_AXES}
    return {name: fig for name, fig in figures.items() if fig is not None}
