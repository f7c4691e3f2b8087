"""How sensitive trigger counts are to the last bit of the initial state.

    etc-jax conditioning [--out DIR] [--copies N] [--T T] [--ulps N ...] [--events grid located]

(or `python -m benchmarks.conditioning ...` from a source checkout).

The relative baseline (`ConstantThresholdETM(rho=0.1)`, a chattering rule) on the
paper's G1, seed 0, float64, dt = 1e-3, T = 10 s: `copies` scenarios whose
initial positions and velocities differ from seed 0's by at most one unit in
the last place (copy 0 is seed 0's own; in copy j > 0 every component moves by
-1, 0 or +1 ulp, drawn from a seeded generator); and the same with 1000 ulps
(about 1e-13 relative, the size of the difference between two implementations
that round differently). One run per event mode with the
trajectory recorded every second gives, from the same simulation, the broadcast
counts at T = 1, 2, ..., 10 s (counting is causal, so the count at T = 3 s is
what a run of horizon 3 s gives) and the largest state difference from copy 0.

Writes `conditioning.csv` to DIR (results/conditioning/ by default) and prints the
table; `etc-jax paper` runs the same function for its report.
"""

from __future__ import annotations

import argparse
import math
import sys
import time
from pathlib import Path

import jax

jax.config.update("jax_enable_x64", True)

import numpy as np  # noqa: E402

import etc_jax as ej  # noqa: E402

DEFAULT_OUT = Path("results/conditioning")
HORIZONS = (1.0, 3.0, 10.0)  # the horizons the report quotes (every second is in the csv)
COLUMNS = ["ulps", "events", "T", "copies", "count_seed", "count_min", "count_median", "count_max", "count_std",
           "spread_relative", "distinct_counts", "state_diff_max", "zeno_suspected", "seconds"]


def perturbed_scenarios(graph="G1", seed=0, copies=64, ulps=1, rng_seed=0):
    """`copies` scenarios: the paper's scenario `seed` and copies with every
    initial position and velocity moved by -`ulps`, 0 or +`ulps` units in the last
    place (copy 0 unmoved)."""
    sc = ej.paper_scenario(graph, seed=seed)
    rng = np.random.default_rng(rng_seed)
    x0, v0 = np.asarray(sc.x, np.float64), np.asarray(sc.v, np.float64)

    def moved(a):
        steps = rng.integers(-1, 2, (copies,) + a.shape)
        steps[0] = 0
        up, down = a, a
        for _ in range(ulps):
            up, down = np.nextafter(up, np.inf), np.nextafter(down, -np.inf)
        return np.where(steps > 0, up, np.where(steps < 0, down, a))

    laplacian, pinning = ej.paper_graph(graph)
    b = copies
    return ej.Scenario.from_arrays(
        laplacian=np.broadcast_to(laplacian, (b,) + laplacian.shape),
        pinning=np.broadcast_to(pinning, (b,) + pinning.shape),
        x=moved(x0), v=moved(v0),
        leader_x=np.full(b, float(sc.leader_x)), leader_v=np.full(b, float(sc.leader_v)))


DT = 1e-3  # the paper's step


def measure(events=("grid", "located"), copies=64, T=10.0, dt=DT, rho=0.1, graph="G1", seed=0,
            ulps=(1,), log=lambda m: None):
    """Rows (dicts) of count spread and state difference per perturbation size,
    event mode and horizon T = 1, 2, ..., `T` s. A mode the simulator does not
    offer is skipped with a log line."""
    per_second = int(round(1.0 / dt))
    rows = []
    for k, mode in ((k, m) for k in ulps for m in events):
        sc = perturbed_scenarios(graph, seed, copies, k)
        started = time.perf_counter()
        try:
            res = ej.simulate(sc, ej.ConstantThresholdETM(rho=rho), T=T, dt=dt, events=mode,
                              record_every=per_second)
        except NotImplementedError as err:
            log(f"conditioning: events={mode!r} skipped ({err})")
            continue
        seconds = time.perf_counter() - started
        tr = res.trajectory
        counts = np.cumsum(np.asarray(tr.broadcasts).sum(axis=-1), axis=1)  # (copies, samples)
        times = np.asarray(tr.time)[0]
        x, v = np.asarray(tr.x), np.asarray(tr.v)
        diff = np.maximum(np.abs(x - x[:1]).max(axis=2), np.abs(v - v[:1]).max(axis=2))  # (copies, samples)
        zeno = int(np.asarray(res.zeno_suspected).sum())
        for j, t in enumerate(times):
            if j == 0:
                continue
            c = counts[:, j]
            median = float(np.median(c))
            rows.append(dict(
                ulps=k, events=mode, T=round(float(t), 9), copies=copies, count_seed=int(c[0]), count_min=int(c.min()),
                count_median=median, count_max=int(c.max()), count_std=float(c.std()),
                spread_relative=float((c.max() - c.min()) / median) if median else float("nan"),
                distinct_counts=int(np.unique(c).size), state_diff_max=float(diff[:, j].max()),
                zeno_suspected=zeno, seconds=seconds))
    return rows


def write_csv(path: Path, rows):
    path.parent.mkdir(parents=True, exist_ok=True)
    lines = [",".join(COLUMNS)] + [",".join(f"{r[c]:.6g}" if isinstance(r[c], float) else str(r[c])
                                            for c in COLUMNS) for r in rows]
    path.write_text("\n".join(lines) + "\n")


def print_table(rows, horizons=HORIZONS):
    print(f"{'ulps':>5} {'events':>8} {'T':>5} {'seed':>6} {'min':>6} {'median':>7} {'max':>6} {'std':>7} "
          f"{'(max-min)/med':>13} {'distinct':>8} {'max |dstate|':>12}")
    for r in rows:
        if any(abs(r["T"] - h) < 1e-9 for h in horizons):
            print(f"{r['ulps']:>5} {r['events']:>8} {r['T']:>5g} {r['count_seed']:>6} {r['count_min']:>6} {r['count_median']:>7g} "
                  f"{r['count_max']:>6} {r['count_std']:>7.2f} {100 * r['spread_relative']:>12.2f}% "
                  f"{r['distinct_counts']:>8} {r['state_diff_max']:>12.2e}")


def main(argv=None, prog="etc-jax conditioning"):
    p = argparse.ArgumentParser(prog=prog, description=__doc__.split("\n\n")[0],
                                formatter_class=argparse.ArgumentDefaultsHelpFormatter)
    p.add_argument("--out", type=Path, default=DEFAULT_OUT,
                   help="output folder (conditioning.csv), relative to the working directory")
    p.add_argument("--copies", type=int, default=64, help="perturbed copies of the initial state (copy 0 unmoved)")
    p.add_argument("--T", type=float, default=10.0, help="horizon in seconds (counts at every whole second)")
    p.add_argument("--ulps", type=int, nargs="+", default=[1, 1000],
                   help="perturbation sizes in units in the last place")
    p.add_argument("--events", nargs="+", default=["grid", "located"], choices=list(ej.simulation.simulator.EVENTS),
                   help="event modes")
    args = p.parse_args(argv)
    # As `etc-jax paper`, which runs `measure` for its report: the same programs.
    ej.use_host_devices()  # one host device per core, before JAX's first computation
    ej.use_loop_kernels()  # each simulation loop one XLA:CPU kernel (etc_jax.execution.sharding)
    if not (math.isfinite(args.T) and args.T >= 1):
        p.error(f"--T must be at least 1 s (the counts are read at every whole second), got {args.T}")
    try:
        ej.simulation.simulator.grid_steps(args.T, DT)
    except ValueError as err:
        p.error(f"--T: {err}")
    if args.copies < 2:
        p.error(f"--copies must be at least 2, got {args.copies}")
    if min(args.ulps) < 1:
        p.error(f"--ulps must be positive, got {args.ulps}")
    rows = measure(tuple(args.events), args.copies, args.T, ulps=tuple(args.ulps), log=lambda m: print(m, file=sys.stderr))
    write_csv(args.out / "conditioning.csv", rows)
    print_table(rows)
    print(f"wrote {args.out / 'conditioning.csv'}", file=sys.stderr)

