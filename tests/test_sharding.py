"""Devices and chunks change how a batch runs, never a number in its results."""

import os
import subprocess
import sys
from pathlib import Path

import jax
import numpy as np
import pytest

import etc_jax as ej
from etc_jax.execution import sharding
from etc_jax.simulation import simulator
from etc_jax.problem.topologies import random_topologies

ROOT = Path(__file__).resolve().parents[1]
T, DT = 0.3, 2e-3


def batch(n, seed=0):
    rng = np.random.default_rng(seed)
    graphs = [ej.paper_graph("G1" if i % 3 else "G2") for i in range(n)]
    return ej.Scenario.from_arrays(
        laplacian=np.stack([g[0] for g in graphs]), pinning=np.stack([g[1] for g in graphs]),
        x=rng.uniform(-1, 1, (n, 6)), v=rng.uniform(-1, 1, (n, 6)),
        leader_x=rng.uniform(-1, 1, n), leader_v=rng.uniform(-1, 1, n))


def assert_identical(a, b):
    for x, y in zip(jax.tree_util.tree_leaves(a), jax.tree_util.tree_leaves(b)):
        np.testing.assert_array_equal(np.asarray(x), np.asarray(y))


def test_chunks_give_identical_results():
    mech = ej.ConstantThresholdETM(rho=0.1)
    sc = batch(41)
    whole = ej.simulate(sc, mech, T=T, dt=DT, record_every=40)
    chunked = ej.simulate(sc, mech, T=T, dt=DT, record_every=40, max_batch=16, devices=1)  # 16 + 16 + 9
    plan = simulator.execution_plan(sc, mech, T=T, dt=DT, record_every=40, max_batch=16, devices=1)
    assert plan == sharding.BatchPlan(batch=41, share=16, devices=1, calls=3)
    assert simulator.execution_plan(sc, mech, T=T, dt=DT, record_every=40).devices == 2
    assert whole.triggers.shape == (41, 6) and chunked.trajectory.x.shape == whole.trajectory.x.shape
    assert_identical(whole, chunked)
    alone = ej.simulate(sc.take(37), mech, T=T, dt=DT, record_every=40)
    assert_identical(alone, jax.tree_util.tree_map(lambda a: a[37], whole))


@pytest.mark.parametrize("shared_graph", [True, False], ids=["one_graph", "a_graph_each"])
def test_shares_of_another_size_give_identical_grid_results_beyond_16_agents(shared_graph, monkeypatch):
    """Sums over more than 16 agents (e(t), the control energy, a Laplacian product)
    run in index order, so a grid run's numbers do not follow the share's size
    either (here 16 against 32; measured, not promised: docs/execution.md). With
    XLA's reduction and matrix-product kernels they did, at 25 agents: their
    blocking follows the batch."""
    n, b = 25, 256
    rng = np.random.default_rng(7)
    keys = jax.random.split(jax.random.key(7), 1 if shared_graph else b)
    tops = random_topologies(keys, "erdos_renyi", n, p=0.3, weights=(1.0, 5.0), informed=3,
                             leader_weight=(1.0, 5.0))
    lap, pin = np.asarray(tops.laplacian), np.asarray(tops.pinning)
    if shared_graph:
        lap, pin = lap[0], pin[0]
    sc = ej.Scenario.from_arrays(laplacian=lap, pinning=pin, x=rng.uniform(-1, 1, (b, n)),
                                 v=rng.uniform(-1, 1, (b, n)), leader_x=rng.uniform(-1, 1, b),
                                 leader_v=rng.uniform(-1, 1, b))
    mech = ej.ConstantThresholdETM(rho=0.1)
    monkeypatch.setenv("ETC_JAX_CHUNK_PER_DEVICE", "32")
    wide = ej.simulate(sc, mech, T=0.1, dt=1e-3, devices=1)
    assert simulator.execution_plan(sc, mech, T=0.1, dt=1e-3, devices=1).share == 32
    monkeypatch.setenv("ETC_JAX_CHUNK_PER_DEVICE", "16")
    narrow = ej.simulate(sc, mech, T=0.1, dt=1e-3, devices=1)
    assert simulator.execution_plan(sc, mech, T=0.1, dt=1e-3, devices=1) == sharding.BatchPlan(b, 16, 1, b // 16)
    assert_identical(wide, narrow)


def random_batch(n_agents, size, seed):
    """`size` scenarios of `n_agents` agents, a random Erdos-Renyi graph each (as in
    the Monte Carlo: weights and leader links in [1, 5], a tenth of the agents
    informed) and uniform initial states."""
    rng = np.random.default_rng(seed)
    tops = random_topologies(jax.random.split(jax.random.key(seed), size), "erdos_renyi", n_agents, p=0.3,
                             weights=(1.0, 5.0), informed=max(1, n_agents // 10), leader_weight=(1.0, 5.0))
    return ej.Scenario.from_arrays(laplacian=np.asarray(tops.laplacian), pinning=np.asarray(tops.pinning),
                                   x=rng.uniform(-1, 1, (size, n_agents)), v=rng.uniform(-1, 1, (size, n_agents)),
                                   leader_x=rng.uniform(-1, 1, size), leader_v=rng.uniform(-1, 1, size))


# (events, dtype, agents, mechanism, share, horizon, devices): 2.3 shares of each
# case's size run whole, in calls of one share and of two, and (devices=2) on two
# devices against one. The first: the 50-agent graphs, float32, the
# exponential rule on the grid. Located runs at a share of 64 go through the work
# queue (whole-batch iterations, then queues of 32 and 4 places), which before
# shares had one size was taken at 64 and more per device but not at 32 (the whole
# share masked), and the two rounded differently. That case stays on one device,
# since its program takes ~20 s to compile (two devices against one with the
# queue's share the same was checked by hand, N = 6, 1024 scenarios); its cut is
# the batch's first two shares alone. The other located case, at a share of 32,
# runs the whole share masked.
CUTS = [
    ("grid", "float32", 50, lambda: ej.ExponentialETM(c0=0.01, c1=0.1, rate=0.5), 64, 0.2, 2),
    ("grid", "float64", 6, lambda: ej.AdaptiveETM(), 32, 0.3, 2),
    ("grid", "float64", 6, lambda: ej.DynamicETM(), 32, 0.3, 2),
    ("located", "float32", 6, lambda: ej.ExponentialETM(c0=0.01, c1=0.1, rate=0.5), 64, 0.3, 1),
    ("located", "float64", 6, lambda: ej.ConstantThresholdETM(rho=0.1), 32, 0.2, 2),
]


@pytest.mark.parametrize("events,dtype,agents,make,share,horizon,devices", CUTS,
                         ids=[f"{c[0]}-{c[1]}-{c[2]}-{c[3]().kind}" for c in CUTS])
def test_no_number_depends_on_how_the_batch_is_cut(events, dtype, agents, make, share, horizon, devices,
                                                   monkeypatch):
    """Every field of every scenario the same bit for bit however the batch is cut:
    whole, in calls of `max_batch` scenarios, on two devices and on one. Each device
    runs the same program on the same share (docs/execution.md). Before, each cut
    compiled a program for its own share size, and results moved with it: located
    runs in shares of 32 against 64 and more (here 0.3 s of the exponential rule:
    11 of 149 scenarios' states and errors), and on some CPUs the issue's grid case
    (one scenario in 512 at T = 1 s, between max_batch 128 and 512)."""
    monkeypatch.setenv("ETC_JAX_CHUNK_PER_DEVICE", str(share))
    size = 2 * share + share // 3
    with jax.enable_x64(dtype == "float64"):
        sc, mech = random_batch(agents, size, seed=agents), make()
        run = lambda sc=sc, **kw: ej.simulate(sc, mech, T=horizon, dt=1e-3, events=events, **kw)  # noqa: E731
        whole = run(devices=devices)
        assert np.asarray(whole.final_state.x).dtype == dtype and np.asarray(whole.triggers).sum() > size * agents
        for cut in [dict(max_batch=share // 2, devices=1), dict(max_batch=2 * share + 3, devices=devices)]:
            assert_identical(whole, run(**cut))
        if devices == 2:
            assert_identical(whole, run(devices=1))
        first = run(sc.take(np.arange(2 * share)), devices=devices)
        assert_identical(jax.tree_util.tree_map(lambda a: a[:2 * share], whole), first)
        if events == "grid":
            # A scenario's lane of its share changes nothing either: scenario 0 at
            # position 37 of a permuted batch, and scenario 5 alone.
            order = np.roll(np.arange(size), 37)
            permuted = run(sc.take(order))
            assert_identical(whole, jax.tree_util.tree_map(lambda a: a[np.argsort(order)], permuted))
            assert_identical(jax.tree_util.tree_map(lambda a: a[5], whole), run(sc.take(5)))


def test_the_share_depends_on_the_workload_and_the_budgets_alone():
    env = {}  # the defaults: 512 at most, 8 MiB of working set, 2 GiB per call
    share = lambda *a, **kw: sharding.share_size(*a, environ=env, **kw)  # noqa: E731
    assert share(100) == sharding.DEFAULT_CHUNK_PER_DEVICE == 512
    assert share(100, sharding.DEFAULT_CACHE_PER_DEVICE // 300) == 256  # a power of two: 300 -> 256
    assert share(100, sharding.DEFAULT_CACHE_PER_DEVICE) == sharding.LANES == 16  # never below LANES
    assert share(sharding.DEFAULT_MEMORY_BUDGET // 100) == 64  # one share must fit the memory budget
    env = {"ETC_JAX_CHUNK_PER_DEVICE": "100", "ETC_JAX_CACHE_PER_DEVICE": str(2**20)}
    assert share(100) == 64 and share(100, 2**20 // 40) == 32


def test_a_batch_runs_in_whole_shares_one_per_device_and_call():
    plan = lambda *a, **kw: sharding.plan_batch(*a, environ={}, **kw)  # noqa: E731
    assert plan(10, 16, 2) == sharding.BatchPlan(batch=10, share=16, devices=1, calls=1)  # one share
    assert plan(40, 16, 2) == sharding.BatchPlan(40, 16, 2, 2)  # 3 shares: the last call half dead
    assert plan(40, 16, 2).padded == 64 and plan(40, 16, 2).chunk == 32
    assert plan(100, 16, 2, max_batch=40) == sharding.BatchPlan(100, 16, 2, 4)  # max_batch in whole shares
    assert plan(100, 16, 2, max_batch=5) == sharding.BatchPlan(100, 16, 1, 7)  # at least one share
    assert plan(5000, 512, 8) == sharding.BatchPlan(5000, 512, 8, 2)
    # Calls hold as many shares as fit the memory budget (at least one).
    assert plan(5000, 512, 8, bytes_per_scenario=sharding.DEFAULT_MEMORY_BUDGET // 1536) == (5000, 512, 3, 4)
    with pytest.raises(ValueError, match="max_batch must be a positive int, got 0"):
        plan(10, 16, 1, max_batch=0)


def test_the_budgets_are_read_from_the_environment_when_asked_for(monkeypatch):
    """No module state: each call reads the environment (and says which variable is
    wrong), and a plan is returned, never stored in the module."""
    monkeypatch.setenv("ETC_JAX_CHUNK_PER_DEVICE", "64")
    monkeypatch.setenv("ETC_JAX_MEMORY_BUDGET", str(3 * 2**20))
    monkeypatch.setenv("ETC_JAX_CACHE_PER_DEVICE", str(2**20))
    budgets = sharding.chunk_per_device(), sharding.memory_budget(), sharding.cache_per_device()
    assert budgets == (64, 3 * 2**20, 2**20)
    assert sharding.share_size(100) == 64
    sc = batch(100)
    assert simulator.execution_plan(sc, ej.AdaptiveETM(), devices=1) == sharding.BatchPlan(100, 64, 1, 2)
    monkeypatch.setenv("ETC_JAX_CHUNK_PER_DEVICE", "32")
    assert simulator.execution_plan(sc, ej.AdaptiveETM(), devices=1) == sharding.BatchPlan(100, 32, 1, 4)
    assert sharding.execution_settings()["chunk_per_device"] == 32
    monkeypatch.setenv("ETC_JAX_CHUNK_PER_DEVICE", "lots")
    with pytest.raises(ValueError, match="ETC_JAX_CHUNK_PER_DEVICE must be a positive number, got 'lots'"):
        ej.simulate(sc, ej.AdaptiveETM(), T=T, dt=DT)
    # Nothing in the module is a mutable container (a plan or a cache that others read).
    mutable = [name for name, value in vars(sharding).items()
               if not name.startswith("__") and isinstance(value, (dict, list, set))]
    assert mutable == [], mutable


def test_default_host_devices_respects_the_users_choice():
    count = sharding.default_host_devices
    assert count({"ETC_JAX_HOST_DEVICES": "3"}) == 3
    assert count({"ETC_JAX_HOST_DEVICES": "off"}) is None
    assert count({"ETC_JAX_HOST_DEVICES": "1"}) is None
    assert count({"ETC_JAX_HOST_DEVICES": "4", "XLA_FLAGS": "--xla_force_host_platform_device_count=2"}) is None
    assert count({"ETC_JAX_HOST_DEVICES": "4", "JAX_NUM_CPU_DEVICES": "2"}) is None
    assert count({"ETC_JAX_HOST_DEVICES": "4", "JAX_PLATFORMS": "cuda"}) is None
    assert count({"ETC_JAX_HOST_DEVICES": "4", "XLA_FLAGS": "--xla_cpu_enable_fast_math=false"}) == 4
    cores = len(os.sched_getaffinity(0))
    assert count({}) == (min(cores, sharding.MAX_HOST_DEVICES) if cores > 1 else None)
    with pytest.raises(ValueError, match="ETC_JAX_HOST_DEVICES must be off or a number of devices, got 'two'"):
        count({"ETC_JAX_HOST_DEVICES": "two"})


_TWO_DEVICES = r"""
import jax, numpy as np
jax.config.update("jax_enable_x64", True)
import etc_jax as ej
from etc_jax.execution import sharding
assert len(jax.devices()) == 2, jax.devices()
rng = np.random.default_rng(1)
n = 35  # three shares of 16, the last one completed with dead scenarios
graphs = [ej.paper_graph("G1" if i % 2 else "G2") for i in range(n)]
sc = ej.Scenario.from_arrays(laplacian=np.stack([g[0] for g in graphs]), pinning=np.stack([g[1] for g in graphs]),
                             x=rng.uniform(-1, 1, (n, 6)), v=rng.uniform(-1, 1, (n, 6)),
                             leader_x=rng.uniform(-1, 1, n), leader_v=rng.uniform(-1, 1, n))
rhos = np.linspace(0, 0.3, n)
for make in (lambda r: ej.AdaptiveETM(d0=0.05 + r), lambda r: ej.ConstantThresholdETM(rho=r)):
    run = lambda sc, r, **kw: ej.simulate(sc, make(r), T=0.3, dt=2e-3, record_every=50, **kw)
    plan = lambda **kw: ej.simulation.simulator.execution_plan(sc, make(rhos), T=0.3, dt=2e-3, record_every=50, **kw)
    one = run(sc, rhos, devices=1)
    assert plan(devices=1) == sharding.BatchPlan(batch=35, share=16, devices=1, calls=3), plan(devices=1)
    two = run(sc, rhos, devices=2)
    assert plan(devices=2) == sharding.BatchPlan(batch=35, share=16, devices=2, calls=2), plan(devices=2)
    assert isinstance(two.triggers, np.ndarray)  # results gathered to the host
    alone = run(sc.take(20), rhos[20])
    for a, b, c in zip(*(jax.tree_util.tree_leaves(r) for r in (one, two, alone))):
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b))
        np.testing.assert_array_equal(np.asarray(a)[20], np.asarray(c))
print("identical")
"""


def test_two_host_devices_give_identical_results():
    env = dict(os.environ, XLA_FLAGS="--xla_force_host_platform_device_count=2",
               ETC_JAX_HOST_DEVICES="off", JAX_PLATFORMS="cpu", ETC_JAX_CHUNK_PER_DEVICE="16")
    out = subprocess.run([sys.executable, "-c", _TWO_DEVICES], cwd=ROOT, env=env,
                         capture_output=True, text=True, timeout=300)
    assert out.returncode == 0, out.stderr[-3000:]
    assert "identical" in out.stdout


_LOOP_KERNELS_RUN = r"""
import os, sys, jax, numpy as np
jax.config.update("jax_enable_x64", True)
import etc_jax as ej
print(ej.use_loop_kernels(), "xla_cpu_small_while_loop_byte_threshold" in os.environ.get("XLA_FLAGS", ""))
sys.path.insert(0, "tests")
from test_sharding import loop_kernel_runs
np.savez(sys.argv[1], **loop_kernel_runs())
"""


def loop_kernel_runs():
    """Every field of grid runs of three rules (float64, recorded trajectories)."""
    rng = np.random.default_rng(3)
    n = 32
    graphs = [ej.paper_graph("G1" if i % 2 else "G2") for i in range(n)]
    sc = ej.Scenario.from_arrays(laplacian=np.stack([g[0] for g in graphs]),
                                 pinning=np.stack([g[1] for g in graphs]),
                                 x=rng.uniform(-1, 1, (n, 6)), v=rng.uniform(-1, 1, (n, 6)),
                                 leader_x=rng.uniform(-1, 1, n), leader_v=rng.uniform(-1, 1, n))
    out = {}
    for name, mech in (("adaptive", ej.AdaptiveETM()), ("constant", ej.ConstantThresholdETM(rho=0.1)),
                       ("exponential", ej.ExponentialETM(c0=0.01, c1=0.1, rate=0.5))):
        r = ej.simulate(sc, mech, T=0.3, dt=1e-3, record_every=100)
        for i, leaf in enumerate(jax.tree_util.tree_leaves(r)):
            out[f"{name}{i}"] = np.asarray(leaf)
    return out


def test_loop_kernels_change_no_grid_number_of_three_rules(tmp_path):
    """`use_loop_kernels` (set here by the conftest, as by the command lines)
    against XLA:CPU's default in a process without it: every field of a grid run
    the same bit for bit, three rules. Not a claim for every rule and setting: the
    dynamic ETM of the Monte Carlo sweep rounds differently (README, "Devices")."""
    if not sharding.loop_kernels_enabled():
        pytest.skip("this test process runs without loop kernels (ETC_JAX_LOOP_KERNELS=off or XLA_FLAGS)")
    path = tmp_path / "off.npz"
    out = _devices_in_subprocess(_LOOP_KERNELS_RUN.replace("sys.argv[1]", repr(str(path))),
                                 ETC_JAX_LOOP_KERNELS="off")
    assert out.stdout.split("\n")[0].strip() == "False False", out.stdout
    off, on = np.load(path), loop_kernel_runs()
    assert sorted(off.files) == sorted(on)
    for key in off.files:
        np.testing.assert_array_equal(on[key], off[key], err_msg=key)


def step_loop_is_one_kernel(hlo: str) -> bool:
    """Whether XLA:CPU compiled the program's step loop (its while loop with the
    largest carry) as one kernel: the computation holding it is the callee of a
    call XLA tagged `xla_cpu_small_call` (its small-loop hoisting), in the
    optimised HLO text."""
    hoisted, loops, current = set(), [], None
    for line in hlo.splitlines():
        if line.endswith("{") and not line.startswith(" "):
            current = line.split()[1 if line.startswith("ENTRY") else 0].lstrip("%")
        elif " while(" in line:
            loops.append((line.split(" while(")[0].count("["), current))
        if 'xla_cpu_small_call="true"' in line and "to_apply=%" in line:
            hoisted.add(line.split("to_apply=%")[1].split(",")[0].split()[0])
    return max(loops)[1] in hoisted


def test_loop_kernels_follow_the_size_of_each_program(monkeypatch):
    """`use_loop_kernels`' threshold is applied loop by loop: the step loop of six
    agents in shares of 512 is one kernel, that of a 4096-agent ring as an edge list
    (shares of 16) keeps its kernels, in the same process (docs/execution.md)."""
    if sharding.loop_kernel_bytes() != sharding.LOOP_KERNEL_BYTES:
        pytest.skip("this test process runs with another loop-kernel threshold (ETC_JAX_LOOP_KERNELS or XLA_FLAGS)")
    monkeypatch.setenv("ETC_JAX_CHUNK_PER_DEVICE", str(sharding.DEFAULT_CHUNK_PER_DEVICE))
    texts, real = [], simulator._run_batch

    def compiled_once(*args, **static):
        compiled = real.lower(*args, **static).compile()
        texts.append(compiled.as_text())
        return compiled(*args)

    monkeypatch.setattr(simulator, "_run_batch", compiled_once)
    n = 4096
    ring = np.concatenate([np.stack([np.arange(n), (np.arange(n) + d) % n], 1) for d in (1, 2)])
    pinning = np.zeros(n)
    pinning[0] = 2.0
    rng = np.random.default_rng(0)
    with jax.enable_x64(False):
        small = ej.paper_scenario("G1", 0)
        large = ej.Scenario.from_edges(edges=ring, weights=np.ones(len(ring)), pinning=pinning,
                                       x=rng.uniform(-1, 1, n), v=rng.uniform(-1, 1, n), leader_x=0.5, leader_v=0.0)
        for sc in (small, large):
            assert simulator.execution_plan(sc, ej.ConstantThresholdETM(rho=0.1)).share == (512 if sc is small else 16)
            ej.simulate(sc, ej.ConstantThresholdETM(rho=0.1), T=0.002, dt=1e-3)
    assert [step_loop_is_one_kernel(t) for t in texts] == [True, False]


def test_use_loop_kernels_respects_the_users_choice_and_says_when_too_late():
    option = "--xla_backend_extra_options=xla_cpu_small_while_loop_byte_threshold=4096"
    environ = {"XLA_FLAGS": option}
    assert sharding.use_loop_kernels(environ) is False and environ["XLA_FLAGS"] == option
    assert sharding.use_loop_kernels({"ETC_JAX_LOOP_KERNELS": "off"}) is False
    with pytest.raises(ValueError, match="ETC_JAX_LOOP_KERNELS must be on, off or a number of bytes, got 'maybe'"):
        sharding.use_loop_kernels({"ETC_JAX_LOOP_KERNELS": "maybe"})
    assert sharding.loop_kernel_bytes(environ) == 4096 and sharding.loop_kernel_bytes({}) is None
    code = "import os, etc_jax; print(etc_jax.use_loop_kernels(), os.environ['XLA_FLAGS'])"
    out = _devices_in_subprocess(code)
    assert out.stdout.strip() == "True --xla_backend_extra_options=xla_cpu_small_while_loop_byte_threshold=16000000"
    out = _devices_in_subprocess(code, ETC_JAX_LOOP_KERNELS="1000000000")
    assert out.stdout.strip() == "True --xla_backend_extra_options=xla_cpu_small_while_loop_byte_threshold=1000000000"
    jax.numpy.zeros(1).block_until_ready()  # JAX's backends have started
    with pytest.raises(RuntimeError, match="must run before JAX's first computation"):
        sharding.use_loop_kernels({"XLA_FLAGS": "--xla_cpu_enable_fast_math=false"})


def _devices_in_subprocess(code, **env):
    base = {k: v for k, v in os.environ.items() if k not in ("XLA_FLAGS", "JAX_NUM_CPU_DEVICES")}
    out = subprocess.run([sys.executable, "-W", "always", "-c", code], cwd=ROOT, capture_output=True,
                         text=True, env=dict(base, JAX_PLATFORMS="cpu", **env), timeout=120)
    assert out.returncode == 0, out.stderr[-2000:]
    return out


def test_importing_etc_jax_changes_no_jax_setting():
    out = _devices_in_subprocess("import jax, etc_jax; print(len(jax.devices()))", ETC_JAX_HOST_DEVICES="2")
    assert out.stdout.strip() == "1", out.stdout


def test_use_host_devices_sets_them_before_the_first_computation():
    code = "import jax, etc_jax; print(etc_jax.use_host_devices(), len(jax.devices()))"
    for setting, expected in (("2", "2 2"), ("off", "None 1")):
        out = _devices_in_subprocess(code, ETC_JAX_HOST_DEVICES=setting)
        assert out.stdout.strip() == expected, out.stdout
    out = _devices_in_subprocess("import jax, etc_jax; etc_jax.use_host_devices(3); print(len(jax.devices()))",
                                 ETC_JAX_HOST_DEVICES="off")
    assert out.stdout.strip() == "3", out.stdout


def test_use_host_devices_too_late_is_a_clear_error():
    code = """
import jax, jax.numpy as jnp, etc_jax
jnp.zeros(2).block_until_ready()
try:
    etc_jax.use_host_devices(2)
except RuntimeError as e:
    print("error:", e)
"""
    out = _devices_in_subprocess(code, ETC_JAX_HOST_DEVICES="off")
    assert "must run before JAX's first computation" in out.stdout, out.stdout + out.stderr[-2000:]
    with pytest.raises(ValueError, match="n must be None or a positive int"):
        sharding.use_host_devices(0)


def test_simulate_hints_once_at_a_single_device_on_several_cores():
    code = """
import warnings, etc_jax as ej
with warnings.catch_warnings(record=True) as caught:
    warnings.simplefilter("default")
    for _ in range(2):
        ej.simulate(ej.paper_scenario("G1", 0), ej.OpenLoop(), T=0.01, dt=1e-3)
print(sum(issubclass(w.category, ej.simulation.simulator.HostDevicesHint) for w in caught))
"""
    cores = len(os.sched_getaffinity(0))
    # Nobody chose a device count: hint once (twice simulated, one warning).
    out = _devices_in_subprocess(code, ETC_JAX_HOST_DEVICES="")
    assert out.stdout.strip() == ("1" if cores > 1 else "0"), out.stdout
    # One device chosen on purpose (e.g. a Dask worker's share of the cores): no hint.
    out = _devices_in_subprocess(code, ETC_JAX_HOST_DEVICES="off")
    assert out.stdout.strip() == "0", out.stdout


def test_the_per_device_program_calls_no_lapack():
    # jaxlib's batched LAPACK kernels block on XLA:CPU's intra-op pool; two devices
    # running them at once on two cores could deadlock. The constant-threshold
    # rule's spectral gain (an eigvalsh) is bound before the batch is split.
    from etc_jax.simulation import simulator

    sc = ej.paper_scenario("G1", 0)
    mech = ej.ConstantThresholdETM(rho=0.1).prepared(6, sc.dtype, None)
    assert "eigh" in str(jax.make_jaxpr(lambda s, m: m.bind(s))(sc, mech))
    bound = mech.bind(sc)
    consts = [np.float64(c) for c in (DT, 1e-2, 1e6)]
    program = jax.make_jaxpr(lambda s, m: simulator._simulate_one(
        s, m, *consts, n_steps=3, method="rk4", record_every=None))(sc, bound)
    assert "eigh" not in str(program)
