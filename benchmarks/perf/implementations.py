"""One measurement per implementation, run inside a worker process: etc_jax (grid,
located, sparse, integration), the numpy and numba baselines, scipy's solve_ivp,
the machine's matrix-product rate and an idle JAX process.

`IMPLEMENTATIONS` maps a case's "impl" to its function; each takes the case (a
dict) and returns the row's measured columns."""

from __future__ import annotations

import platform
import time

import numpy as np

from .flops import count_flops
from .workloads import (CHATTERING_RHO, DT, EXPONENTIAL, RHO, SPARSE_MEAN_DEGREE, sparse_workload, stiff_scenarios,
                        workload)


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

    first, median, best = timed(call, case["runs"])
    res = holder["res"]
    b, n = case["batch"], case["agents"]
    return dict(compile_s=first - median, run_s=median, run_min_s=best, build_s=build_s,
                rate=b * steps / median, agent_rate=b * n * steps / median,
                edges=n_edges,
                max_degree=sc.laplacian.max_degree if sc.is_edge_list else None,
                triggers_total=int(np.asarray(res.triggers).sum()),
                diverged=int(np.asarray(res.diverged).sum()),
                **plan_columns(ej.execution_plan(sc, mech, T=steps * DT, dt=DT,
                                                            max_batch=case.get("max_batch"))),
                device=f"{jax.devices()[0].platform} x{len(jax.devices())}")


def timed(fn, runs):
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
    mech = mechanism(case["mechanism"])
    steps = case["steps"]
    events = case.get("events", "grid")
    holder = {}

    def call():
        res = ej.simulate(sc, mech, T=steps * DT, dt=DT, max_batch=case.get("max_batch"), options=options,
                          **({} if events == "grid" else dict(events=events)))
        holder["res"] = jax.block_until_ready(res)

    first, median, best = timed(call, case["runs"])
    res = holder["res"]
    dev = jax.devices()[0]
    triggers = int(np.asarray(res.triggers).sum())
    return dict(compile_s=first - median, run_s=median, run_min_s=best,
                rate=b * steps / median, triggers_total=triggers,
                diverged=int(np.asarray(res.diverged).sum()),
                events_per_s=triggers / median,
                zeno_suspected=int(np.asarray(res.zeno_suspected).sum()),
                event_overflow=int(np.asarray(res.event_overflow).sum()),
                **plan_columns(ej.execution_plan(sc, mech, T=steps * DT, dt=DT,
                                                            max_batch=case.get("max_batch"))),
                device=f"{dev.platform} x{len(jax.devices())} ({platform.processor() or 'cpu'})")


def plan_columns(plan):
    """A row's columns of how the batch ran (`etc_jax.execution_plan`):
    devices per call, scenarios per device and call (the workload's share), calls."""
    return dict(devices_used=plan.devices, share=plan.share, calls=plan.calls)


def mechanism(name):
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

    first, median, best = timed(call, case["runs"])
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

    first, median, best = timed(call, case["runs"])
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


def _matmul(case):
    """The machine's float32 matrix-product rate: jnp.dot of two 4096 x 4096 matrices."""
    import jax
    import jax.numpy as jnp

    a = jnp.asarray(np.random.default_rng(0).standard_normal((4096, 4096)), jnp.float32)
    f = jax.jit(lambda a: a @ a)
    first, median, best = timed(lambda: f(a).block_until_ready(), case["runs"])
    return dict(run_s=median, run_min_s=best, rate=2 * 4096**3 / best, device="cpu (XLA dot)")


def _idle(case):
    import jax

    import etc_jax as ej

    ej.simulate(ej.paper_scenario("G1", 0), ej.AdaptiveETM(), T=DT, dt=DT)
    return dict(device=f"{jax.devices()[0].platform} (import and one tiny simulate)")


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
    ours = jax.block_until_ready(ej.simulate(sc, mechanism(case["mechanism"]), T=T, dt=DT, events="located"))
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

    first, median, best = timed(call, case["runs"])
    res = holder["res"]
    triggers = int(res["triggers"].sum())
    out.update(compile_s=first - median, run_s=median, run_min_s=best, rate=case["batch"] * steps / median,
               triggers_total=triggers, events_per_s=triggers / median,
               zeno_suspected=int(res["zeno_suspected"].sum()), event_overflow=int(res["event_overflow"].sum()),
               diverged=int(res["diverged"].sum()), devices_used=numba.get_num_threads(),
               device=f"cpu (numba, {numba.get_num_threads()} threads)")
    return out


def _etc_jax_integration(case):
    import jax

    import etc_jax as ej

    if case["case"] == "stiff":
        sc = stiff_scenarios(case["batch"])
    else:
        arrays = workload(case["batch"], case["agents"], "per_scenario")
        sc = ej.Scenario.from_arrays(**arrays)
    mech = mechanism(case["mechanism"])
    steps, holder = case["steps"], {}

    def call():
        holder["res"] = jax.block_until_ready(ej.simulate(sc, mech, T=steps * DT, dt=DT, method=case["method"],
                                                          events=case["events"]))

    first, median, best = timed(call, case["runs"])
    res = holder["res"]
    dev = jax.devices()[0]
    return dict(compile_s=first - median, run_s=median, run_min_s=best, rate=case["batch"] * steps / median,
                triggers_total=int(np.asarray(res.triggers).sum()), diverged=int(np.asarray(res.diverged).sum()),
                diverged_step=int((np.asarray(res.diverged_cause) == "step").sum()),
                zeno_suspected=int(np.asarray(res.zeno_suspected).sum()),
                unresolved_steps=int(np.asarray(res.unresolved_steps).sum()),
                device=f"{dev.platform} x{len(jax.devices())} ({platform.processor() or 'cpu'})")


IMPLEMENTATIONS = dict(etc_jax=_etc_jax, numpy=_numpy, numba=_numba, scipy=_scipy, flops=count_flops,
                       matmul=_matmul, idle=_idle, etc_jax_sparse=_etc_jax_sparse, numba_located=_numba_located,
                       etc_jax_integration=_etc_jax_integration)
