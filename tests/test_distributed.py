"""Distributed sweeps on Dask: the tables of a sweep whose chunks ran as tasks on
a local cluster of worker processes equal a one-process run's, also when a worker
is killed with SIGKILL in the middle and when an interrupted run is resumed; the
command line's --workers end to end. Each test starts its own cluster on
127.0.0.1 and closes it."""

import os
import signal
import subprocess
import sys
import tomllib
from pathlib import Path

import pandas as pd
import pytest

distributed = pytest.importorskip("distributed")

from etc_jax.sweep import parse_config, run_sweep  # noqa: E402
from etc_jax.sweep.executor import DaskExecutor, host_devices_per_worker, open_executor  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]

# 2 groups (one compilation each per worker), 6 chunks of 4 scenarios, 24 runs.
SMALL = """
name = "dist"
seed = 7
replicates = 8
T = 0.5
dt = 0.01
chunk = 4

[[topology]]
family = "erdos_renyi"
agents = 5
p = 0.5
informed = 2

[[mechanism]]
kind = "constant_threshold"
grid = { rho = [0.05, 0.2] }

[[mechanism]]
kind = "open_loop"
"""
CHUNKS = 4 + 2


def small():
    return parse_config(tomllib.loads(SMALL), source="dist.toml")


@pytest.fixture(scope="module")
def compile_cache(tmp_path_factory):
    """Environment of the workers: a JAX compilation cache shared by every worker
    of this module, so that each shape compiles about once (a cached executable is
    the same machine code: the tables below are still compared bit for bit)."""
    return {"JAX_COMPILATION_CACHE_DIR": str(tmp_path_factory.mktemp("xla-cache")),
            "JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS": "0"}


def tables_of(out):
    return {name: pd.read_csv(out / f"{name}.csv") for name in ("runs", "agents", "summary")}


def assert_same_tables(a, b):
    for name in ("runs", "agents", "summary"):
        pd.testing.assert_frame_equal(a[name], b[name], check_exact=True, obj=name)


@pytest.fixture(scope="module")
def one_process(tmp_path_factory):
    """The reference: the same sweep in this process (LocalExecutor). It draws the
    figures; the Dask runs below compare tables only and skip them (no_sweep_figures)."""
    out = tmp_path_factory.mktemp("one")
    result = run_sweep(small(), out, progress=False)
    assert result.meta["executor"] == {"kind": "local"} and result.meta["chunks"] == CHUNKS
    return tables_of(out)


def test_host_devices_per_worker_share_the_cores():
    assert host_devices_per_worker(1, cores=8) == 8
    assert host_devices_per_worker(3, cores=8) == 2
    assert host_devices_per_worker(4, cores=2) == 1


def test_bad_executor_arguments_are_one_line_errors():
    with pytest.raises(ValueError, match="not both"):
        open_executor(workers=2, scheduler="tcp://127.0.0.1:8786")
    with pytest.raises(ValueError, match="workers must be a positive int"):
        with DaskExecutor.local(0):
            pass
    for argv, message in ((["--workers", "0"], "--workers must be a positive integer"),
                          (["--workers", "2", "--scheduler", "tcp://127.0.0.1:1"], "not both")):
        proc = subprocess.run([sys.executable, "-m", "benchmarks.sweep", *argv], cwd=ROOT,
                              capture_output=True, text=True, timeout=120)
        assert proc.returncode == 2 and message in proc.stderr, proc.stderr


def test_two_workers_give_the_one_process_tables(one_process, compile_cache, tmp_path, no_sweep_figures):
    with DaskExecutor.local(2, environ=compile_cache) as executor:
        devices = executor.client.run(lambda: __import__("jax").local_device_count())
        assert list(devices.values()) == [host_devices_per_worker(2)] * 2
        result = run_sweep(small(), tmp_path, progress=False, executor=executor)
        workers = {entry["worker"] for entry in executor.log}
    assert result.meta["executor"]["kind"] == "dask" and result.meta["executor"]["workers"] == 2
    assert len(executor.log) == CHUNKS and len(workers) == 2  # both workers took chunks
    assert_same_tables(one_process, tables_of(tmp_path))


# Located events, the exponential rule: calls of 64 scenarios, four shares of 16
# (the suite's share, tests/conftest.py, which the workers inherit). A worker with
# two devices runs a call as two calls of two shares, a worker with one as four
# calls of one share: other programs, the same shares.
LOCATED = """
name = "dist_located"
seed = 11
replicates = 128
T = 0.3
dt = 0.001
chunk = 64
events = ["located"]

[[topology]]
family = "erdos_renyi"
agents = 6
p = 0.3
weights = [1.0, 5.0]
informed = 1
leader_weight = [1.0, 5.0]

[[mechanism]]
kind = "exponential"
c0 = 0.01
c1 = 0.1
rate = 0.5
"""


def test_located_rows_do_not_depend_on_the_workers_devices(compile_cache, tmp_path, no_sweep_figures):
    """One worker with two host devices against two with one each: the same rows bit
    for bit. A call's shares are the same whatever the devices that run them; before
    shares had one size, each device count compiled its own share size, and located
    runs round with it (tests/test_sharding.py shows it without Dask)."""
    config = parse_config(tomllib.loads(LOCATED), source="dist_located.toml")
    tables = []
    for workers, devices in ((1, 2), (2, 1)):
        with DaskExecutor.local(workers, host_devices=devices, environ=compile_cache) as executor:
            run_sweep(config, tmp_path / str(workers), progress=False, executor=executor)
            # Asked for by the first chunk, before the worker's first computation.
            found = executor.client.run(lambda: __import__("jax").local_device_count())
            assert list(found.values()) == [devices] * workers
        tables.append(tables_of(tmp_path / str(workers)))
    assert tables[0]["runs"]["triggers_total"].sum() > 128 * 6  # events after the first broadcast
    assert_same_tables(*tables)


def test_a_worker_killed_mid_run_loses_nothing(one_process, compile_cache, tmp_path, no_sweep_figures):
    killed = []
    with DaskExecutor.local(2, environ=compile_cache) as executor:
        client = executor.client
        pids = client.run(os.getpid)

        def kill_a_busy_worker(group, start, stop):
            if killed:
                return
            busy = [address for address, keys in client.processing().items() if keys]
            assert busy, "no chunk left in flight to lose"
            os.kill(pids[busy[0]], signal.SIGKILL)
            killed.append((busy[0], len(list((tmp_path / "chunks").glob("*/*.runs.csv")))))

        result = run_sweep(small(), tmp_path, progress=False, executor=executor,
                           on_chunk=kill_a_busy_worker)
    (address, done_at_kill), = killed
    assert 1 <= done_at_kill < CHUNKS
    with pytest.raises(ProcessLookupError):
        os.kill(pids[address], 0)
    assert result.meta["chunks_reused"] == 0 and len(executor.log) == CHUNKS
    assert_same_tables(one_process, tables_of(tmp_path))


def test_resume_after_an_interrupted_distributed_run(one_process, compile_cache, tmp_path, no_sweep_figures):
    calls = []

    def interrupt(group, start, stop):
        calls.append(start)
        if len(calls) == 3:
            raise KeyboardInterrupt("simulated Ctrl-C")

    env = {**compile_cache, "ETC_JAX_HOST_DEVICES": str(host_devices_per_worker(2))}
    with distributed.LocalCluster(n_workers=2, threads_per_worker=1, host="127.0.0.1",
                                  dashboard_address=None, env=env) as cluster:
        # --scheduler's path: a client of a cluster someone else started.
        with DaskExecutor.connect(cluster.scheduler_address) as executor:
            with pytest.raises(KeyboardInterrupt):
                run_sweep(small(), tmp_path, progress=False, executor=executor, on_chunk=interrupt)
            assert not executor.client.futures  # the rest was cancelled, not left running
            assert not (tmp_path / "runs.csv").exists()
            resumed = run_sweep(small(), tmp_path, progress=False, executor=executor)
            assert resumed.meta["chunks_reused"] == 3 and len(executor.log) == CHUNKS
            assert_same_tables(one_process, tables_of(tmp_path))

            # Nor a worker whose located runs round otherwise (no loop kernels; here
            # only what it reports, its programs are compiled already).
            def loops_off():
                os.environ["XLA_FLAGS"] = ""

            executor.client.run(loops_off)
            with pytest.raises(RuntimeError, match="runs with loop kernels off and this client with them on"):
                run_sweep(small(), tmp_path / "loops", progress=False, executor=executor)

            # A worker running other etc_jax code must not contribute chunks.
            def other_source():
                import etc_jax.sweep.provenance as provenance
                provenance.source_digest = lambda: "0" * 64

            executor.client.run(other_source)
            with pytest.raises(RuntimeError, match="different etc_jax source"):
                run_sweep(small(), tmp_path / "other", progress=False, executor=executor)


def test_command_line_with_two_workers(one_process, compile_cache, tmp_path):
    config = tmp_path / "dist.toml"
    config.write_text(SMALL)
    out = tmp_path / "out"
    # The workers inherit the command's environment (here: the compilation cache).
    env = {**os.environ, "JAX_PLATFORMS": "cpu", "PYTHONPATH": str(ROOT), **compile_cache}
    proc = subprocess.run([sys.executable, "-m", "benchmarks.sweep", str(config), "--out", str(out),
                           "--workers", "2", "--quiet"], cwd=ROOT, env=env, capture_output=True,
                          text=True, timeout=600)
    assert proc.returncode == 0, proc.stderr
    assert f"dist: {8 * 3} runs" in proc.stdout
    meta = pd.read_json(out / "run.json", typ="series")  # how the run went
    assert meta["executor"]["kind"] == "dask" and meta["executor"]["workers"] == 2
    assert_same_tables(one_process, tables_of(out))


def test_score_with_two_workers_gives_the_one_process_scorecard(compile_cache, tmp_path, no_sweep_figures):
    # `etc-jax score --workers N` runs each case's sweep on the cluster: the
    # scorecard and the leaderboard are those of the one-process score.
    from etc_jax.score.battery import load_battery, unchecked_hash
    from etc_jax.score.protocol import parse_entry
    from etc_jax.score.run import score

    folder = tmp_path / "battery"
    folder.mkdir()
    case = (ROOT / "tests" / "battery_tiny" / "paper_g1.toml").read_text()
    (folder / "g1.toml").write_text(case.replace('name = "paper_g1"', 'name = "g1"').replace("T = 2.0", "T = 1.0"))
    (folder / "battery.toml").write_text('version = 1\nhash = "x"\n')
    (folder / "battery.toml").write_text(f'version = 1\nhash = "{unchecked_hash(folder)}"\n')
    battery = load_battery(folder)
    entries = parse_entry("constant_threshold:rho=0.1") + parse_entry("exponential")
    score(entries, battery, tmp_path / "one", quick=True, progress=False)
    with DaskExecutor.local(2, environ=compile_cache) as executor:
        score(entries, battery, tmp_path / "two", quick=True, executor=executor, workers=2, progress=False)
    for name in ("scorecard", "leaderboard"):
        one, two = (pd.read_csv(tmp_path / side / f"{name}.csv") for side in ("one", "two"))
        assert len(one) > 0
        pd.testing.assert_frame_equal(one, two, check_exact=True, obj=name)
