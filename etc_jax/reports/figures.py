"""Figures of the paper reproduction: arrays and tables in, matplotlib Figures out.

Nothing here simulates. Each function draws one figure from plain arrays, so
it can be reused on any run; `paper_figures` maps the measurements of
`python -m benchmarks.paper` to the paper's figures (and a few of our own).
Figures are built with the object-oriented API (`matplotlib.figure.Figure`),
so importing this module never picks a GUI backend.
"""

from __future__ import annotations

import io
from pathlib import Path

import numpy as np
from matplotlib.figure import Figure
from matplotlib.ticker import MaxNLocator
from PIL import Image

__all__ = [
    "agent_states",
    "tracking_errors",
    "coupling_gains",
    "event_raster",
    "rho_vs_events",
    "rho_figure",
    "thresholds",
    "error_vs_open_loop",
    "inter_event_gaps",
    "monte_carlo_errors",
    "paper_figures",
    "mechanism_label",
    "save",
]

DPI = 100  # small PNGs (the committed ones stay well under 150 kB)
LEADER = dict(color="black", linestyle="--", linewidth=2.0, label="leader")
AGENT_COLOURS = ("tab:blue", "tab:orange", "tab:green", "tab:red", "tab:purple", "tab:brown",
                 "tab:pink", "tab:gray", "tab:olive", "tab:cyan")
TIME_LABEL = "time t [s]"


def _colour(i):
    return AGENT_COLOURS[i % len(AGENT_COLOURS)]


def _figure(ncols=2, nrows=1, width=11.0, height=3.8):
    fig = Figure(figsize=(width, height * nrows), dpi=DPI, layout="constrained")
    axes = fig.subplots(nrows, ncols, squeeze=False)
    return fig, axes


def save(fig, path, dpi=DPI):
    """Write `fig` as a PNG at `dpi`, reduced to a 256-colour palette.

    Anti-aliased lines that cross often make true-colour PNGs of 200 kB and more;
    a palette image looks the same at a third of the size. The palette is an
    octree's: Pillow's default for RGB (median cut) splits its boxes by pixel
    counts, so a colour that covers few pixels (a legend's line) could take a
    neighbour's entry, e.g. monte_carlo's olive drawn orange, the colour of
    another mechanism (channel errors up to 53 of 255; the octree's stay within
    16 and its files are smaller; tests/test_sweep_outputs.py).
    """
    path = Path(path)
    buffer = io.BytesIO()
    fig.savefig(buffer, format="png", dpi=dpi)
    buffer.seek(0)
    with Image.open(buffer) as image:
        palette_image(image).save(path, format="PNG", optimize=True)
    return path


def palette_image(image):
    """`image` with a palette of at most 256 colours (`save`)."""
    return image.convert("RGB").quantize(colors=256, method=Image.Quantize.FASTOCTREE)


def agent_states(panels, ylabel, suptitle):
    """Leader and followers over time, one panel each.

    panels: list of dicts with "time" (T,), "leader" (T,), "followers" (T, N), "title".
    """
    fig, axes = _figure(len(panels))
    for ax, p in zip(axes[0], panels):
        for i in range(p["followers"].shape[1]):
            ax.plot(p["time"], p["followers"][:, i], color=_colour(i), linewidth=1.0,
                    label=f"agent {i + 1}")
        ax.plot(p["time"], p["leader"], **LEADER)
        ax.set(title=p["title"], xlabel=TIME_LABEL, ylabel=ylabel)
        ax.grid(alpha=0.3)
    axes[0][-1].legend(loc="upper right", fontsize=8, ncol=2)
    fig.suptitle(suptitle)
    return fig


def tracking_errors(time, dx, dv, suptitle):
    """x_i - x_0 and v_i - v_0 of each follower (the paper's 3-D figure as two panels)."""
    fig, axes = _figure(2)
    for ax, err, what in zip(axes[0], (dx, dv), ("position error x_i - x_0 [rad]",
                                                  "velocity error v_i - v_0 [rad/s]")):
        for i in range(err.shape[1]):
            ax.plot(time, err[:, i], color=_colour(i), linewidth=1.0, label=f"agent {i + 1}")
        ax.axhline(0.0, color="black", linewidth=0.8)
        ax.set(xlabel=TIME_LABEL, ylabel=what)
        ax.grid(alpha=0.3)
    axes[0][0].legend(fontsize=8, ncol=2)
    fig.suptitle(suptitle)
    return fig


def coupling_gains(time, gains, zoom, suptitle):
    """c_i(t) per reading (rows): the first `zoom` seconds and the whole horizon.

    gains: dict label -> (T, N) array.
    """
    fig, axes = _figure(2, nrows=len(gains), height=3.2)
    early = time <= zoom
    for row, (label, c) in zip(axes, gains.items()):
        for ax, mask, span in ((row[0], early, f"first {zoom:g} s"), (row[1], slice(None), "whole run")):
            for i in range(c.shape[1]):
                ax.plot(time[mask], c[mask, i], color=_colour(i), linewidth=1.0, label=f"agent {i + 1}")
            ax.axhline(0.0, color="black", linewidth=0.8)
            ax.set(title=f"{label}: {span}", xlabel=TIME_LABEL, ylabel="coupling gain c_i(t) [-]")
            ax.grid(alpha=0.3)
    axes[0][1].legend(fontsize=8, ncol=3)
    fig.suptitle(suptitle)
    return fig


def event_raster(panels, suptitle):
    """One row of marks per agent at its broadcast times, one panel per run.

    panels: list of dicts with "times" (list over agents of event-time arrays),
    "title" and "T".
    """
    fig, axes = _figure(1, nrows=len(panels), height=2.6)
    for ax, p in zip(axes[:, 0], panels):
        n = len(p["times"])
        counts = [len(t) for t in p["times"]]
        ax.eventplot(p["times"], lineoffsets=np.arange(1, n + 1), linelengths=0.8,
                     colors=[_colour(i) for i in range(n)], linewidths=0.8)
        ax.set(title=p["title"], xlabel=TIME_LABEL, ylabel="agent", xlim=(0, p["T"]),
               yticks=np.arange(1, n + 1), ylim=(0.4, n + 0.6))
        ax.set_yticklabels([f"{i + 1} ({c})" for i, c in enumerate(counts)])
        ax.grid(alpha=0.3, axis="x")
    fig.suptitle(suptitle + "  (label: agent (broadcasts))")
    return fig


def rho_vs_events(panels, suptitle):
    """R (broadcasts of agent 1) against rho for the baseline, one panel per graph.

    panels: list of dicts with "rho" (K,), "series": {label: (R (K,), diverged (K,) bool)},
    "adaptive": {label: R}, "title".

    A diverged run's R counts its broadcasts until the divergence: a red cross, never
    joined to the line (joined, a run that blew up read as a rule that broadcasts little).
    """
    fig, axes = _figure(len(panels), height=4.6)
    markers = ("o", "s", "^", "D")
    for ax, p in zip(axes[0], panels):
        crossed = False  # the first series with a diverged run names the crosses
        for k, (label, (counts, diverged)) in enumerate(p["series"].items()):
            counts = np.asarray(counts, dtype=float)
            diverged = np.asarray(diverged, dtype=bool)
            ax.plot(p["rho"], np.where(diverged, np.nan, counts), marker=markers[k % 4], markersize=4,
                    label=label)
            if diverged.any():
                ax.plot(np.asarray(p["rho"])[diverged], counts[diverged], "x", color="red",
                        markersize=9, markeredgewidth=2,
                        label=None if crossed else "diverged (broadcasts until then)")
                crossed = True
        for k, (label, value) in enumerate(p["adaptive"].items()):
            ax.axhline(max(value, 0.8), color="black", linestyle=("-", ":")[k % 2], linewidth=1.2,
                       label=label)
        ax.set(title=p["title"], xlabel="threshold parameter rho [-]",
               ylabel="broadcasts R of agent 1 in [0, T]", yscale="log")
        ax.grid(alpha=0.3, which="both")
        # Under the panel: inside, wherever it went, it covered some of the points.
        ax.legend(fontsize=8, loc="upper center", bbox_to_anchor=(0.5, -0.16), ncol=2)
    fig.suptitle(suptitle)
    return fig


def thresholds(panels, suptitle):
    """d_1(t) per graph, one line per reading. panels: dicts "time", "d": {label: (T,)}, "title"."""
    fig, axes = _figure(len(panels))
    for ax, p in zip(axes[0], panels):
        for k, (label, d) in enumerate(p["d"].items()):
            ax.plot(p["time"], d, linestyle=("-", "--")[k % 2], linewidth=1.4, label=label)
        ax.axhline(0.0, color="black", linewidth=0.8)
        ax.set(title=p["title"], xlabel=TIME_LABEL, ylabel="threshold d_1(t) [-]")
        ax.grid(alpha=0.3)
        ax.legend(fontsize=8)
    fig.suptitle(suptitle)
    return fig


def error_vs_open_loop(panels, suptitle):
    """Tracking error e(t) of several mechanisms and of the open loop, log scale.

    panels: dicts "time", "errors": {label: (T,)}, "title".
    """
    fig, axes = _figure(len(panels))
    for ax, p in zip(axes[0], panels):
        for label, e in p["errors"].items():
            # The open loop underneath, wide and grey, so curves that follow it stay visible.
            style = (dict(color="0.6", linewidth=5.0, zorder=1) if label.startswith("open loop")
                     else dict(linewidth=1.2, zorder=2))
            ax.plot(p["time"], np.maximum(e, 1e-16), label=label, **style)
        ax.set(title=p["title"], xlabel=TIME_LABEL, yscale="log",
               ylabel="tracking error e(t) [-]", ylim=(1e-15, 1e3))
        ax.grid(alpha=0.3, which="both")
    axes[0][0].legend(fontsize=8, loc="lower left")
    fig.suptitle(suptitle)
    return fig


def inter_event_gaps(series, predicted, suptitle):
    """Gaps between successive broadcasts of one agent, per grid step.

    series: {label: (gaps (K,), dt)}; predicted: dict with "ratio_in", "ratio_out"
    (the geometric factors of the analysis) or None.
    """
    fig, axes = _figure(1, width=8.0, height=4.2)
    ax = axes[0][0]
    for k, (label, (gaps, dt)) in enumerate(series.items()):
        gaps = np.asarray(gaps)
        colour = _colour(k)
        ax.plot(np.arange(1, len(gaps) + 1), gaps * 1e3, marker="o", markersize=4, color=colour,
                label=label)
        ax.axhline(dt * 1e3, color=colour, linestyle=":", linewidth=1.0)
        if predicted is not None and len(gaps) > 2:
            i = int(np.argmin(gaps))
            before = gaps[0] * predicted["ratio_in"] ** np.arange(i + 1)
            ax.plot(np.arange(1, i + 2), before * 1e3, color="black", linewidth=0.8,
                    linestyle="--", label="predicted geometric rate" if k == 0 else None)
    ax.set(xlabel="event number (after the one at t = 0)", yscale="log",
           ylabel="gap to the previous broadcast [ms]")
    ax.xaxis.set_major_locator(MaxNLocator(integer=True))
    ax.grid(alpha=0.3, which="both")
    ax.legend(fontsize=8)
    fig.suptitle(suptitle)
    return fig


def monte_carlo_errors(panels, suptitle):
    """Distributions of e(T) / e_open(T) over replicates, one box per mechanism.

    panels: dicts "ratios": {label: (B,)}, "title".
    """
    fig, axes = _figure(len(panels), height=4.4)
    for ax, p in zip(axes[0], panels):
        labels = list(p["ratios"])
        data = [np.clip(np.asarray(p["ratios"][k], float), 1e-16, 1e16) for k in labels]
        data = [d[np.isfinite(d)] if np.isfinite(d).any() else np.array([1e16]) for d in data]
        ax.boxplot(data, showfliers=True, flierprops=dict(markersize=2))
        ax.set_xticks(np.arange(1, len(labels) + 1))
        ax.set_xticklabels(labels, rotation=25, ha="right", fontsize=8)
        ax.axhline(1.0, color="black", linestyle="--", linewidth=1.0)
        ax.set(title=p["title"], yscale="log", ylabel="e(T) / e_open loop(T) [-]")
        ax.grid(alpha=0.3, which="both", axis="y")
    fig.suptitle(suptitle)
    return fig


# -- the report's figures ----------------------------------------------------------------


def mechanism_label(key):
    """'adaptive_held' -> 'adaptive (held)', 'baseline_relative_0.1' -> 'baseline relative, rho=0.1'."""
    parts = key.split("_")
    if parts[0] == "adaptive":
        return f"adaptive ({parts[1]})"
    if parts[0] == "baseline":
        form = "-".join(parts[1:-1]).replace("degree-normalised", "deg.-normalised")
        return f"baseline {form}, rho={parts[-1]}"
    return key.replace("_", " ")


def _event_times(tr):
    """Broadcast times per agent: from the run's event log where the trace has it
    ("event_times"), else from a trajectory recorded at every step."""
    if "event_times" in tr:
        return tr["event_times"]
    fired = tr["broadcasts"][1:] > 0
    return [tr["time"][:-1][fired[:, i]] for i in range(fired.shape[1])]


def rho_figure(m):
    """The paper's Fig. 'VAR-R' from the measurements alone (`rho_vs_events`; the rho grid
    and the adaptive ETM's seed runs of `benchmarks.paper`, or its measurements.json)."""
    s = m["setting"]
    seed, T, dt = s["seed"], s["T"], s["dt"]
    panels = []
    for g in ("G1", "G2"):
        series = {}
        for form in ("relative", "degree_normalised"):
            runs = m["rho_grid"][f"{g}/{form}/{dt:g}"]["runs"]
            series[f"baseline, {form.replace('_', '-')} form"] = (
                [r["triggers"][0] for r in runs], [r["diverged"] for r in runs])
        adaptive = {f"adaptive ETM ({r}): {m['seed_runs'][f'{g}/adaptive_{r}']['triggers'][0]}":
                    m["seed_runs"][f"{g}/adaptive_{r}"]["triggers"][0] for r in ("held", "current")}
        panels.append(dict(rho=m["rho_grid"][f"{g}/relative/{dt:g}"]["rho"], series=series,
                           adaptive=adaptive, title=f"{g} (dt = {dt:g} s, T = {T:g} s)"))
    return rho_vs_events(
        panels, f"Baseline (reconstructed constant threshold): rho vs broadcasts R of agent 1 (seed {seed})")


def paper_figures(m, traces) -> dict:
    """file name -> Figure, from the measurements and traces of benchmarks.paper."""
    s = m["setting"]
    seed, T = s["seed"], s["T"]
    ada = {g: traces[g, "adaptive_held"] for g in ("G1", "G2")}
    setting = f"adaptive ETM, the paper's parameters, held reading; seed {seed}"
    figs = {}
    figs["fig1_positions.png"] = agent_states(
        [dict(time=ada[g]["time"], leader=ada[g]["leader_x"], followers=ada[g]["x"],
              title=f"positions under {g}") for g in ("G1", "G2")],
        "position x [rad]", f"Positions of leader and followers ({setting})")
    figs["fig2_velocities.png"] = agent_states(
        [dict(time=ada[g]["time"], leader=ada[g]["leader_v"], followers=ada[g]["v"],
              title=f"velocities under {g}") for g in ("G1", "G2")],
        "velocity v [rad/s]", f"Velocities of leader and followers ({setting})")
    g1 = ada["G1"]
    figs["fig3_tracking_errors_G1.png"] = tracking_errors(
        g1["time"], g1["x"] - g1["leader_x"][:, None], g1["v"] - g1["leader_v"][:, None],
        f"Tracking errors under G1 ({setting})")
    figs["fig4_coupling_gains_G1.png"] = coupling_gains(
        g1["time"], {f"reading '{r}'": traces["G1", f"adaptive_{r}"]["c"] for r in ("held", "current")},
        min(2.0, T), f"Coupling gains c_i(t) under G1 (adaptive ETM, the paper's parameters, c_i(0) = 1; seed {seed})")
    form, rho = s["mc_baselines"][0]
    figs["fig5_events_G1.png"] = event_raster(
        [dict(times=_event_times(traces["G1", "adaptive_held"]), T=T,
              title="adaptive ETM (held reading)"),
         dict(times=_event_times(traces["G1", f"baseline_{form}_{rho:g}"]), T=T,
              title=f"baseline, {form.replace('_', '-')} form, rho = {rho:g} (reconstruction)")],
        f"Broadcast events per agent under G1 (seed {seed})")
    figs["fig6_rho_vs_events.png"] = rho_figure(m)
    figs["fig7_threshold_d1.png"] = thresholds(
        [dict(time=traces[g, "adaptive_held"]["time"], title=f"d_1(t) under {g}",
              d={f"reading '{r}'": traces[g, f"adaptive_{r}"]["d"][:, 0] for r in ("held", "current")})
         for g in ("G1", "G2")],
        f"Adaptive threshold d_1(t) of agent 1 (d_1(0) = 0.1; seed {seed})")
    mechanisms = ["adaptive_held", "adaptive_current"] + [
        f"baseline_{f}_{r:g}" for f, r in s["mc_baselines"]]
    figs["fig8_error_vs_open_loop.png"] = error_vs_open_loop(
        [dict(time=traces[g, "open_loop"]["time"], title=f"{g}", errors={
            **{mechanism_label(k): traces[g, k]["error"] for k in mechanisms},
            "open loop (no control)": traces[g, "open_loop"]["error"],
        }) for g in ("G1", "G2")],
        f"Tracking error e(t) against the open loop (seed {seed})")
    burst = m["burst"]
    agent = burst["agent"]
    series, ratios = {}, None
    for label, run in burst["runs"].items():
        times = np.asarray(run["times"][agent])
        series[f"dt = {run['dt']:g} s"] = (np.diff(times), run["dt"])
        d = run["d_at_events"][agent]
        if d:
            a = burst["degree_plus_pinning"] * np.sqrt(abs(d[min(1, len(d) - 1)]))
            ratios = {"ratio_in": 1 - a, "ratio_out": 1 + a} if a < 1 else None
    figs["fig9_event_accumulation_G2.png"] = inter_event_gaps(
        series, ratios,
        f"G2, agent {agent + 1}, first {burst['window']:g} s: gaps between broadcasts (adaptive ETM, seed {seed})")
    panels = []
    for g in ("G1", "G2"):
        mc = m["monte_carlo"]
        open_e = np.asarray(mc[f"{g}/open_loop"]["final_error"], float)
        ratios = {}
        for key in mechanisms:
            ratios[mechanism_label(key)] = np.asarray(mc[f"{g}/{key}"]["final_error"], float) / open_e
        panels.append(dict(ratios=ratios, title=f"{g}: {len(open_e)} initial states"))
    figs["fig10_monte_carlo_final_error.png"] = monte_carlo_errors(
        panels, "Monte Carlo: final error relative to the open loop (inf = diverged, drawn at 1e16)")
    return figs
