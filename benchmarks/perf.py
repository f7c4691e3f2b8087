"""Throughput of etc_jax against its peers, side by side; scaling in batch and agents.

    python -m benchmarks.perf            # everything, ~10 minutes on 2 cores
    python -m benchmarks.perf --quick    # the main table and a few scaling points, ~2 minutes
    python -m benchmarks.perf --only sparse   # edge-list scenarios against N (sparse.csv)
    python -m benchmarks.perf --only located  # grid beside located events (located.csv)
    python -m benchmarks.perf --only dense    # per-scenario dense graphs, N = 12-50 (dense.csv)
    python -m benchmarks.perf --only integration  # RK4 beside method="dopri5" (integration.csv)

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
import csv
import datetime
import json
import os
import platform
import resource
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
DT = 1e-3
MAIN_BATCH, MAIN_AGENTS = 4096, 6
MECHANISMS = ("adaptive", "constant_threshold")
RHO = 0.1
# The located-events table (`--only located`): the exponential rule's parameters
# and the relative baseline's rho where it chatters.
EXPONENTIAL = dict(c0=0.01, c1=0.1, rate=0.5)
CHATTERING_RHO = 0.05
# The smallest share (`etc_jax.sharding.LANES`), what a call of one scenario
# computed before shares had one size per workload; rows with it beside the
# default show what a small call costs now.
SMALLEST_SHARE = 16
# How many of the workload's scenarios scipy's solve_ivp runs in that table.
SCIPY_SCENARIOS = 16
# The float32 matrix-product peak quoted for this machine (flop/s); the
# benchmark measures its own as well (`matmul` row).
QUOTED_PEAK = 1.1e11


# -- the workload ------------------------------------------------------------------------
def workload(batch, agents, graph="per_scenario", seed=0):
    """Arrays of the benchmark's scenarios (numpy, float64): the paper's G1/G2 for six
    agents, otherwise a ring lattice (two neighbours each side) with N/4 random
    chords per graph; leader link to agent 1 (weight 2)."""
    rng = np.random.default_rng(seed)
    count = 1 if graph == "shared" else batch
    if agents == 6:
        from etc_jax.graphs import G1, G2, PAPER_PINNING
        laps = np.stack([(G1, G2)[i % 2] for i in range(count)])
        pins = np.stack([PAPER_PINNING[("G1", "G2")[i % 2]] for i in range(count)])
    else:
        laps = np.stack([_ring_with_chords(agents, rng) for _ in range(count)])
        pins = np.zeros((count, agents))
        pins[:, 0] = 2.0
    arrays = dict(laplacian=laps, pinning=pins)
    if graph == "shared":
        arrays = dict(laplacian=laps[0], pinning=pins[0])
    arrays.update(x=rng.uniform(-1, 1, (batch, agents)), v=rng.uniform(-1, 1, (batch, agents)),
                  leader_x=rng.uniform(-1, 1, batch), leader_v=rng.uniform(-1, 1, batch))
    return arrays


def _ring_with_chords(n, rng):
    a = np.zeros((n, n))
    for i in range(n):
        for d in (1, 2):
            a[i, (i + d) % n] = a[(i + d) % n, i] = 1.0
    for _ in range(n // 4):
        i, j = rng.integers(n, size=2)
        if i != j:
            a[i, j] = a[j, i] = 1.0
    return np.diag(a.sum(axis=1)) - a


# -- the sparse workload (Scenario.from_edges) --------------------------------------------
SPARSE_FAMILIES = ("ring_chords", "erdos_renyi")
SPARSE_MEAN_DEGREE = 6


def sparse_edges(family, n, rng, mean_degree=SPARSE_MEAN_DEGREE):
    """(E, 2) edges of a connected graph on n agents, numbered from 0, never an N x N array.

    ring_chords: the ring lattice of `workload` (two neighbours each side) with n/4
    random chords (duplicates and self loops dropped). erdos_renyi: n * mean_degree / 2
    distinct uniform pairs (a G(n, m) graph of mean degree ~6), each component other
    than agent 0's linked to a uniform agent of agent 0's (scipy's connected components).
    """
    import scipy.sparse as sp
    from scipy.sparse import csgraph

    if family == "ring_chords":
        i = np.arange(n)
        pairs = [np.stack([i, (i + d) % n], 1) for d in (1, 2)] + [rng.integers(n, size=(n // 4, 2))]
    elif family == "erdos_renyi":
        pairs = [rng.integers(n, size=(int(1.1 * n * mean_degree / 2), 2))]
    else:
        raise ValueError(f"unknown sparse family {family!r}; choose one of {SPARSE_FAMILIES}")
    e = np.concatenate(pairs)
    e = np.unique(np.sort(e[e[:, 0] != e[:, 1]], axis=1), axis=0)
    if family == "erdos_renyi":
        e = e[rng.permutation(len(e))[: n * mean_degree // 2]]
        graph = sp.coo_matrix((np.ones(len(e)), (e[:, 0], e[:, 1])), shape=(n, n))
        _, label = csgraph.connected_components(graph, directed=False)
        main = np.flatnonzero(label == label[0])
        roots = [np.flatnonzero(label == c)[0] for c in np.unique(label) if c != label[0]]
        links = np.stack([roots, rng.choice(main, len(roots))], 1) if roots else np.zeros((0, 2), int)
        e = np.concatenate([e, links])
    return e


def _with_more_edges(edges, count, n, rng):
    """`edges` with distinct uniform random edges added until there are `count`."""
    have = set(map(tuple, np.sort(edges, axis=1).tolist()))
    extra = []
    while len(have) < count:
        i, j = sorted(rng.integers(n, size=2).tolist())
        if i != j and (i, j) not in have:
            have.add((i, j))
            extra.append((i, j))
    return np.concatenate([edges, np.array(extra, int).reshape(-1, 2)])


def sparse_workload(batch, agents, family, graph="shared", seed=0, mean_degree=SPARSE_MEAN_DEGREE):
    """Arrays for `Scenario.from_edges`: one graph shared by the batch (or one per
    scenario, E made equal by adding random edges up to the largest), unit weights, leader link to
    agent 0 (weight 2), initial states uniform in [-1, 1]."""
    rng = np.random.default_rng(seed)
    count = 1 if graph == "shared" else batch
    graphs = [sparse_edges(family, agents, rng, mean_degree) for _ in range(count)]
    e = max(len(g) for g in graphs)
    edges = np.stack([_with_more_edges(g, e, agents, rng) for g in graphs]) if count > 1 else graphs[0]
    pinning = np.zeros(agents)
    pinning[0] = 2.0
    return dict(edges=edges, weights=np.ones(edges.shape[:-1]), pinning=pinning,
                x=rng.uniform(-1, 1, (batch, agents)), v=rng.uniform(-1, 1, (batch, agents)),
                leader_x=rng.uniform(-1, 1, batch), leader_v=rng.uniform(-1, 1, batch))


def _etc_jax_sparse(case):
    """One etc_jax measurement on a sparse workload, as an edge list or (layout
    "dense") as the same graph's N x N Laplacian."""
    import jax

    import etc_jax as ej

    arrays = sparse_workload(case["batch"], case["agents"], case["family"], case["graph"],
                             mean_degree=case.get("mean_degree", SPARSE_MEAN_DEGREE))
    n_edges = int(arrays["edges"].shape[-2])
    t0 = time.perf_counter()
    if case["layout"] == "dense":
        n = case["agents"]
        edges, w = arrays.pop("edges"), arrays.pop("weights")
        e3 = edges.reshape((-1,) + edges.shape[-2:])
        w2 = w.reshape(-1, edges.shape[-2])
        lap = np.zeros((len(e3), n, n))
        for b in range(len(e3)):
            np.add.at(lap[b], (e3[b, :, 0], e3[b, :, 1]), -w2[b])
            np.add.at(lap[b], (e3[b, :, 1], e3[b, :, 0]), -w2[b])
        lap -= np.einsum("bi,ij->bij", lap.sum(axis=2), np.eye(n))
        lap = np.broadcast_to(lap, (case["batch"], n, n))
        sc = ej.Scenario.from_arrays(laplacian=lap, pinning=np.broadcast_to(arrays.pop("pinning"),
                                     (case["batch"], n)), **arrays)
    else:
        sc = ej.Scenario.from_edges(**arrays)
    build_s = time.perf_counter() - t0
    mech = ej.AdaptiveETM() if case["mechanism"] == "adaptive" else ej.ConstantThresholdETM(rho=RHO)
    steps = case["steps"]
    holder = {}

    def call():
        res = ej.simulate(sc, mech, T=steps * DT, dt=DT, max_batch=case.get("max_batch"))
        holder["res"] = jax.block_until_ready(res)

    first, median, best = _timed(call, case["runs"])
    res = holder["res"]
    b, n = case["batch"], case["agents"]
    return dict(compile_s=first - median, run_s=median, run_min_s=best, build_s=build_s,
                rate=b * steps / median, agent_rate=b * n * steps / median,
                edges=n_edges,
                max_degree=sc.laplacian.max_degree if sc.is_edge_list else None,
                triggers_total=int(np.asarray(res.triggers).sum()),
                diverged=int(np.asarray(res.diverged).sum()),
                **_plan_columns(ej.execution_plan(sc, mech, T=steps * DT, dt=DT,
                                                            max_batch=case.get("max_batch"))),
                device=f"{jax.devices()[0].platform} x{len(jax.devices())}")


# -- one measurement, in a worker process ----------------------------------------------------
def run_worker(case):
    load_start = os.getloadavg()[0]
    impl = case["impl"]
    out = dict(load_start=load_start)
    out.update(_IMPLS[impl](case))
    from etc_jax import sharding

    out["loop_kernels"] = sharding.loop_kernel_bytes() or False  # the threshold, or False: none
    out["load_end"] = os.getloadavg()[0]
    out["peak_rss_mb"] = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    return out


def _timed(fn, runs):
    t0 = time.perf_counter()
    fn()
    first = time.perf_counter() - t0
    times = []
    for _ in range(runs):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return first, float(np.median(times)), float(np.min(times))


def _etc_jax(case):
    import jax

    import etc_jax as ej

    options = ej.ExecutionOptions(**case.get("switches", {}))
    arrays = workload(case["batch"], case["agents"], case["graph"])
    b, n = case["batch"], case["agents"]
    arrays["laplacian"] = np.broadcast_to(arrays["laplacian"], (b, n, n))
    arrays["pinning"] = np.broadcast_to(arrays["pinning"], (b, n))
    if case["graph"] == "zeno":
        # The Zeno case: every scenario is the paper's G2 example (seed 0), where the
        # adaptive ETM accumulates events at one agent in continuous time.
        one = ej.paper_scenario("G2", seed=0)
        arrays = dict(laplacian=np.broadcast_to(np.asarray(one.laplacian), (b, n, n)),
                      pinning=np.broadcast_to(np.asarray(one.pinning), (b, n)),
                      x=np.broadcast_to(np.asarray(one.x), (b, n)), v=np.broadcast_to(np.asarray(one.v), (b, n)),
                      leader_x=np.full(b, float(one.leader_x)), leader_v=np.full(b, float(one.leader_v)))
    sc = ej.Scenario.from_arrays(**arrays)
    mech = _mechanism(case["mechanism"])
    steps = case["steps"]
    events = case.get("events", "grid")
    holder = {}

    def call():
        res = ej.simulate(sc, mech, T=steps * DT, dt=DT, max_batch=case.get("max_batch"), options=options,
                          **({} if events == "grid" else dict(events=events)))
        holder["res"] = jax.block_until_ready(res)

    first, median, best = _timed(call, case["runs"])
    res = holder["res"]
    dev = jax.devices()[0]
    triggers = int(np.asarray(res.triggers).sum())
    return dict(compile_s=first - median, run_s=median, run_min_s=best,
                rate=b * steps / median, triggers_total=triggers,
                diverged=int(np.asarray(res.diverged).sum()),
                events_per_s=triggers / median,
                zeno_suspected=int(np.asarray(res.zeno_suspected).sum()),
                event_overflow=int(np.asarray(res.event_overflow).sum()),
                **_plan_columns(ej.execution_plan(sc, mech, T=steps * DT, dt=DT,
                                                            max_batch=case.get("max_batch"))),
                device=f"{dev.platform} x{len(jax.devices())} ({platform.processor() or 'cpu'})")


def _plan_columns(plan):
    """A row's columns of how the batch ran (`etc_jax.execution_plan`):
    devices per call, scenarios per device and call (the workload's share), calls."""
    return dict(devices_used=plan.devices, share=plan.share, calls=plan.calls)


def _mechanism(name):
    """The benchmark's rules by name: the paper's two, the exponential rule of
    issue 10 and the relative baseline at rho = 0.05 (a chattering rule)."""
    import etc_jax as ej

    return {"adaptive": lambda: ej.AdaptiveETM(),
            "constant_threshold": lambda: ej.ConstantThresholdETM(rho=RHO),
            "exponential": lambda: ej.ExponentialETM(**EXPONENTIAL),
            "chattering": lambda: ej.ConstantThresholdETM(rho=CHATTERING_RHO)}[name]()


def _numpy(case):
    from benchmarks import numpy_sim

    arrays = workload(case["batch"], case["agents"], case["graph"])
    steps, holder = case["steps"], {}

    def call():
        holder["res"] = numpy_sim.simulate(**arrays, mechanism=case["mechanism"], T=steps * DT, dt=DT,
                                           params=_numpy_params(case), dtype=case["dtype"])

    first, median, best = _timed(call, case["runs"])
    res = holder["res"]
    return dict(compile_s=0.0, run_s=median, run_min_s=best, rate=case["batch"] * steps / median,
                triggers_total=int(res["triggers"].sum()), diverged=int(res["diverged"].sum()),
                devices_used=1, device="cpu (numpy)")


def _numpy_params(case):
    return dict(rho=RHO) if case["mechanism"] == "constant_threshold" else None


def _numba(case):
    from benchmarks import numba_sim

    if not numba_sim.available():
        return dict(skipped="numba is not installed (pip install numba, or the bench extra)")
    import numba

    arrays = workload(case["batch"], case["agents"], case["graph"])
    steps, holder = case["steps"], {}

    def call():
        holder["res"] = numba_sim.simulate(**arrays, mechanism=case["mechanism"], T=steps * DT, dt=DT,
                                           rho=RHO, dtype=case["dtype"])

    first, median, best = _timed(call, case["runs"])
    res = holder["res"]
    return dict(compile_s=first - median, run_s=median, run_min_s=best,
                rate=case["batch"] * steps / median, triggers_total=int(res["triggers"].sum()),
                diverged=int(res["diverged"].sum()), devices_used=numba.get_num_threads(),
                device=f"cpu (numba, {numba.get_num_threads()} threads)")


def _scipy(case):
    """scipy's rate over the case's scenarios, one after the other; `max_events`
    broadcasts end a scenario early (`zeno_suspected` counts those that reach it)."""
    arrays = workload(case["batch"], case["agents"], case["graph"])
    steps, cap = case["steps"], case.get("max_events", 20000)
    _solve_ivp_scenario(arrays, 0, case["mechanism"], 10 * DT)  # imports, first calls
    t0 = time.perf_counter()
    counts = [_solve_ivp_scenario(arrays, b, case["mechanism"], steps * DT, cap) for b in range(case["batch"])]
    elapsed = time.perf_counter() - t0
    return dict(compile_s=0.0, run_s=elapsed, run_min_s=elapsed, rate=case["batch"] * steps / elapsed,
                triggers_total=int(sum(counts)), events_per_s=sum(counts) / elapsed,
                zeno_suspected=sum(c >= cap for c in counts), diverged=0, devices_used=1, device="cpu (scipy)")


def _solve_ivp_scenario(arrays, b, kind, horizon, max_events=20000):
    """One scenario with scipy's solve_ivp (RK45, rtol 1e-6, atol 1e-9): the trigger
    functions are terminal events; at each event the agents whose function reached
    0 broadcast and the integration restarts. Returns the number of broadcasts; the
    scenario stops once it reaches `max_events`."""
    from scipy.integrate import solve_ivp

    from benchmarks import numpy_sim as ns

    lap = arrays["laplacian"] if arrays["laplacian"].ndim == 2 else arrays["laplacian"][b]
    pin = arrays["pinning"] if arrays["pinning"].ndim == 1 else arrays["pinning"][b]
    n = lap.shape[0]
    x, v = arrays["x"][b], arrays["v"][b]
    x0, v0 = arrays["leader_x"][b], arrays["leader_v"][b]
    f = ns._f
    if kind == "adaptive":
        p = ns.ADAPTIVE
        xi = np.asarray(p["xi"] if n == 6 else (p["xi_default"],) * n)
        a, be, g, dl = p["alpha"], p["beta"], p["gamma"], p["delta"]
        y = np.concatenate([x, v, np.zeros(n), np.ones(n), np.full(n, p["d0"]), [x0, v0]])
        held = [x.copy()]

        def rhs(t, y):
            xx, vv, w, c, d = (y[i * n:(i + 1) * n] for i in range(5))
            lx, lv = y[5 * n], y[5 * n + 1]
            q = lap @ held[0] + pin * (held[0] - lx)
            u = -a * c * q - a * w
            return np.concatenate([vv, f(xx, vv) + u, -g * w - be * c * q,
                                   (be - a) * (held[0] - lx) * q + dl * (be * be - a * a) / be * w * q,
                                   -xi * q * q, [lv, f(lx, lv)]])

        def trigger(i):
            def g_i(t, y):
                q = lap[i] @ held[0] + pin[i] * (held[0][i] - y[5 * n])
                return (held[0][i] - y[i]) ** 2 - abs(y[4 * n + i]) * q * q
            return g_i

        def broadcast(i, y):
            held[0][i] = y[i]
    else:
        p = ns.CONSTANT_THRESHOLD
        h = lap + np.diag(pin)
        gain = p["margin"] * 2 * (ns.G / ns.LENGTH) / np.linalg.eigvalsh(h + h.T)[0]
        r1, r2 = RHO * p["position_weight"], RHO * p["velocity_weight"]
        y = np.concatenate([x, v, [x0, v0]])
        held = [x.copy(), v.copy()]

        def rhs(t, y):
            xx, vv, lx, lv = y[:n], y[n:2 * n], y[2 * n], y[2 * n + 1]
            u = -gain * (lap @ (held[0] + held[1]) + pin * ((xx - lx) + (vv - lv)))
            return np.concatenate([vv, f(xx, vv) + u, [lv, f(lx, lv)]])

        def trigger(i):
            def g_i(t, y):
                lx, lv = y[2 * n], y[2 * n + 1]
                zx = lap[i] @ held[0] + pin[i] * (held[0][i] - lx)
                zv = lap[i] @ held[1] + pin[i] * (held[1][i] - lv)
                return (held[0][i] - y[i]) ** 2 + (held[1][i] - y[n + i]) ** 2 - (r1 * zx * zx + r2 * zv * zv)
            return g_i

        def broadcast(i, y):
            held[0][i], held[1][i] = y[i], y[n + i]

    events = []
    for i in range(n):
        ev = trigger(i)
        ev.terminal, ev.direction = True, 1
        events.append(ev)
    t, count = 0.0, n  # everyone broadcasts at t = 0
    while t < horizon and count < max_events:
        sol = solve_ivp(rhs, (t, horizon), y, events=events, rtol=1e-6, atol=1e-9)
        t, y = sol.t[-1], sol.y[:, -1]
        if sol.status != 1:
            break
        for i in range(n):
            if len(sol.t_events[i]) or events[i](t, y) >= 0:
                broadcast(i, y)
                count += 1
    return count


def _flops(case):
    """Floating-point operations of one scenario-step (the one-scenario jaxpr)."""
    import jax
    import jax.numpy as jnp

    import etc_jax as ej
    from etc_jax.batch_last import vector_sin

    sin_cost = _count(jax.make_jaxpr(vector_sin)(jnp.float32(0.5)).jaxpr, 1.0)["flops"]
    out = dict(sin_flops=sin_cost)
    for kind in MECHANISMS:
        sc = ej.paper_scenario("G1", 0)
        mech = (ej.AdaptiveETM() if kind == "adaptive" else ej.ConstantThresholdETM(rho=RHO))
        dt, tol, bound = (jnp.float32(c) for c in (DT, 1e-2, 1e6))
        step, carry = ej.step_function(sc, mech, dt, tol, bound, method="rk4")
        jaxpr = jax.make_jaxpr(lambda c: step(c))(carry).jaxpr
        out[kind] = _count(jaxpr, sin_cost)
    return out


_FLOP_PRIMS = {"add", "sub", "mul", "div", "neg", "max", "min", "abs", "sqrt", "rsqrt", "exp", "log",
               "tanh", "pow", "round", "floor", "ceil", "sign", "exp2", "log1p", "expm1", "logistic"}


def _count(jaxpr, sin_cost):
    """flops: float arithmetic per element (integer_pow y: y - 1 products; sin/cos:
    `sin_cost`, the operations of the vectorised sin that runs), dot_general
    2 M N K, reductions n - 1; other: comparisons, selects, integer and logic ops."""
    import jax.extend.core as jc

    flops = other = 0.0
    for eqn in jaxpr.eqns:
        name = eqn.primitive.name
        subs = [p for p in eqn.params.values() if isinstance(p, (jc.ClosedJaxpr, jc.Jaxpr))]
        if name == "scan":
            body = eqn.params["jaxpr"].jaxpr
            c = _count(body, sin_cost)
            flops += eqn.params["length"] * c["flops"]
            other += eqn.params["length"] * c["other"]
            continue
        if name == "cond":
            counts = [_count(b.jaxpr, sin_cost) for b in eqn.params["branches"]]
            flops += max(c["flops"] for c in counts)
            other += max(c["other"] for c in counts)
            continue
        if subs:
            for s in subs:
                c = _count(s.jaxpr if isinstance(s, jc.ClosedJaxpr) else s, sin_cost)
                flops += c["flops"]
                other += c["other"]
            continue
        out = eqn.outvars[0].aval
        size = float(np.prod(out.shape)) if out.shape else 1.0
        floating = np.issubdtype(np.dtype(out.dtype), np.floating)
        if name == "dot_general":
            (lc, _), _ = eqn.params["dimension_numbers"]
            k = np.prod([eqn.invars[0].aval.shape[d] for d in lc])
            flops += 2 * size * k
        elif name in ("reduce_sum", "reduce_max", "reduce_min") and floating:
            inp = float(np.prod(eqn.invars[0].aval.shape))
            flops += inp - size
        elif name in ("sin", "cos") and floating:
            flops += sin_cost * size
        elif name == "integer_pow" and floating:
            flops += (abs(eqn.params["y"]) - 1) * size
        elif name in _FLOP_PRIMS and floating:
            flops += size
        elif name not in ("broadcast_in_dim", "reshape", "squeeze", "convert_element_type", "copy",
                          "slice", "concatenate", "transpose", "iota", "stack"):
            other += size
    return dict(flops=flops, other=other)


def _matmul(case):
    """The machine's float32 matrix-product rate: jnp.dot of two 4096 x 4096 matrices."""
    import jax
    import jax.numpy as jnp

    a = jnp.asarray(np.random.default_rng(0).standard_normal((4096, 4096)), jnp.float32)
    f = jax.jit(lambda a: a @ a)
    first, median, best = _timed(lambda: f(a).block_until_ready(), case["runs"])
    return dict(run_s=median, run_min_s=best, rate=2 * 4096**3 / best, device="cpu (XLA dot)")


def _idle(case):
    import jax

    import etc_jax as ej

    ej.simulate(ej.paper_scenario("G1", 0), ej.AdaptiveETM(), T=DT, dt=DT)
    return dict(device=f"{jax.devices()[0].platform} (import and one tiny simulate)")


_IMPLS = dict(etc_jax=_etc_jax, numpy=_numpy, numba=_numba, scipy=_scipy, flops=_flops,
              matmul=_matmul, idle=_idle, etc_jax_sparse=_etc_jax_sparse)


def spawn(case, timeout=300, retry=True):
    env = dict(os.environ, ETC_JAX_HOST_DEVICES="off", JAX_PLATFORMS="cpu")
    env.pop("XLA_FLAGS", None)
    env.update(case.get("env", {}))  # e.g. ETC_JAX_CHUNK_PER_DEVICE, the largest share
    # The worker asks for loop kernels itself (`main`) unless the case says not to;
    # a number is the threshold in bytes (`etc_jax.sharding.use_loop_kernels`).
    loops = case.get("loop_kernels", True)
    env["ETC_JAX_LOOP_KERNELS"] = "on" if loops is True else "off" if loops is False else str(loops)
    if case.get("devices", 1) > 1:
        env["XLA_FLAGS"] = f"--xla_force_host_platform_device_count={case['devices']}"
    env["JAX_ENABLE_X64"] = "1" if case.get("dtype") == "float64" else "0"
    env["PYTHONPATH"] = str(ROOT) + os.pathsep + env.get("PYTHONPATH", "")
    cmd = [sys.executable, "-m", "benchmarks.perf", "--worker", json.dumps(case)]
    try:
        proc = subprocess.run(cmd, cwd=ROOT, env=env, capture_output=True, text=True, timeout=timeout)
    except subprocess.TimeoutExpired:
        if retry:  # a hung worker: rerun it once, and say so in the CSV
            return dict(spawn(case, timeout, retry=False), retried="after a timeout")
        return dict(case, error=f"timed out after {timeout} s")
    if proc.returncode != 0:
        return dict(case, error=proc.stderr.strip().splitlines()[-1] if proc.stderr.strip() else "failed")
    return dict(case, **json.loads(proc.stdout.strip().splitlines()[-1]))


# -- the plan --------------------------------------------------------------------------------
def main_cases(quick):
    steps = 200 if quick else 1000
    runs = 3 if quick else 5
    base = dict(batch=MAIN_BATCH, agents=MAIN_AGENTS, graph="per_scenario", steps=steps, runs=runs)
    cases = []
    for mech in MECHANISMS:
        for dtype in ("float32", "float64"):
            for devices in (1, 2):
                cases.append(dict(base, impl="etc_jax", mechanism=mech, dtype=dtype, devices=devices,
                                  label=f"etc_jax, {devices} host device{'s' if devices > 1 else ''}"))
            cases.append(dict(base, impl="numpy", mechanism=mech, dtype=dtype, label="numpy"))
            if dtype == "float32" or not quick:
                cases.append(dict(base, impl="numba", mechanism=mech, dtype=dtype, label="numba (parallel)"))
        cases.append(dict(base, impl="scipy", mechanism=mech, dtype="float64", label="scipy solve_ivp",
                          batch=2 if quick else 4, steps=200 if quick else 1000, runs=1))
        if not quick:
            for impl, label in (("etc_jax", "etc_jax, 2 host devices"), ("numpy", "numpy")):
                cases.append(dict(base, impl=impl, mechanism=mech, dtype="float32", graph="shared",
                                  devices=2 if impl == "etc_jax" else 1, label=label))
    return cases


# The located rules as `benchmarks.numba_located` names them: (rule, params).
NUMBA_LOCATED_RULES = {"adaptive": ("adaptive", None), "exponential": ("exponential", EXPONENTIAL),
                       "chattering": ("constant_threshold", dict(rho=CHATTERING_RHO)),
                       "constant_threshold": ("constant_threshold", dict(rho=RHO))}


def _located_arrays(case):
    """The located table's workload as numpy arrays, one Laplacian per scenario:
    `workload`, or for graph "zeno" G2's example (seed 0) in every scenario, as
    `_etc_jax` builds them."""
    b, n = case["batch"], case["agents"]
    if case["graph"] == "zeno":
        import etc_jax as ej

        one = ej.paper_scenario("G2", seed=0)
        return dict(laplacian=np.broadcast_to(np.asarray(one.laplacian), (b, n, n)),
                    pinning=np.broadcast_to(np.asarray(one.pinning), (b, n)),
                    x=np.broadcast_to(np.asarray(one.x), (b, n)), v=np.broadcast_to(np.asarray(one.v), (b, n)),
                    leader_x=np.full(b, float(one.leader_x)), leader_v=np.full(b, float(one.leader_v)))
    arrays = workload(b, n, case["graph"])
    arrays["laplacian"] = np.broadcast_to(arrays["laplacian"], (b, n, n))
    arrays["pinning"] = np.broadcast_to(arrays["pinning"], (b, n))
    return arrays


def located_counts_check(case, arrays):
    """etc_jax's located run and `benchmarks.numba_located`'s on the same scenarios
    and steps, both in float64 (x64 is switched on here, for the rest of the process):
    how many scenarios have every agent's count equal, the
    largest difference of one agent's count, and the largest final-state difference
    over the scenarios whose counts are equal."""
    import jax

    jax.config.update("jax_enable_x64", True)
    import etc_jax as ej
    from benchmarks import numba_located

    rule, params = NUMBA_LOCATED_RULES[case["mechanism"]]
    T = case["steps"] * DT
    sc = ej.Scenario.from_arrays(**arrays)
    ours = jax.block_until_ready(ej.simulate(sc, _mechanism(case["mechanism"]), T=T, dt=DT, events="located"))
    peer = numba_located.simulate(**arrays, rule=rule, T=T, dt=DT, params=params, dtype="float64")
    a, b = np.asarray(ours.triggers), peer["triggers"]
    equal = np.all(a == b, axis=1)
    dx = np.maximum(np.abs(np.asarray(ours.final_state.x) - peer["x"]).max(axis=1),
                    np.abs(np.asarray(ours.final_state.v) - peer["v"]).max(axis=1))
    return dict(check_dtype="float64", counts_checked=int(len(a)), counts_equal=int(equal.sum()),
                counts_max_diff=int(np.abs(a - b).max()), check_triggers_etc_jax=int(a.sum()),
                check_triggers_numba=int(b.sum()),
                check_state_max_diff=float(dx[equal].max()) if equal.any() else None)


def _numba_located(case):
    """`benchmarks.numba_located` on the located table's workload: its counts
    checked against etc_jax's in float64 first (`located_counts_check`), then
    timed in the case's dtype as the other rows are (a first call, which
    compiles, then the median of `runs` calls)."""
    from benchmarks import numba_located

    if not numba_located.available():
        return dict(skipped="numba is not installed (pip install numba, or the bench extra)")
    import numba

    arrays = _located_arrays(case)
    out = located_counts_check(case, arrays) if case.get("check", True) else {}
    rule, params = NUMBA_LOCATED_RULES[case["mechanism"]]
    steps, holder = case["steps"], {}

    def call():
        holder["res"] = numba_located.simulate(**arrays, rule=rule, T=steps * DT, dt=DT, params=params,
                                               dtype=case["dtype"])

    first, median, best = _timed(call, case["runs"])
    res = holder["res"]
    triggers = int(res["triggers"].sum())
    out.update(compile_s=first - median, run_s=median, run_min_s=best, rate=case["batch"] * steps / median,
               triggers_total=triggers, events_per_s=triggers / median,
               zeno_suspected=int(res["zeno_suspected"].sum()), event_overflow=int(res["event_overflow"].sum()),
               diverged=int(res["diverged"].sum()), devices_used=numba.get_num_threads(),
               device=f"cpu (numba, {numba.get_num_threads()} threads)")
    return out


_IMPLS["numba_located"] = _numba_located


def located_cases(quick):
    """Grid beside located events on the target workload (N = 6, B = 4096, G1 and
    G2 alternating, float32, RK4, two host devices), the same steps for both (100, and
    the main table's 1000 for the target rules); the Zeno case (G2's example, seed 0,
    in every scenario: events accumulate near t = 0.018 s) over 0.02 s; the located
    numba peer (`benchmarks.numba_located`) beside each located setting, its counts
    checked against etc_jax's in float64 first; and scipy's solve_ivp with events
    on a few scenarios."""
    # 100 steps (0.1 s, the densest events of a run: the first ones): a located
    # step of the whole batch costs what its busiest scenario costs (up to the cap
    # of events), about 0.02-0.15 s per step of 4096 scenarios on two CPU cores.
    from etc_jax.simulator import MAX_EVENTS_PER_STEP

    steps = 20 if quick else 100
    base = dict(impl="etc_jax", batch=MAIN_BATCH, agents=MAIN_AGENTS, graph="per_scenario", dtype="float32",
                devices=2, steps=steps, runs=3, table="located")
    cases = []
    # Each located row also with one loop over instants for the whole run
    # (`located_one_loop=True`, the default before the work queue) and without the
    # queue's small stage (`located_small_queue=0`), side by side.
    one_loop = dict(located_one_loop=True)
    for mech in ("adaptive", "exponential", "chattering"):
        for events in ("grid", "located"):
            cases.append(dict(base, mechanism=mech, events=events, label=f"etc_jax, {events} events"))
        cases.append(dict(base, mechanism=mech, events="located", switches=dict(located_small_queue=0),
                          label="etc_jax, located events, no small queue"))
        cases.append(dict(base, mechanism=mech, events="located", switches=one_loop,
                          label="etc_jax, located events, one loop"))
    # The target rules also without `etc_jax.use_loop_kernels()` (grid and located),
    # since it speeds up the grid more than the located runs.
    for mech in ("adaptive", "exponential"):
        for events in ("grid", "located"):
            cases.append(dict(base, mechanism=mech, events=events, loop_kernels=False,
                              label=f"etc_jax, {events} events, no loop kernels"))
    # The target rules at the share the table ran at before shares had one size per
    # workload (2048 per device: B = 4096 on two devices), beside the default (512).
    for mech in ("adaptive", "exponential"):
        for events in ("grid", "located"):
            cases.append(dict(base, mechanism=mech, events=events, env=dict(ETC_JAX_CHUNK_PER_DEVICE="2048"),
                              label=f"etc_jax, {events} events, share 2048"))
    # The target rules over the main table's horizon too (1 s): the first 100 steps
    # hold the densest events, but later steps hold the scenarios whose events
    # accumulate (at the cap of every step), so neither window flatters the ratio.
    horizon = 200 if quick else 1000
    for mech in ("adaptive", "exponential"):
        for events in ("grid", "located"):
            cases.append(dict(base, mechanism=mech, events=events, steps=horizon,
                              label=f"etc_jax, {events} events, {horizon} steps"))
    for events in ("grid", "located"):
        # 20 steps reach the accumulation point near t = 0.018 s.
        cases.append(dict(base, mechanism="adaptive", events=events, graph="zeno", steps=20,
                          label=f"etc_jax, {events} events [Zeno case]"))
    cases.append(dict(base, mechanism="adaptive", events="located", graph="zeno", steps=20,
                      switches=one_loop, label="etc_jax, located events, one loop [Zeno case]"))
    # The adaptive ETM in float64 too, grid and located: scipy's precision.
    for events in ("grid", "located"):
        cases.append(dict(base, mechanism="adaptive", events=events, dtype="float64",
                          label=f"etc_jax, {events} events, float64"))
    # The located peer a user would write (`benchmarks.numba_located`, parallel over
    # scenarios on every core) beside each located setting above but the ones of
    # etc_jax's own switches: its counts are checked against etc_jax's in float64
    # on the same scenarios and steps first (`located_counts_check`), then it is
    # timed in the row's dtype.
    seen = set()
    for c in list(cases):
        key = (c["mechanism"], c["graph"], c["dtype"], c["steps"])
        if c["events"] == "located" and key not in seen:
            seen.add(key)
            # (`devices`: the XLA host devices of its etc_jax check; numba runs a thread per core.)
            cases.append(dict(c, impl="numba_located", events="located", switches={}, loop_kernels=True,
                              label="numba, located events (parallel)"
                              + (f", {c['steps']} steps" if c["steps"] == horizon else "")
                              + (" [Zeno case]" if c["graph"] == "zeno" else "")
                              + (", float64" if c["dtype"] == "float64" else "")))
    # scipy on the first SCIPY_SCENARIOS scenarios of the same workload over the same
    # steps (where events are densest), each stopped at the most broadcasts a located
    # run can make there (6 at t = 0 and the cap in every step): a scenario that
    # accumulates events in continuous time then costs scipy a bounded time, as it
    # costs the located run a bounded number of instants.
    for mech in ("adaptive", "constant_threshold"):
        cases.append(dict(impl="scipy", mechanism=mech, dtype="float64", batch=SCIPY_SCENARIOS, agents=MAIN_AGENTS,
                          graph="per_scenario", steps=steps, runs=1, table="located", events="located",
                          max_events=MAIN_AGENTS + MAX_EVENTS_PER_STEP * steps,
                          label="scipy solve_ivp (RK45, events)"))
    return cases


LOCATED_COLUMNS = ["table", "label", "impl", "mechanism", "events", "loop_kernels", "dtype", "batch", "agents", "graph",
                   "devices", "devices_used", "share", "steps", "runs", "compile_s", "run_s", "run_min_s", "rate",
                   "ratio_located_vs_grid", "ratio_vs_scipy", "triggers_total", "events_per_s", "zeno_suspected",
                   "event_overflow", "diverged", "peak_rss_mb", "load_start", "load_end", "device", "cpu",
                   "cores", "versions", "commit", "date", "retried", "error", "skipped",
                   "ratio_vs_numba", "check_dtype", "counts_checked", "counts_equal", "counts_max_diff",
                   "check_triggers_etc_jax", "check_triggers_numba", "check_state_max_diff"]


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


# What every row records of the machine and the code (`machine()`).
MACHINE_KEYS = ("cpu", "cores", "versions", "commit", "date")


def spawn_rows(cases, info, timeout=600):
    """Each case in a fresh worker (`spawn`), one dot per case, and the machine's
    keys added to every row."""
    rows = []
    for case in cases:
        rows.append(dict(spawn(case, timeout=timeout), **{k: info[k] for k in MACHINE_KEYS}))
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


# Larger dense networks (`--only dense`): one Laplacian per scenario (rings with
# chords), N > 6, where the Laplacian product and the RK4 stage chain decide the
# step's cost. Cumulative, as the ablation: the last row is the default.
DENSE_AGENTS = (12, 25, 50)
DENSE = [
    ("one reduction, straight-line RK4", dict(product_loop=False, stage_loop_max_agents=6)),
    ("+ blocked product loop", dict(stage_loop_max_agents=6)),
    ("+ RK4 stage loop up to 64 agents (default)", {}),
]


def dense_cases(quick):
    base = dict(impl="etc_jax", batch=1024, graph="per_scenario", dtype="float32", devices=2,
                steps=100 if quick else 300, runs=2 if quick else 3, table="dense")
    return [dict(base, agents=n, mechanism=m, switches=sw, label=label)
            for n in DENSE_AGENTS for m in MECHANISMS for label, sw in DENSE]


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


# Cumulative: each row adds one optimisation to the one before (float32, two host
# devices as by default; all without `etc_jax.use_loop_kernels()`, which the main
# table's row, the default, adds last).
ABLATION = [
    ("jax.vmap (the core's program)", dict(batch_last=False, stage_loop=False, trigger_ahead=False)),
    ("+ batch axis last", dict(vector_math=False, stage_loop=False, trigger_ahead=False)),
    ("+ vectorised sin", dict(stage_loop=False, trigger_ahead=False)),
    ("+ trigger one step ahead", dict(stage_loop=False)),
    ("+ RK4 stages as a loop", {}),
]


def ablation_cases(quick):
    base = dict(impl="etc_jax", batch=MAIN_BATCH, agents=MAIN_AGENTS, graph="per_scenario",
                steps=200 if quick else 1000, runs=3 if quick else 5, dtype="float32", devices=2)
    label, switches = ABLATION[0]
    first = [dict(base, mechanism=m, switches=switches, devices=1, label=label + ", 1 host device",
                  table="ablation", loop_kernels=False) for m in MECHANISMS]
    return first + [dict(base, mechanism=m, switches=sw, label=label, table="ablation", loop_kernels=False)
                    for label, sw in ABLATION for m in MECHANISMS]


def scaling_cases(quick):
    cases = []
    batches = [1, 4096, 65536] if quick else [1, 4, 16, 64, 256, 1024, 4096, 16384, 65536]
    base = dict(impl="etc_jax", agents=6, graph="per_scenario", dtype="float32", runs=3)
    for b in batches:
        steps = int(max(100, min(2000, 2**22 // b)))
        for mech, devices in (("adaptive", 1), ("adaptive", 2), ("constant_threshold", 2)):
            if quick and mech == "constant_threshold":
                continue
            cases.append(dict(base, mechanism=mech, batch=b, steps=steps, devices=devices, sweep="batch",
                              label=f"etc_jax, {devices} host device{'s' if devices > 1 else ''}"))
    # Small calls at the smallest share beside the default one: a call computes a
    # whole share (one program shape per workload), so a call of one scenario pays
    # for the share's lanes (`etc_jax.sharding.share_size`).
    for b in [b for b in batches if b <= 256]:
        steps = int(max(100, min(2000, 2**22 // b)))
        cases.append(dict(base, mechanism="adaptive", batch=b, steps=steps, devices=2, sweep="batch",
                          env=dict(ETC_JAX_CHUNK_PER_DEVICE=str(SMALLEST_SHARE)),
                          label=f"etc_jax, 2 host devices, share {SMALLEST_SHARE}"))
    if not quick:
        # The share against its size (ETC_JAX_CHUNK_PER_DEVICE, at most the cache
        # budget's, which allows 2048 at N = 6 in float32): the default is 512.
        for per_device in (128, 256, 512, 1024, 2048):
            for mech in MECHANISMS:
                cases.append(dict(base, mechanism=mech, batch=16384, steps=500, devices=2, sweep="chunk",
                                  env=dict(ETC_JAX_CHUNK_PER_DEVICE=str(per_device)),
                                  label=f"share {per_device} per device"))
    agents = [6, 256] if quick else [6, 8, 16, 32, 64, 128, 256]
    batch = 256 if quick else 1024
    for n in agents:
        for graph in ("shared", "per_scenario"):
            steps = int(max(10, min(400, 2400 // n)))
            cases.append(dict(base, mechanism="adaptive", batch=batch, agents=n, graph=graph, steps=steps,
                              devices=2, sweep="agents", label=f"etc_jax, {graph.replace('_', '-')} graph"))
    return cases


SPARSE_AGENTS = (64, 256, 1024, 4096, 16384)
# A loop-kernel threshold that makes every loop that can be one kernel one kernel
# (what `use_loop_kernels` set before it chose by the program's size).
EVERY_LOOP_BYTES = 1_000_000_000
SPARSE_BATCHES = (8, 256)
# The largest N with a dense row beside the sparse one (one N x N Laplacian shared
# by the batch: its product costs N^2 B per step).
DENSE_MAX_AGENTS = 1024
CROSSOVER_AGENTS = (16, 32, 64, 128)
# Mean degrees of the cost-against-edges rows (N = 4096, B = 256).
SPARSE_DEGREES = (3, 6, 12, 24)


def _sparse_steps(batch, agents):
    # About 2e7 agent-steps per call (a second at the target rate), 10 steps at least.
    return int(max(10, min(1000, 2 * 10**7 // (batch * agents))))


def sparse_cases(quick):
    """Rows of sparse.csv: agent-steps/s and peak memory against N (edge list, and
    the dense Laplacian beside it where it fits), against the mean degree at N = 4096,
    and the dense/sparse crossover at small N with one graph per scenario (as in a
    sweep)."""
    base = dict(impl="etc_jax_sparse", mechanism="adaptive", dtype="float32", devices=2,
                runs=2 if quick else 3)
    cases = []
    agents = (256, 4096, 16384) if quick else SPARSE_AGENTS
    for family in SPARSE_FAMILIES:
        for b in SPARSE_BATCHES:
            for n in agents:
                for layout in ("sparse", "dense"):
                    if layout == "dense" and n > DENSE_MAX_AGENTS:
                        continue
                    cases.append(dict(base, family=family, batch=b, agents=n, graph="shared", layout=layout,
                                      steps=_sparse_steps(b, n), sweep="agents",
                                      label=f"{layout}, {family}, B = {b}"))
    for degree in SPARSE_DEGREES:
        cases.append(dict(base, family="erdos_renyi", batch=256, agents=4096, graph="shared", layout="sparse",
                          mean_degree=degree, steps=_sparse_steps(256, 4096), sweep="degree",
                          label=f"sparse, erdos_renyi, mean degree {degree}"))
    # Loop kernels side by side on the ring (beside the rows above, at the default
    # threshold, where large networks keep their kernels): every loop one kernel
    # (the threshold 1e9, what `use_loop_kernels` set before) and none. The
    # adaptive ETM: the constant threshold's gain grows as lambda_min falls, and
    # these rings diverge within a few steps (256 agents after 7 steps, 4096 after
    # one; B = 8), so its rate would count steps never taken.
    for b in SPARSE_BATCHES:
        for n in agents:
            for loops, name in ((EVERY_LOOP_BYTES, "every loop one kernel"), (False, "no loop kernels")):
                cases.append(dict(base, family="ring_chords", batch=b, agents=n, graph="shared", layout="sparse",
                                  steps=_sparse_steps(b, n), sweep="loop_kernels", loop_kernels=loops,
                                  label=f"sparse, ring_chords, B = {b}, {name}"))
    for family in SPARSE_FAMILIES:
        for n in CROSSOVER_AGENTS:
            for layout in ("sparse", "dense"):
                cases.append(dict(base, family=family, batch=256, agents=n, graph="per_scenario",
                                  layout=layout, steps=200 if quick else 400, sweep="crossover",
                                  label=f"{layout}, {family}, one graph per scenario"))
    return cases


SPARSE_COLUMNS = ["sweep", "label", "layout", "family", "graph", "mechanism", "dtype", "batch", "agents",
                  "mean_degree", "edges", "max_degree", "loop_kernels", "devices", "devices_used", "share", "steps",
                  "runs", "build_s", "compile_s",
                  "run_s", "run_min_s", "rate", "agent_rate", "peak_rss_mb", "triggers_total", "diverged",
                  "load_start", "load_end", "device", "cpu", "cores", "versions", "commit", "date",
                  "retried", "error"]


def run_sparse(out, quick, info):
    """The sparse section: spawn its cases, write sparse.csv and sparse.png, print them."""
    rows = []
    for case in sparse_cases(quick):
        row = spawn(case, timeout=600)
        rows.append(dict(row, **{k: info[k] for k in MACHINE_KEYS}))
        r = rows[-1]
        print(f"  {r['label']:44s} N = {r['agents']:6d}: " + (
            f"{r['agent_rate']:.3g} agent-steps/s, {r['rate']:.3g} scenario-steps/s, "
            f"{r['peak_rss_mb']:.0f} MB, load {r['load_start']:.1f}-{r['load_end']:.1f}"
            if r.get("agent_rate") else f"error: {r.get('error')}"), flush=True)
    write_csv(out / "sparse.csv", rows, SPARSE_COLUMNS)
    sparse_plot(out, rows)
    return rows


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


# -- RK4 beside the error-controlled method (`--only integration`) ---------------------------
# The perf workload (N = 6, G1 and G2, float32) and the stiff case of
# docs/integration.md (50-agent Erdos-Renyi graphs, p = 0.3, seed 77, float64, where
# RK4 at dt = 1e-3 diverges within 5 ms), grid and located, each method with its
# defaults; rows of one case share their steps, so rates compare within a case.
INTEGRATION_METHODS = ("rk4", "dopri5")
INTEGRATION_COLUMNS = ["table", "label", "impl", "case", "mechanism", "method", "events", "dtype", "batch", "agents",
                       "devices", "steps", "runs", "compile_s", "run_s", "run_min_s", "rate", "ratio_vs_rk4",
                       "triggers_total", "diverged", "diverged_step", "zeno_suspected", "unresolved_steps",
                       "peak_rss_mb", "load_start", "load_end", "device", "cpu", "cores", "versions", "commit", "date",
                       "retried", "error", "skipped"]


def stiff_scenarios(batch):
    """The stiff case: replicates 0..batch-1 of 50-agent Erdos-Renyi graphs (p = 0.3,
    weights and leader weights in [1, 5], 10 % informed), seed 77, float64, drawn
    as a sweep draws them."""
    from etc_jax.sweep.config import parse_config
    from etc_jax.sweep.plan import sample_scenarios

    config = parse_config(dict(name="stiff", seed=77, replicates=batch, T=0.5, dt=DT, dtype="float64",
                               topology=dict(family="erdos_renyi", agents=50, p=0.3, weights=[1.0, 5.0],
                                             informed=0.1, leader_weight=[1.0, 5.0]),
                               mechanism=[dict(kind="adaptive")]))
    return sample_scenarios(config, config.topologies[0], 50, np.arange(batch))[0]


def _etc_jax_integration(case):
    import jax

    import etc_jax as ej

    if case["case"] == "stiff":
        sc = stiff_scenarios(case["batch"])
    else:
        arrays = workload(case["batch"], case["agents"], "per_scenario")
        sc = ej.Scenario.from_arrays(**arrays)
    mech = _mechanism(case["mechanism"])
    steps, holder = case["steps"], {}

    def call():
        holder["res"] = jax.block_until_ready(ej.simulate(sc, mech, T=steps * DT, dt=DT, method=case["method"],
                                                          events=case["events"]))

    first, median, best = _timed(call, case["runs"])
    res = holder["res"]
    dev = jax.devices()[0]
    return dict(compile_s=first - median, run_s=median, run_min_s=best, rate=case["batch"] * steps / median,
                triggers_total=int(np.asarray(res.triggers).sum()), diverged=int(np.asarray(res.diverged).sum()),
                diverged_step=int((np.asarray(res.diverged_cause) == "step").sum()),
                zeno_suspected=int(np.asarray(res.zeno_suspected).sum()),
                unresolved_steps=int(np.asarray(res.unresolved_steps).sum()),
                device=f"{dev.platform} x{len(jax.devices())} ({platform.processor() or 'cpu'})")


_IMPLS["etc_jax_integration"] = _etc_jax_integration


def integration_cases(quick):
    """Each method on the perf workload (the paper's two rules, grid and located,
    float32, B = 4096 (1024 located), 2 host devices) and on the stiff case (the
    adaptive ETM, 16 replicates, grid and located; RK4's runs diverge in the first
    steps and stop there: its rate there is not comparable)."""
    cases = []
    for method in INTEGRATION_METHODS:
        for mech in MECHANISMS:
            for events in ("grid", "located"):
                cases.append(dict(impl="etc_jax_integration", table="integration", case="perf", mechanism=mech,
                                  method=method, events=events, dtype="float32", devices=2, agents=MAIN_AGENTS,
                                  batch=MAIN_BATCH if events == "grid" else 1024,
                                  steps=(100 if quick else 1000) if events == "grid" else (20 if quick else 100),
                                  runs=3, label=f"etc_jax, {method}, {events} events"))
        for events in ("grid", "located"):
            cases.append(dict(impl="etc_jax_integration", table="integration", case="stiff", mechanism="adaptive",
                              method=method, events=events, dtype="float64", devices=2, agents=50, batch=16,
                              steps=50 if quick else 500, runs=1,
                              label=f"etc_jax, {method}, {events} events [stiff case]"))
    return cases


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


# The parts of `--only`: the first three write perf.csv (main, ablation) and scaling.csv;
# the others each their own CSV.
TABLE_PARTS = ("main", "ablation", "scaling")
PARTS = TABLE_PARTS + ("sparse", "located", "dense", "integration")


def main(argv=None, prog="python -m benchmarks.perf"):
    parser = argparse.ArgumentParser(prog=prog, description=__doc__.split("\n\n")[0])
    parser.add_argument("--quick", action="store_true", help="fewer steps, runs and scaling points")
    parser.add_argument("--out", type=Path, default=None, help="output folder (default results/perf)")
    parser.add_argument("--only", default=None,
                        help="comma-separated parts: main, ablation, scaling, sparse, located, dense, integration "
                             "(default: main, ablation, scaling; --quick: main, scaling)")
    parser.add_argument("--replot", action="store_true", help="redraw the plots from the CSV files")
    parser.add_argument("--worker", help=argparse.SUPPRESS)
    args = parser.parse_args(argv)
    from etc_jax import sharding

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
    info = machine()
    print(f"{info['cpu']}, {info['cores']} cores; load average {os.getloadavg()[0]:.2f}; {info['versions']}")
    separate = {"sparse": run_sparse, "located": run_located, "dense": run_dense,  # each its own CSV
                "integration": run_integration}
    if not parts & set(TABLE_PARTS):
        for part in PARTS:
            if part in parts and part in separate:
                separate[part](out, args.quick, info)
        return

    t_start = time.time()
    meta = [spawn(dict(impl="flops", label="flops per scenario-step", runs=1)),
            spawn(dict(impl="matmul", label="float32 matrix product 4096^2", runs=3)),
            spawn(dict(impl="idle", label="idle JAX process"))]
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
            main_rows.append(dict(spawn(case), table="main"))
            print(".", end="", flush=True)
    if "ablation" in parts:
        for case in ablation_cases(args.quick):
            main_rows.append(spawn(case))
            print(".", end="", flush=True)
    scaling_rows = []
    if "scaling" in parts:
        for case in scaling_cases(args.quick):
            scaling_rows.append(spawn(case))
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


if __name__ == "__main__":
    main()
