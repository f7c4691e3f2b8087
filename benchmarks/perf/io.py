"""The tables on disk and on screen: the machine every row records, the CSV
columns of each table, reading and writing them, the printed summary."""

from __future__ import annotations

import csv
import datetime
import os
import platform
import subprocess
from pathlib import Path

import numpy as np

from .workloads import ROOT


LOCATED_COLUMNS = ["table", "label", "impl", "mechanism", "events", "loop_kernels", "dtype", "batch", "agents", "graph",
                   "devices", "devices_used", "share", "steps", "runs", "compile_s", "run_s", "run_min_s", "rate",
                   "ratio_located_vs_grid", "ratio_vs_scipy", "triggers_total", "events_per_s", "zeno_suspected",
                   "event_overflow", "diverged", "peak_rss_mb", "load_start", "load_end", "device", "cpu",
                   "cores", "versions", "commit", "date", "retried", "error", "skipped",
                   "ratio_vs_numba", "check_dtype", "counts_checked", "counts_equal", "counts_max_diff",
                   "check_triggers_etc_jax", "check_triggers_numba", "check_state_max_diff"]


# What every row records of the machine and the code (`machine()`).
MACHINE_KEYS = ("cpu", "cores", "versions", "commit", "date")
SPARSE_COLUMNS = ["sweep", "label", "layout", "family", "graph", "mechanism", "dtype", "batch", "agents",
                  "mean_degree", "edges", "max_degree", "loop_kernels", "devices", "devices_used", "share", "steps",
                  "runs", "build_s", "compile_s",
                  "run_s", "run_min_s", "rate", "agent_rate", "peak_rss_mb", "triggers_total", "diverged",
                  "load_start", "load_end", "device", "cpu", "cores", "versions", "commit", "date",
                  "retried", "error"]


# -- reporting -------------------------------------------------------------------------------
def machine():
    import jax
    import jaxlib

    cpu = "unknown"
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                cpu = line.split(":", 1)[1].strip()
                break
    except OSError:
        cpu = platform.processor()
    versions = dict(python=platform.python_version(), jax=jax.__version__, jaxlib=jaxlib.__version__,
                    numpy=np.__version__)
    for mod in ("scipy", "numba"):
        try:
            versions[mod] = __import__(mod).__version__
        except ImportError:
            versions[mod] = "not installed"
    commit = subprocess.run(["git", "rev-parse", "--short", "HEAD"], cwd=ROOT, capture_output=True,
                            text=True).stdout.strip()
    return dict(cpu=cpu, cores=os.cpu_count(), os=platform.platform(), commit=commit,
                date=datetime.datetime.now().isoformat(timespec="seconds"),
                versions=" ".join(f"{k}={v}" for k, v in versions.items()))


COLUMNS = ["table", "label", "impl", "mechanism", "dtype", "batch", "agents", "graph", "devices",
           "devices_used", "share", "calls", "max_batch", "steps", "runs", "compile_s", "run_s", "run_min_s", "rate",
           "ratio_vs_numpy", "ratio_vs_numba", "flops_per_step", "flop_rate", "peak_fraction",
           "peak_rss_mb", "triggers_total", "diverged", "load_start", "load_end", "device", "cpu",
           "cores", "versions", "commit", "date", "switches", "loop_kernels", "retried", "error", "skipped"]


DENSE_COLUMNS = ["table", "label", "impl", "mechanism", "dtype", "batch", "agents", "graph", "devices",
                 "devices_used", "share", "steps", "runs", "compile_s", "run_s", "run_min_s", "rate", "ratio_vs_first",
                 "triggers_total", "diverged", "peak_rss_mb", "load_start", "load_end", "device", "cpu", "cores",
                 "versions", "commit", "date", "switches", "retried", "error", "skipped"]


SCALING_COLUMNS = ["sweep"] + [c for c in COLUMNS if c not in ("table", "ratio_vs_numpy", "ratio_vs_numba")]


def write_csv(path, rows, columns):
    with open(path, "w", newline="") as fh:
        w = csv.DictWriter(fh, fieldnames=columns, extrasaction="ignore")
        w.writeheader()
        for r in rows:
            w.writerow({k: _fmt(r.get(k)) for k in columns})


# Columns kept as text by `read_csv`: a short commit hash such as 81598e5 reads as a number.
TEXT_COLUMNS = ("commit",)


def read_csv(path, raw=False):
    """Rows of a CSV written by `write_csv`, numbers as numbers (`raw`: every value as
    written, for rows that are written back unchanged)."""
    def value(k, v):
        if raw or k in TEXT_COLUMNS:
            return v or None
        try:
            return int(v)
        except ValueError:
            try:
                return float(v)
            except ValueError:
                return v or None
    with open(path, newline="") as fh:
        return [{k: value(k, v) for k, v in row.items()} for row in csv.DictReader(fh)]


def _fmt(v):
    if isinstance(v, float):
        return f"{v:.4g}"
    if isinstance(v, dict):
        return " ".join(f"{k}={x}" for k, x in v.items())
    return "" if v is None else v


def print_table(rows):
    print(f"\n{'implementation':32s} {'mechanism':18s} {'dtype':8s} {'rate (steps/s)':>15s} "
          f"{'x numpy':>8s} {'x numba':>8s} {'compile s':>9s} {'load':>9s}")
    for r in rows:
        if r.get("error") or r.get("skipped"):
            print(f"{r['label']:32s} {r['mechanism']:18s} {r['dtype']:8s}  "
                  f"{r.get('error') or r.get('skipped')}")
            continue
        ratio = lambda k: f"{r[k]:8.1f}" if r.get(k) else f"{'':8s}"  # noqa: E731
        label = r["label"] + (" [shared graph]" if r["graph"] == "shared" else "")
        print(f"{label:32s} {r['mechanism']:18s} {r['dtype']:8s} {r['rate']:15.3g} {ratio('ratio_vs_numpy')} "
              f"{ratio('ratio_vs_numba')} {r.get('compile_s', 0):9.2f} "
              f"{r['load_start']:4.1f}-{r['load_end']:<4.1f}")


INTEGRATION_COLUMNS = ["table", "label", "impl", "case", "mechanism", "method", "events", "dtype", "batch", "agents",
                       "devices", "steps", "runs", "compile_s", "run_s", "run_min_s", "rate", "ratio_vs_rk4",
                       "triggers_total", "diverged", "diverged_step", "zeno_suspected", "unresolved_steps",
                       "peak_rss_mb", "load_start", "load_end", "device", "cpu", "cores", "versions", "commit", "date",
                       "retried", "error", "skipped"]
