"""Plots of a run's event log (`simulate(..., record_events=K)`): matplotlib in, Axes out.

    import etc_jax as ej
    res = ej.simulate(ej.paper_scenario("G1", 0), ej.AdaptiveETM(), T=5.0, dt=1e-3, record_events=2000)
    ax = ej.plots.event_raster(res, scenario=0)
    ax.figure.savefig("events.png")

Each function takes a `SimulationResult` with an event log, its
`etc_jax.simulation.event_log.HostLog`, or the long table (`res.events`, or a sweep's
events.csv.gz read with pandas), draws on `ax` (a matplotlib Axes) or on a new
`matplotlib.figure.Figure` (no pyplot, so no GUI backend is chosen), and returns
the Axes. matplotlib is imported only here: `import etc_jax` does not need it,
and `ej.plots` loads this module on first use.

Layer rule (analysis, with etc_jax.reports): may import the library's layers, never a job.
"""

from __future__ import annotations

import numpy as np

__all__ = ["event_raster", "inter_event_histogram", "inter_event_gaps"]


def _table(source):
    """The long event table of a result, a `HostLog` or a table."""
    from .simulation import event_log

    if hasattr(source, "columns"):
        return source
    if isinstance(source, event_log.HostLog):
        return event_log.frame(source)
    if getattr(source, "event_log", None) is None:
        raise ValueError("no event log: pass record_events=K to simulate, or give the events table")
    return source.events


def _axes(ax, width=8.0, height=3.2):
    if ax is not None:
        return ax
    from matplotlib.figure import Figure

    return Figure(figsize=(width, height), layout="constrained").subplots()


def event_raster(source, scenario=0, *, kind="broadcast", ax=None, T=None, title=None):
    """Agents by time, one tick per event of `kind` ("broadcast", "lost" or
    "delivered") of scenario `scenario`; each agent's row is labelled with its
    count. `T`: the right end of the time axis (default: the last event).
    Returns the Axes."""
    table = _table(source)
    rows = table[(table["scenario"] == scenario) & (table["kind"] == kind)]
    if not len(table[table["scenario"] == scenario]):
        raise ValueError(f"the event log has no events of scenario {scenario}")
    n = int(table["agent"].max()) + 1
    times = [rows.loc[rows["agent"] == i, "time"].to_numpy() for i in range(n)]
    ax = _axes(ax, height=max(2.2, 0.35 * n + 1.2))
    colours = [f"C{i % 10}" for i in range(n)]
    ax.eventplot(times, lineoffsets=np.arange(1, n + 1), linelengths=0.8, colors=colours, linewidths=0.8)
    end = T if T is not None else max([t.max() for t in times if len(t)] + [0.0])
    ax.set(xlabel="time t [s]", ylabel="agent", xlim=(0, end if end > 0 else 1.0),
           yticks=np.arange(1, n + 1), ylim=(0.4, n + 0.6))
    ax.set_yticklabels([f"{i + 1} ({len(t)})" for i, t in enumerate(times)])
    ax.grid(alpha=0.3, axis="x")
    ax.set_title(title if title is not None else f"{kind} events of scenario {scenario} (label: agent (count))")
    return ax


def inter_event_gaps(source, scenario=None):
    """The times between consecutive broadcasts of one agent (seconds, a numpy
    array), over the scenarios of the log (or of `scenario` only)."""
    table = _table(source)
    rows = table[table["kind"] == "broadcast"]
    if scenario is not None:
        rows = rows[rows["scenario"] == scenario]
    rows = rows.sort_values(["scenario", "agent", "time"], kind="stable")
    same = (rows["scenario"].to_numpy()[1:] == rows["scenario"].to_numpy()[:-1]) & (
        rows["agent"].to_numpy()[1:] == rows["agent"].to_numpy()[:-1])
    return np.diff(rows["time"].to_numpy())[same]


def inter_event_histogram(source, dt, *, cap=None, scenario=None, ax=None, bins=40, title=None):
    """The distribution of inter-event times (`inter_event_gaps`) on a log time
    axis, with the step `dt` marked and, for located events, `cap` (the cap of
    located events per step, `simulate`'s `max_events_per_step`) marked at dt /
    cap, the mean gap of an agent that fires at the cap in every step. On the
    grid no gap is shorter than dt; a located gap below dt is one the grid could
    not resolve. Gaps of zero (two entries at one instant cannot happen for one
    agent) are not drawn. Returns the Axes."""
    gaps = inter_event_gaps(source, scenario)
    gaps = gaps[gaps > 0]
    ax = _axes(ax)
    if len(gaps):
        low = min(gaps.min(), dt / (cap or 1)) / 1.5
        high = max(gaps.max(), dt) * 1.5
        ax.hist(gaps, bins=np.geomspace(low, high, bins + 1), color="C0", alpha=0.8)
    ax.set_xscale("log")
    ax.axvline(dt, color="black", linestyle="--", linewidth=1.2, label=f"step dt = {dt:g} s")
    if cap is not None:
        ax.axvline(dt / cap, color="C3", linestyle=":", linewidth=1.2, label=f"dt / cap = {dt / cap:.3g} s (cap {cap})")
    ax.set(xlabel="time between two broadcasts of one agent [s]", ylabel="gaps")
    ax.legend(fontsize=8)
    where = "all scenarios" if scenario is None else f"scenario {scenario}"
    ax.set_title(title if title is not None else f"Inter-event times ({len(gaps)} gaps, {where})")
    return ax
