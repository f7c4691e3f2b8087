"""Throughput of etc_jax against its peers, side by side; scaling in batch and agents.

    python -m benchmarks.perf            # everything, ~10 minutes on 2 cores
    python -m benchmarks.perf --quick    # the main table and a few scaling points, ~2 minutes
    python -m benchmarks.perf --only sparse   # edge-list scenarios against N (sparse.csv)
    python -m benchmarks.perf --only located  # grid beside located events (located.csv)
    python -m benchmarks.perf --only dense    # per-scenario dense graphs, N = 12-50 (dense.csv)
    python -m benchmarks.perf --only integration  # RK4 beside method="dopri5" (integration.csv)
    python -m benchmarks.perf --only event_log    # simulate with and without record_events (event_log.csv)

Writes `perf.csv` (the side-by-side table, the ablation of the optimisations),
`scaling.csv` (batch sizes, chunk sizes, agent counts, with peak memory) and three
plots to `results/perf/` (`results/perf/quick/` with --quick), and prints a short
table. Every measurement runs in a fresh subprocess, one at a time: that isolates
its peak memory (`resource.getrusage(RUSAGE_SELF).ru_maxrss`, the process high-water
mark, which includes the ~0.3 GB of an idle JAX process: see the `idle` row) and
lets the XLA host device count (`XLA_FLAGS=--xla_force_host_platform_device_count`)
and the precision differ between rows.

The unit is the scenario-step: one scenario advanced by one grid step. The main
workload is the target one: N = 6 agents, B = 4096 scenarios, RK4, dt = 1e-3, the
paper's two mechanisms (`AdaptiveETM()`, `ConstantThresholdETM(rho=0.1)`), the
paper's graphs G1 and G2 alternating over the batch (one Laplacian per scenario),
initial states uniform in [-1, 1]. Each grid implementation (etc_jax, numpy,
numba) runs the same steps; after one warm-up call (which for etc_jax and numba
includes compilation: `compile_s` = first call - median call), the median of
several calls gives the rate. `solve_ivp` (scipy's RK45 with event location, the
trigger functions as terminal events, held values updated at each event: what a
researcher writes first) runs a few scenarios over the same horizon; its rate
counts the horizon in dt-steps. The machine is recorded in every row (CPU, cores,
load average at the start and end of the measurement, versions).
"""

from __future__ import annotations

import argparse
import json
import os
import time
from pathlib import Path

from . import io, workers
from .cases import (ablation_cases, dense_cases, integration_cases, located_cases, main_cases, scaling_cases,
                    sparse_cases)
from .flops import QUOTED_PEAK
from .io import (COLUMNS, DENSE_COLUMNS, INTEGRATION_COLUMNS, LOCATED_COLUMNS, MACHINE_KEYS, SCALING_COLUMNS,
                 SPARSE_COLUMNS, print_table, read_csv, write_csv)
from .plots import plots, sparse_plot
from .workers import run_worker
from .workloads import MECHANISMS, ROOT


def located_ratios(rows):
    """ratio_located_vs_grid: a located row's rate over the grid row of the same
    mechanism, graph, loop kernels, dtype, steps and share; ratio_vs_scipy: a located etc_jax row's rate over
    scipy's (same mechanism and steps) where there is one; ratio_vs_numba: over the located
    numba row's (`benchmarks.numba_located`) of the same mechanism, graph, dtype and steps."""
    def key(r):
        return r["mechanism"], r["graph"], r.get("loop_kernels", True), r["dtype"], r["steps"], r.get("share")

    grid = {key(r): r["rate"] for r in rows
            if r.get("rate") and r["impl"] == "etc_jax" and r.get("events") == "grid"}
    scipy = {(r["mechanism"], r["steps"]): r["rate"] for r in rows if r.get("rate") and r["impl"] == "scipy"}

    def peer_key(r):
        return r["mechanism"], r["graph"], r["dtype"], r["steps"]

    numba = {peer_key(r): r["rate"] for r in rows if r.get("rate") and r["impl"] == "numba_located"}
    for r in rows:
        if not r.get("rate") or r["impl"] != "etc_jax" or r.get("events") != "located":
            continue
        if key(r) in grid:
            r["ratio_located_vs_grid"] = r["rate"] / grid[key(r)]
        if (r["mechanism"], r["steps"]) in scipy and r["graph"] == "per_scenario":
            r["ratio_vs_scipy"] = r["rate"] / scipy[r["mechanism"], r["steps"]]
        if peer_key(r) in numba:
            r["ratio_vs_numba"] = r["rate"] / numba[peer_key(r)]


def spawn_rows(cases, info, timeout=600):
    """Each case in a fresh worker (`spawn`), one dot per case, and the machine's
    keys added to every row."""
    rows = []
    for case in cases:
        rows.append(dict(workers.spawn(case, timeout=timeout), **{k: info[k] for k in MACHINE_KEYS}))
        print(".", end="", flush=True)
    print()
    return rows


def run_located(out, quick, info):
    rows = spawn_rows(located_cases(quick), info)
    located_ratios(rows)
    write_csv(out / "located.csv", rows, LOCATED_COLUMNS)
    print(f"\n{'implementation':40s} {'mechanism':18s} {'rate (steps/s)':>15s} {'located/grid':>12s} "
          f"{'x scipy':>8s} {'x numba':>8s} {'events/s':>10s} {'zeno':>5s} {'load':>9s}  counts = etc_jax (float64)")
    for r in rows:
        if r.get("error") or r.get("skipped"):
            print(f"{r['label']:40s} {r['mechanism']:18s}  {r.get('error') or r.get('skipped')}")
            continue
        cell = lambda k, f: format(r[k], f) if r.get(k) is not None else ""  # noqa: E731
        check = (f"{r['counts_equal']} of {r['counts_checked']} scenarios" if r.get("counts_checked") is not None
                 else "")
        print(f"{r['label']:40s} {r['mechanism']:18s} {r['rate']:15.3g} {cell('ratio_located_vs_grid', '12.3f'):>12s} "
              f"{cell('ratio_vs_scipy', '8.3g'):>8s} {cell('ratio_vs_numba', '8.3f'):>8s} "
              f"{cell('events_per_s', '10.3g'):>10s} "
              f"{cell('zeno_suspected', 'd'):>5s} {r['load_start']:4.1f}-{r['load_end']:<4.1f}  {check}")
    print(f"wrote {out / 'located.csv'}")


def run_dense(out, quick, info):
    """The dense section: spawn its cases, write dense.csv, print the rates and the
    speed-up of each row against the first of its (N, mechanism)."""
    rows = spawn_rows(dense_cases(quick), info)
    first = {}
    for r in rows:
        key = (r["agents"], r["mechanism"])
        if r.get("rate"):
            first.setdefault(key, r["rate"])
            r["ratio_vs_first"] = r["rate"] / first[key]
    write_csv(out / "dense.csv", rows, DENSE_COLUMNS)
    print(f"\n{'N':>3s} {'mechanism':18s} {'switches':44s} {'scenario-steps/s':>16s} {'speed-up':>8s} {'load':>9s}")
    for r in rows:
        if not r.get("rate"):
            print(f"{r['agents']:3d} {r['mechanism']:18s} {r['label']:44s}  {r.get('error') or r.get('skipped')}")
            continue
        print(f"{r['agents']:3d} {r['mechanism']:18s} {r['label']:44s} {r['rate']:16.3g} {r['ratio_vs_first']:8.2f} "
              f"{r['load_start']:4.1f}-{r['load_end']:<4.1f}")
    print(f"wrote {out / 'dense.csv'}")


def run_sparse(out, quick, info):
    """The sparse section: spawn its cases, write sparse.csv and sparse.png, print them."""
    rows = []
    for case in sparse_cases(quick):
        row = workers.spawn(case, timeout=600)
        rows.append(dict(row, **{k: info[k] for k in MACHINE_KEYS}))
        r = rows[-1]
        print(f"  {r['label']:44s} N = {r['agents']:6d}: " + (
            f"{r['agent_rate']:.3g} agent-steps/s, {r['rate']:.3g} scenario-steps/s, "
            f"{r['peak_rss_mb']:.0f} MB, load {r['load_start']:.1f}-{r['load_end']:.1f}"
            if r.get("agent_rate") else f"error: {r.get('error')}"), flush=True)
    write_csv(out / "sparse.csv", rows, SPARSE_COLUMNS)
    sparse_plot(out, rows)
    return rows


def add_ratios(rows, flops, peak):
    ref = {}
    for r in rows:
        if r.get("rate") and r["impl"] in ("numpy", "numba"):
            ref[(r["impl"], r["mechanism"], r["dtype"], r["graph"], r["batch"])] = r["rate"]
    for r in rows:
        if not r.get("rate"):
            continue
        key = (r["mechanism"], r["dtype"], r["graph"], r["batch"])
        for impl in ("numpy", "numba"):
            if (impl, *key) in ref and r["impl"] != impl:
                r[f"ratio_vs_{impl}"] = r["rate"] / ref[(impl, *key)]
        if flops and r["mechanism"] in flops and r.get("agents") == 6:
            r["flops_per_step"] = flops[r["mechanism"]]["flops"]
            r["flop_rate"] = r["rate"] * r["flops_per_step"]
            r["peak_fraction"] = r["flop_rate"] / peak


def run_integration(out, quick, info):
    rows = spawn_rows(integration_cases(quick), info, timeout=1800)
    rk4 = {(r["case"], r["mechanism"], r["events"]): r["rate"] for r in rows
           if r.get("rate") and r["method"] == "rk4"}
    for r in rows:
        base = rk4.get((r["case"], r["mechanism"], r["events"]))
        if r.get("rate") and base:
            r["ratio_vs_rk4"] = r["rate"] / base
    write_csv(out / "integration.csv", rows, INTEGRATION_COLUMNS)
    print(f"\n{'implementation':48s} {'mechanism':18s} {'rate (steps/s)':>15s} {'x rk4':>7s} {'diverged':>8s} "
          f"{'step':>5s} {'unresolved':>10s}")
    for r in rows:
        if r.get("error"):
            print(f"{r['label']:48s} {r['mechanism']:18s}  {r['error']}")
            continue
        ratio = format(r["ratio_vs_rk4"], "7.3f") if r.get("ratio_vs_rk4") else ""
        print(f"{r['label']:48s} {r['mechanism']:18s} {r['rate']:15.3g} {ratio:>7s} {r['diverged']:8d} "
              f"{r['diverged_step']:5d} {r['unresolved_steps']:10d}")
    print(f"wrote {out / 'integration.csv'}")


def run_event_log(out, quick, info):
    from . import event_log  # in this process: both sides of each ratio side by side

    event_log.run(out, quick)


# The parts of `--only`: the first three write perf.csv (main, ablation) and scaling.csv;
# the others each their own CSV.
TABLE_PARTS = ("main", "ablation", "scaling")
PARTS = TABLE_PARTS + ("sparse", "located", "dense", "integration", "event_log")


def main(argv=None, prog="python -m benchmarks.perf"):
    parser = argparse.ArgumentParser(prog=prog, description=__doc__.split("\n\n")[0])
    parser.add_argument("--quick", action="store_true", help="fewer steps, runs and scaling points")
    parser.add_argument("--out", type=Path, default=None, help="output folder (default results/perf)")
    parser.add_argument("--only", default=None,
                        help="comma-separated parts: main, ablation, scaling, sparse, located, dense, integration, event_log "
                             "(default: main, ablation, scaling; --quick: main, scaling)")
    parser.add_argument("--replot", action="store_true", help="redraw the plots from the CSV files")
    parser.add_argument("--worker", help=argparse.SUPPRESS)
    args = parser.parse_args(argv)
    from etc_jax.execution import sharding

    # Each worker's device count comes from its XLA_FLAGS (`_run_case`), which this keeps;
    # its loop kernels from ETC_JAX_LOOP_KERNELS (`spawn`).
    sharding.use_host_devices()
    sharding.use_loop_kernels()
    if args.worker:
        print(json.dumps(run_worker(json.loads(args.worker))))
        return
    out = args.out or (ROOT / "results" / "perf" / ("quick" if args.quick else ""))
    if args.replot:
        plots(out, read_csv(out / "perf.csv"), read_csv(out / "scaling.csv"))
        return
    parts = set((args.only or ("main,scaling" if args.quick else "main,ablation,scaling")).split(","))
    unknown = sorted(parts - set(PARTS))
    if unknown:
        # Checked first: a misspelt part ran nothing and then wrote an empty perf.csv.
        parser.error(f"--only: unknown part {unknown[0]!r}; the parts are {', '.join(PARTS)}")
    out.mkdir(parents=True, exist_ok=True)
    info = io.machine()
    print(f"{info['cpu']}, {info['cores']} cores; load average {os.getloadavg()[0]:.2f}; {info['versions']}")
    separate = {"sparse": run_sparse, "located": run_located, "dense": run_dense,  # each its own CSV
                "integration": run_integration, "event_log": run_event_log}
    if not parts & set(TABLE_PARTS):
        for part in PARTS:
            if part in parts and part in separate:
                separate[part](out, args.quick, info)
        return

    t_start = time.time()
    meta = [workers.spawn(dict(impl="flops", label="flops per scenario-step", runs=1)),
            workers.spawn(dict(impl="matmul", label="float32 matrix product 4096^2", runs=3)),
            workers.spawn(dict(impl="idle", label="idle JAX process"))]
    flops = meta[0] if "error" not in meta[0] else {}
    peak = meta[1].get("rate") or QUOTED_PEAK
    for m in MECHANISMS:
        if m in flops:
            print(f"flops per scenario-step, {m}: {flops[m]['flops']:.0f} "
                  f"(+ {flops[m]['other']:.0f} comparisons/selects/integer ops; sin = {flops['sin_flops']:.0f})")
    print(f"float32 matrix product: {peak:.3g} flop/s measured (quoted for this machine: {QUOTED_PEAK:.2g}); "
          f"idle JAX process {meta[2].get('peak_rss_mb', float('nan')):.0f} MB")

    main_rows = []
    if "main" in parts:
        for case in main_cases(args.quick):
            main_rows.append(dict(workers.spawn(case), table="main"))
            print(".", end="", flush=True)
    if "ablation" in parts:
        for case in ablation_cases(args.quick):
            main_rows.append(workers.spawn(case))
            print(".", end="", flush=True)
    scaling_rows = []
    if "scaling" in parts:
        for case in scaling_cases(args.quick):
            scaling_rows.append(workers.spawn(case))
            print(".", end="", flush=True)
    print()
    for part in PARTS:
        if part in parts and part in separate:
            separate[part](out, args.quick, info)
    add_ratios(main_rows, flops, QUOTED_PEAK)
    for m in meta:
        m.update(table="meta", mechanism="", dtype="float32" if m["impl"] != "idle" else "", graph="",
                 batch="", rate=m.get("rate"))
    if "sin_flops" in flops:
        meta[0]["flops_per_step"] = " ".join(f"{m}={flops[m]['flops']:.0f}" for m in MECHANISMS)
    all_rows = meta + main_rows
    for r in all_rows + scaling_rows:
        r.update({k: info[k] for k in MACHINE_KEYS})
    # A table that was not rerun keeps its rows: `--only ablation` leaves the main
    # table of perf.csv, `--only main` the scaling rows (before, each run rewrote both
    # files with only what it ran).
    if parts & {"main", "ablation"}:
        if (out / "perf.csv").exists():
            kept = {"main", "ablation"} - parts
            all_rows += [r for r in read_csv(out / "perf.csv", raw=True) if r.get("table") in kept]
        write_csv(out / "perf.csv", all_rows, COLUMNS)
    if "scaling" in parts:
        write_csv(out / "scaling.csv", scaling_rows, SCALING_COLUMNS)
    print_table([r for r in main_rows if r.get("table") == "main"])
    abl = [r for r in main_rows if r.get("table") == "ablation"]
    if abl:
        base = {r["mechanism"]: r for r in main_rows if r.get("table") == "main" and r["impl"] == "etc_jax"
                and r["dtype"] == "float32" and r["devices"] == 2 and r["graph"] == "per_scenario"}
        print("\nablation (float32, 2 host devices; each row adds one optimisation; the last is the default):")
        for r in abl + [dict(base[m], label="+ loop kernels (default)") for m in MECHANISMS if m in base]:
            if r.get("rate"):
                print(f"  {r['label']:48s} {r['mechanism']:18s} {r['rate']:10.3g}")
    for r in main_rows:
        if r.get("peak_fraction") and r["impl"] == "etc_jax" and r["dtype"] == "float32" \
                and r.get("table") == "main" and r["graph"] == "per_scenario":
            print(f"{r['label']}, {r['mechanism']}: {r['flop_rate']:.3g} flop/s = "
                  f"{100 * r['peak_fraction']:.1f}% of {QUOTED_PEAK:.2g}")
    # The figures of what ran, from the table as written (kept rows are text).
    plots(out, read_csv(out / "perf.csv") if parts & {"main", "ablation"} else [], scaling_rows)
    written = [name for name, ran in (("perf.csv", parts & {"main", "ablation"}), ("scaling.csv", "scaling" in parts))
               if ran]
    print(f"wrote {', '.join(f'{out}/{n}' for n in written)} and plots in {time.time() - t_start:.0f} s")
