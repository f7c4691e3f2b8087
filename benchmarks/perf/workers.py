"""Every measurement in a fresh subprocess (`spawn`), one at a time: that isolates
its peak memory and lets the host device count and the precision differ between
rows. `run_worker` is what the subprocess runs (`python -m benchmarks.perf --worker CASE`)."""

from __future__ import annotations

import json
import os
import resource
import subprocess
import sys

from .implementations import IMPLEMENTATIONS
from .workloads import ROOT


# -- one measurement, in a worker process ----------------------------------------------------
def run_worker(case):
    load_start = os.getloadavg()[0]
    impl = case["impl"]
    out = dict(load_start=load_start)
    out.update(IMPLEMENTATIONS[impl](case))
    from etc_jax.execution import sharding

    out["loop_kernels"] = sharding.loop_kernel_bytes() or False  # the threshold, or False: none
    out["load_end"] = os.getloadavg()[0]
    out["peak_rss_mb"] = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    return out


def spawn(case, timeout=300, retry=True):
    env = dict(os.environ, ETC_JAX_HOST_DEVICES="off", JAX_PLATFORMS="cpu")
    env.pop("XLA_FLAGS", None)
    env.update(case.get("env", {}))  # e.g. ETC_JAX_CHUNK_PER_DEVICE, the largest share
    # The worker asks for loop kernels itself (`main`) unless the case says not to;
    # a number is the threshold in bytes (`etc_jax.execution.sharding.use_loop_kernels`).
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
