"""The figures of the tables: side-by-side rates, scaling in batch and agents, and
the sparse table's rate against N."""

from __future__ import annotations

import numpy as np

from .workloads import MAIN_BATCH, MECHANISMS


def sparse_plot(out, rows):
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, (a1, a2) = plt.subplots(1, 2, figsize=(10, 4))
    for label in dict.fromkeys(r["label"] for r in rows if r.get("sweep") == "agents"):
        pts = sorted((r["agents"], r["agent_rate"], r["peak_rss_mb"]) for r in rows
                     if r.get("label") == label and r.get("sweep") == "agents" and r.get("agent_rate"))
        if pts:
            style = "-" if label.startswith("sparse") else "--"
            a1.plot([p[0] for p in pts], [p[1] for p in pts], style, marker="o", label=label)
            a2.plot([p[0] for p in pts], [p[2] for p in pts], style, marker="o", label=label)
    for ax in (a1, a2):
        ax.set_xscale("log", base=2)
        ax.set_xlabel("agents N (one graph shared by the batch)")
        ax.set_yscale("log")
    a1.set_ylabel("agent-steps per second (float32, AdaptiveETM)")
    a2.set_ylabel("peak RSS of the process (MB)")
    a1.legend(fontsize=6)
    fig.tight_layout()
    fig.savefig(out / "sparse.png", dpi=80)
    plt.close(fig)


def _side_by_side(plt, out, rows):
    """perf.png: the main table's rates, a bar per implementation and mechanism."""

    def key_of(r):  # a row's bar label; scipy runs a few scenarios, not the batch
        batch = int(r["batch"])
        return (f"{r['label']} {r['dtype'].replace('float', 'f')}"
                + (f" (B = {batch})" if batch != MAIN_BATCH else ""))

    labels = []
    for r in rows:
        if key_of(r) not in labels:
            labels.append(key_of(r))
    fig, ax = plt.subplots(figsize=(7, 0.32 * len(labels) + 1.2))
    for j, mech in enumerate(MECHANISMS):
        vals = []
        for key in labels:
            match = [r["rate"] for r in rows if r["mechanism"] == mech and key_of(r) == key]
            vals.append(match[0] if match else np.nan)
        ax.barh(np.arange(len(labels)) + 0.4 * j, vals, height=0.4, label=mech.replace("_", " "))
    ax.set_yticks(np.arange(len(labels)) + 0.2)
    ax.set_yticklabels(labels, fontsize=8)
    ax.set_xscale("log")
    ax.invert_yaxis()
    ax.set_xlabel(f"scenario-steps per second\n(N = 6, B = {MAIN_BATCH} unless named; RK4, scipy RK45)")
    ax.legend(fontsize=8)
    ax.grid(axis="x", alpha=0.3)
    fig.tight_layout()
    fig.savefig(out / "perf.png", dpi=80)
    plt.close(fig)


def plots(out, main_rows, scaling_rows):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    # 1. side by side (none where the main table was not run: `--only scaling`)
    rows = [r for r in main_rows if r.get("rate") and r.get("table") == "main" and r["graph"] != "shared"]
    if rows:
        _side_by_side(plt, out, rows)

    for sweep, xkey in (("batch", "batch"), ("agents", "agents")):
        sel = [r for r in scaling_rows if r.get("sweep") == sweep and r.get("rate")]
        if not sel:
            continue
        xlabel = ("batch size B (N = 6)" if sweep == "batch"
                  else f"agents N (B = {sel[0]['batch']})")
        fig, (a1, a2) = plt.subplots(1, 2, figsize=(9, 3.4))
        for label in dict.fromkeys(f"{r['label']}|{r['mechanism']}" for r in sel):
            lab, mech = label.split("|")
            pts = sorted((r[xkey], r["rate"], r["peak_rss_mb"]) for r in sel
                         if r["label"] == lab and r["mechanism"] == mech)
            xs, rate, mem = zip(*pts)
            style = "o-" if len(pts) > 1 else "x"
            a1.plot(xs, rate, style, label=f"{lab} ({mech.replace('_', ' ')})", ms=3 if len(pts) > 1 else 8)
            a2.plot(xs, mem, style, ms=3 if len(pts) > 1 else 8)
        for a in (a1, a2):
            a.set_xscale("log", base=2)
            a.set_xlabel(xlabel)
            a.grid(alpha=0.3)
        a1.set_yscale("log")
        a1.set_ylabel("scenario-steps per second")
        a2.set_ylabel("peak RSS of the process (MB)")
        a1.legend(fontsize=7)
        fig.tight_layout()
        fig.savefig(out / f"scaling_{sweep}.png", dpi=80)
        plt.close(fig)
