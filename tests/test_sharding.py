"""Devices and chunks change how a batch runs, never a number in its results."""

import os
import subprocess
import sys
from pathlib import Path

import jax
import numpy as np
import pytest

import etc_jax as ej
from etc_jax import sharding
from etc_jax.topologies import random_topologies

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
    whole = ej.simulate(sc, mech, T=T, dt=DT, record_every=40, devices=1)
    chunked = ej.simulate(sc, mech, T=T, dt=DT, record_every=40, max_batch=16, devices=1)  # 16 + 16 + 9
    assert sharding.LAST_PLAN == dict(batch=41, devices=1, chunk=16, chunks=3)
    assert whole.triggers.shape == (41, 6) and chunked.trajectory.x.shape == whole.trajectory.x.shape
    assert_identical(whole, chunked)
    alone = ej.simulate(sc.take(37), mech, T=T, dt=DT, record_every=40)
    assert_identical(alone, jax.tree_util.tree_map(lambda a: a[37], whole))


@pytest.mark.parametrize("shared_graph", [True, False], ids=["one_graph", "a_graph_each"])
def test_chunks_give_identical_results_beyond_16_agents(shared_graph):
    """Sums over more than 16 agents (e(t), the control energy, a Laplacian product)
    run in index order, so the chunk size moves no bit. With XLA's reduction and
    matrix-product kernels it did, at 25 agents: their blocking follows the batch."""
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
    whole = ej.simulate(sc, mech, T=0.1, dt=1e-3, devices=1)
    chunked = ej.simulate(sc, mech, T=0.1, dt=1e-3, max_batch=32, devices=1)
    assert sharding.LAST_PLAN == dict(batch=b, devices=1, chunk=32, chunks=8)
    assert_identical(whole, chunked)


def test_chunk_size_is_whole_shares_per_device_and_respects_the_budget():
    lanes = sharding.LANES
    assert sharding.chunk_size(10, 1, 100) == lanes  # padded to a whole share
    assert sharding.chunk_size(40, 2, 100) == 2 * 2 * lanes
    assert sharding.chunk_size(100, 1, 100, max_batch=40) == 2 * lanes  # rounded down to whole shares
    assert sharding.chunk_size(100, 2, 100, max_batch=5) == 2 * lanes  # at least one share each
    assert sharding.chunk_size(10**6, 2, sharding.MEMORY_BUDGET // 1024) == 1024
    assert sharding.chunk_size(10**6, 2, 1) == 2 * sharding.CHUNK_PER_DEVICE
    # A limit of 80 per device: 256 scenarios as 2 equal chunks of 128, not 160 + 96
    # padded to 2 x 160.
    assert sharding.chunk_size(256, 2, sharding.MEMORY_BUDGET // 160) == 128
    assert sharding.chunk_size(100, 1, 100, max_batch=96) == 64  # 2 x 64, not 96 + 96
    # A working set of 1/300 of the cache budget: at most 288 per device, so 1024
    # scenarios on 2 devices run as 2 chunks of 2 x 256; max_batch overrides it.
    working = sharding.CACHE_PER_DEVICE // 300
    assert sharding.chunk_size(1024, 2, 1, None, working) == 512
    assert sharding.chunk_size(1024, 2, 1, 1024, working) == 1024
    assert sharding.chunk_size(1024, 2, 1, None, sharding.CACHE_PER_DEVICE) == 2 * lanes  # at least one share
    with pytest.raises(ValueError, match="max_batch"):
        sharding.chunk_size(10, 1, 100, max_batch=0)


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
from etc_jax import sharding
assert len(jax.devices()) == 2, jax.devices()
rng = np.random.default_rng(1)
n = 35  # two shares of 16 per device would be 64: the batch is padded
graphs = [ej.paper_graph("G1" if i % 2 else "G2") for i in range(n)]
sc = ej.Scenario.from_arrays(laplacian=np.stack([g[0] for g in graphs]), pinning=np.stack([g[1] for g in graphs]),
                             x=rng.uniform(-1, 1, (n, 6)), v=rng.uniform(-1, 1, (n, 6)),
                             leader_x=rng.uniform(-1, 1, n), leader_v=rng.uniform(-1, 1, n))
rhos = np.linspace(0, 0.3, n)
for make in (lambda r: ej.AdaptiveETM(d0=0.05 + r), lambda r: ej.ConstantThresholdETM(rho=r)):
    run = lambda sc, r, **kw: ej.simulate(sc, make(r), T=0.3, dt=2e-3, record_every=50, **kw)
    one = run(sc, rhos, devices=1)
    assert sharding.LAST_PLAN == dict(batch=35, devices=1, chunk=48, chunks=1), sharding.LAST_PLAN
    two = run(sc, rhos, devices=2)
    assert sharding.LAST_PLAN == dict(batch=35, devices=2, chunk=64, chunks=1), sharding.LAST_PLAN
    assert isinstance(two.triggers, np.ndarray)  # results gathered to the host
    alone = run(sc.take(20), rhos[20])
    for a, b, c in zip(*(jax.tree_util.tree_leaves(r) for r in (one, two, alone))):
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b))
        np.testing.assert_array_equal(np.asarray(a)[20], np.asarray(c))
print("identical")
"""


def test_two_host_devices_give_identical_results():
    env = dict(os.environ, XLA_FLAGS="--xla_force_host_platform_device_count=2",
               ETC_JAX_HOST_DEVICES="off", JAX_PLATFORMS="cpu")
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


def test_use_loop_kernels_respects_the_users_choice_and_says_when_too_late():
    option = "--xla_backend_extra_options=xla_cpu_small_while_loop_byte_threshold=4096"
    environ = {"XLA_FLAGS": option}
    assert sharding.use_loop_kernels(environ) is False and environ["XLA_FLAGS"] == option
    assert sharding.use_loop_kernels({"ETC_JAX_LOOP_KERNELS": "off"}) is False
    with pytest.raises(ValueError, match="ETC_JAX_LOOP_KERNELS must be on or off, got 'maybe'"):
        sharding.use_loop_kernels({"ETC_JAX_LOOP_KERNELS": "maybe"})
    out = _devices_in_subprocess("import os, etc_jax; print(etc_jax.use_loop_kernels(), os.environ['XLA_FLAGS'])")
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
print(sum(issubclass(w.category, ej.simulator.HostDevicesHint) for w in caught))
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
    from etc_jax import simulator

    sc = ej.paper_scenario("G1", 0)
    mech = ej.ConstantThresholdETM(rho=0.1).prepared(6, sc.dtype, None)
    assert "eigh" in str(jax.make_jaxpr(lambda s, m: m.bind(s))(sc, mech))
    bound = mech.bind(sc)
    consts = [np.float64(c) for c in (DT, 1e-2, 1e6)]
    program = jax.make_jaxpr(lambda s, m: simulator._simulate_one(
        s, m, *consts, n_steps=3, method="rk4", record_every=None))(sc, bound)
    assert "eigh" not in str(program)
