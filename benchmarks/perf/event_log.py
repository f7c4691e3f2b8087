"""What the event log costs: `simulate` with and without `record_events`, side by side.

    python -m benchmarks.perf --only event_log           # N = 6, B = 4096, grid and located
    python -m benchmarks.perf --only event_log --quick   # a small check that it runs

The workload is the benchmark's target one (`python -m benchmarks.perf`): N = 6
agents, B = 4096 scenarios, the paper's G1 and G2 alternating over the batch (one
Laplacian per scenario), initial states uniform in [-1, 1], RK4, dt = 1e-3, the
paper's two rules; grid events over 1000 steps and located events over 100. Each
case runs without the log and with `record_events` (`RECORD_EVENTS` events per
scenario, more than these horizons produce, so nothing is dropped) in the same
process, one after the other: one warm-up call (compilation) and the median of
several calls. `ratio` is the time with the log over the time without.
Writes `results/perf/event_log.csv` (`results/perf/quick/` with --quick). The
cases run in this one process (the part's command), so the two sides of a ratio
share the machine's state.
"""

from __future__ import annotations

import csv
import datetime
import os
import platform
import sys
import time
from pathlib import Path

import numpy as np

DT = 1e-3
BATCH, AGENTS = 4096, 6
RECORD_EVENTS = 4096
MECHANISMS = ("adaptive", "constant_threshold")
RHO = 0.1
COLUMNS = ("mechanism", "events", "batch", "agents", "steps", "record_events", "runs", "compile_s", "run_s",
           "run_min_s", "rate", "ratio", "triggers_total", "events_kept", "events_dropped", "device", "cpu",
           "cores", "load_start", "load_end", "versions", "date")


def cases(quick: bool) -> list[dict]:
    """The measurements: each rule, grid and located, without and with the log (in that order)."""
    batch = 256 if quick else BATCH
    out = []
    for mechanism in MECHANISMS:
        for events, steps in (("grid", 50 if quick else 1000), ("located", 20 if quick else 100)):
            for record in (None, RECORD_EVENTS):
                out.append(dict(mechanism=mechanism, events=events, batch=batch, agents=AGENTS, steps=steps,
                                record_events=record, runs=1 if quick else 5))
    return out


def workload(batch, seed=0):
    """The scenarios: G1 and G2 alternating (one Laplacian per scenario), initial
    states uniform in [-1, 1] (the arrays of `benchmarks.perf`'s target workload)."""
    import etc_jax as ej
    from etc_jax.problem.graphs import G1, G2, PAPER_PINNING

    rng = np.random.default_rng(seed)
    laps = np.stack([(G1, G2)[i % 2] for i in range(batch)])
    pins = np.stack([PAPER_PINNING[("G1", "G2")[i % 2]] for i in range(batch)])
    return ej.Scenario.from_arrays(laplacian=laps, pinning=pins, x=rng.uniform(-1, 1, (batch, AGENTS)),
                                   v=rng.uniform(-1, 1, (batch, AGENTS)), leader_x=rng.uniform(-1, 1, batch),
                                   leader_v=rng.uniform(-1, 1, batch))


def measure(case: dict) -> dict:
    """One case's timings and counts (a row of event_log.csv but the ratio)."""
    import jax

    import etc_jax as ej

    sc = workload(case["batch"])
    mech = ej.AdaptiveETM() if case["mechanism"] == "adaptive" else ej.ConstantThresholdETM(rho=RHO)
    holder = {}

    def call():
        res = ej.simulate(sc, mech, T=case["steps"] * DT, dt=DT, events=case["events"],
                          record_events=case["record_events"])
        holder["res"] = jax.block_until_ready(res)

    load_start = os.getloadavg()[0]
    t0 = time.perf_counter()
    call()
    first = time.perf_counter() - t0
    times = []
    for _ in range(case["runs"]):
        t0 = time.perf_counter()
        call()
        times.append(time.perf_counter() - t0)
    median = float(np.median(times))
    res = holder["res"]
    log = res.event_log
    return dict(case, compile_s=first - median, run_s=median, run_min_s=float(np.min(times)),
                rate=case["batch"] * case["steps"] / median, triggers_total=int(np.asarray(res.triggers).sum()),
                events_kept="" if log is None else int(np.sum(log.count)),
                events_dropped="" if log is None else int(np.sum(log.dropped)),
                device=f"{jax.devices()[0].platform} x{len(jax.devices())}", cpu=platform.processor() or "cpu",
                cores=os.cpu_count(), load_start=load_start, load_end=os.getloadavg()[0],
                versions=f"python={platform.python_version()} jax={jax.__version__} numpy={np.__version__}",
                date=datetime.datetime.now().isoformat(timespec="seconds"))


def with_ratios(rows: list[dict]) -> list[dict]:
    """`ratio`: each row's time over the time of the same case without the log."""
    base = {(r["mechanism"], r["events"]): r["run_s"] for r in rows if r["record_events"] is None}
    return [dict(r, ratio=r["run_s"] / base[r["mechanism"], r["events"]]) for r in rows]


def run(out: Path, quick: bool) -> list[dict]:
    """Every case, then the ratios; writes `out / "event_log.csv"` and prints each ratio."""
    rows = []
    for case in cases(quick):
        rows.append(measure(case))
        r = rows[-1]
        print(f"{r['mechanism']:>18} {r['events']:>7} log={r['record_events']!s:>5}: {r['run_s']:.4g} s "
              f"({r['rate']:.3g} scenario-steps/s)", file=sys.stderr, flush=True)
    rows = with_ratios(rows)
    out.mkdir(parents=True, exist_ok=True)
    with open(out / "event_log.csv", "w", newline="") as f:
        writer = csv.DictWriter(f, fieldnames=COLUMNS)
        writer.writeheader()
        for r in rows:
            writer.writerow({k: ("" if r[k] is None else r[k]) for k in COLUMNS})
    for r in rows:
        if r["record_events"] is not None:
            print(f"{r['mechanism']} {r['events']}: with the log {r['ratio']:.2f}x the time without")
    print(f"wrote {out / 'event_log.csv'}")
    return rows
