"""The cases of each table (dicts: impl, label, mechanism, batch, agents, steps,
runs, ...), quick (--quick) or full."""

from __future__ import annotations

from .workloads import MAIN_AGENTS, MAIN_BATCH, MECHANISMS, SCIPY_SCENARIOS, SMALLEST_SHARE, SPARSE_FAMILIES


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
    from etc_jax.simulation.simulator import MAX_EVENTS_PER_STEP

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
    # for the share's lanes (`etc_jax.execution.sharding.share_size`).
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


# -- RK4 beside the error-controlled method (`--only integration`) ---------------------------
# The perf workload (N = 6, G1 and G2, float32) and the stiff case of
# docs/integration.md (50-agent Erdos-Renyi graphs, p = 0.3, seed 77, float64, where
# RK4 at dt = 1e-3 diverges within 5 ms), grid and located, each method with its
# defaults; rows of one case share their steps, so rates compare within a case.
INTEGRATION_METHODS = ("rk4", "dopri5")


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
