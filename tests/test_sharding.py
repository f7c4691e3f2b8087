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


@pytest.mark.parametrize("mech", [ej.AdaptiveETM(), ej.ConstantThresholdETM(rho=0.1)],
                         ids=["adaptive", "constant_threshold"])
def test_chunks_give_identical_results(mech):
    sc = batch(10)
    whole = ej.simulate(sc, mech, T=T, dt=DT, record_every=40)
    chunked = ej.simulate(sc, mech, T=T, dt=DT, record_every=40, max_batch=4)  # 4 + 4 + 2 (padded)
    assert whole.triggers.shape == (10, 6) and chunked.trajectory.x.shape == whole.trajectory.x.shape
    assert_identical(whole, chunked)


def test_chunk_size_is_a_multiple_of_the_devices_and_respects_the_budget():
    assert sharding.chunk_size(10, 1, 100, max_batch=4) == 4
    assert sharding.chunk_size(10, 2, 100, max_batch=5) == 4
    assert sharding.chunk_size(3, 2, 100) == 4  # padded up to the device count
    assert sharding.chunk_size(10**6, 2, sharding.MEMORY_BUDGET // 1000) == 1000
    assert sharding.chunk_size(10**6, 2, 1) == 2 * sharding.CHUNK_PER_DEVICE
    with pytest.raises(ValueError, match="max_batch"):
        sharding.chunk_size(10, 1, 100, max_batch=0)


def test_host_device_flag():
    flag = sharding.host_device_flag
    assert flag({"ETC_JAX_HOST_DEVICES": "3"}) == "--xla_force_host_platform_device_count=3"
    assert flag({"ETC_JAX_HOST_DEVICES": "off"}) is None
    assert flag({"ETC_JAX_HOST_DEVICES": "1"}) is None
    assert flag({"ETC_JAX_HOST_DEVICES": "4", "XLA_FLAGS": "--xla_force_host_platform_device_count=2"}) is None
    assert flag({"ETC_JAX_HOST_DEVICES": "4", "JAX_PLATFORMS": "cuda"}) is None
    assert flag({"ETC_JAX_HOST_DEVICES": "4", "XLA_FLAGS": "--xla_cpu_enable_fast_math=false"}) is not None


_TWO_DEVICES = r"""
import jax, numpy as np
jax.config.update("jax_enable_x64", True)
import etc_jax as ej
assert len(jax.devices()) == 2, jax.devices()
rng = np.random.default_rng(1)
n = 7  # odd: the batch is padded to 8 for two devices
graphs = [ej.paper_graph("G1" if i % 2 else "G2") for i in range(n)]
sc = ej.Scenario.from_arrays(laplacian=np.stack([g[0] for g in graphs]), pinning=np.stack([g[1] for g in graphs]),
                             x=rng.uniform(-1, 1, (n, 6)), v=rng.uniform(-1, 1, (n, 6)),
                             leader_x=rng.uniform(-1, 1, n), leader_v=rng.uniform(-1, 1, n))
for mech in (ej.AdaptiveETM(), ej.ConstantThresholdETM(rho=np.linspace(0, 0.3, n))):
    one = ej.simulate(sc, mech, T=0.3, dt=2e-3, record_every=50, devices=1)
    two = ej.simulate(sc, mech, T=0.3, dt=2e-3, record_every=50, devices=2)
    assert len(two.triggers.sharding.device_set) == 2, two.triggers.sharding
    for a, b in zip(jax.tree_util.tree_leaves(one), jax.tree_util.tree_leaves(two)):
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b))
    alone = ej.simulate(sc.take(3), mech if mech.batch_size() is None else type(mech)(rho=mech.rho[3]),
                        T=0.3, dt=2e-3, devices=2)
    np.testing.assert_array_equal(np.asarray(alone.triggers), np.asarray(two.triggers)[3])
print("identical")
"""


def test_two_host_devices_give_identical_results():
    env = dict(os.environ, XLA_FLAGS="--xla_force_host_platform_device_count=2",
               ETC_JAX_HOST_DEVICES="off", JAX_PLATFORMS="cpu")
    out = subprocess.run([sys.executable, "-c", _TWO_DEVICES], cwd=ROOT, env=env,
                         capture_output=True, text=True, timeout=300)
    assert out.returncode == 0, out.stderr[-3000:]
    assert "identical" in out.stdout
