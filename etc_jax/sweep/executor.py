"""Where a sweep's chunks run: in this process, or as tasks on a Dask cluster.

The runner hands an executor a function and the argument tuples of the chunks it
still needs (and optionally `on_start(index)`, called as a chunk starts where the
executor can tell), and gets back ``(index, result, seconds)`` for each chunk as it
finishes (``index`` into the list it passed; ``seconds``: the time that result
took; for the Dask executor the time since the previous result arrived, so that the
seconds add up to the wall time and give the throughput of the whole cluster). Everything else (chunk files, resume, tables)
stays in the runner, in the calling process: a chunk's result is a pair of small
tables, and only the caller writes files, so a cluster needs no shared
filesystem and a worker that dies loses nothing that was written.

- `LocalExecutor`: today's behaviour, one chunk after another in this process
  (each chunk is split over the local JAX devices by `simulate`).
- `DaskExecutor`: every chunk is a task (`Client.submit`) on a Dask cluster, a
  local one of worker processes (`DaskExecutor.local`) or an existing one
  (`DaskExecutor.connect`). Results come back as tasks finish (`as_completed`).
  A worker that dies (even by SIGKILL) loses only its tasks in flight: the
  scheduler reschedules them on the remaining workers (a task is given up only
  after it was running on `distributed.scheduler.allowed-failures` dying workers,
  3 by default), and a task that raises is retried `retries` times.

`open_executor(workers=None, scheduler=None)` gives the one a command line asks for.
"""

from __future__ import annotations

import contextlib
import os
import time
from typing import Callable, Iterator, Sequence

from . import provenance

__all__ = ["LocalExecutor", "DaskExecutor", "open_executor", "host_devices_per_worker"]


class LocalExecutor:
    """Chunks in this process, one in flight at a time, over the local devices."""

    def map(self, fn: Callable, arguments: Sequence[tuple], on_start: Callable | None = None
            ) -> Iterator[tuple[int, object, float]]:
        for index, args in enumerate(arguments):
            if on_start is not None:
                on_start(index)  # e.g. the progress line "compiling ..."
            t0 = time.perf_counter()
            result = fn(*args)
            yield index, result, time.perf_counter() - t0

    def describe(self) -> dict:
        return {"kind": "local"}


def host_devices_per_worker(workers: int, cores: int | None = None) -> int:
    """JAX host devices for each of `workers` worker processes on one machine, so
    that together they use every core once: cores // workers, at least 1."""
    if cores is None:
        try:
            cores = len(os.sched_getaffinity(0))
        except AttributeError:  # not on Linux
            cores = os.cpu_count() or 1
    return max(1, cores // workers)


def _run_on_worker(fn, args):
    """A chunk as a Dask task: its result, the worker's compute seconds, the
    digest of the etc_jax source the worker runs and its execution settings
    (`etc_jax.execution.sharding.execution_settings`: loop kernels and the budgets that set
    each workload's share; both checked by the client: chunk files are named by
    the client's source and settings, so a worker running other code, or rounding
    otherwise, must not contribute). The worker's device count is not among them:
    a share has one size whatever the devices, so no number depends on it."""
    # The worker's share of the cores (ETC_JAX_HOST_DEVICES in its environment, set
    # by `DaskExecutor.local`) and its loop kernels, before its first JAX
    # computation; harmless later on.
    from ..execution.sharding import execution_settings, use_host_devices, use_loop_kernels

    use_host_devices()
    try:
        use_loop_kernels()
    except RuntimeError:  # the worker ran JAX before its first chunk: the check below says so
        pass
    t0 = time.perf_counter()
    result = fn(*args)
    return result, time.perf_counter() - t0, provenance.source_digest(), execution_settings()


def _settings_mismatch(worker, theirs: dict, ours: dict) -> str:
    """The refusal of a worker whose execution settings differ from the client's."""
    if theirs.get("loop_kernels") != ours.get("loop_kernels"):
        def loops(threshold):
            return "off" if threshold is None else f"on (up to {threshold} bytes)"
        return (f"Dask worker {worker} runs with loop kernels {loops(theirs.get('loop_kernels'))} and this "
                f"client with them {loops(ours.get('loop_kernels'))} (etc_jax.use_loop_kernels; results round "
                "differently): set ETC_JAX_LOOP_KERNELS alike for the client and every worker")
    names = {"memory_budget": "ETC_JAX_MEMORY_BUDGET", "chunk_per_device": "ETC_JAX_CHUNK_PER_DEVICE",
             "cache_per_device": "ETC_JAX_CACHE_PER_DEVICE"}
    name = next(k for k in ours if theirs.get(k) != ours[k])
    return (f"Dask worker {worker} runs with {names.get(name, name)} = {theirs.get(name)} and this client with "
            f"{ours[name]} (they set each workload's share, and results round with it): set it alike for "
            "the client and every worker")


class DaskExecutor:
    """Chunks as tasks on a Dask cluster, collected by the client as they finish.

    `client` is a `distributed.Client`. `retries`: how often a task that raised
    is rerun before the sweep fails (a worker lost in the middle of a task is
    handled by the scheduler, which reschedules the task whatever `retries`).
    """

    def __init__(self, client, retries: int = 2):
        if isinstance(retries, bool) or not isinstance(retries, int) or retries < 0:
            raise ValueError(f"retries must be a non-negative int, got {retries!r}")
        self.client = client
        self.retries = retries
        # Where each finished chunk ran and how long it took there (a diagnostic:
        # the first chunk of each shape on a worker includes its compilation).
        self.log: list[dict] = []

    def map(self, fn: Callable, arguments: Sequence[tuple], on_start: Callable | None = None
            ) -> Iterator[tuple[int, object, float]]:
        """`on_start` is not called: the client does not see when a worker starts a
        task (each worker compiles a group's shape when it first meets it)."""
        from distributed import as_completed

        from ..execution.sharding import execution_settings

        expected, settings = provenance.source_digest(), execution_settings()
        # Earlier chunks first (higher priority): the chunks of a group arrive
        # together, so a worker meets one shape after another.
        futures = {self.client.submit(_run_on_worker, fn, args, pure=False, retries=self.retries,
                                      priority=len(arguments) - index): index
                   for index, args in enumerate(arguments)}
        waited = time.perf_counter()
        completed = as_completed(futures)
        try:
            for future in completed:
                index = futures.pop(future)
                result, seconds, digest, worker_settings = future.result()
                worker = self._worker_of(future)
                if digest != expected:
                    raise RuntimeError(
                        f"Dask worker {worker or '?'} runs a different etc_jax source than this "
                        f"client (digest {digest[:16]} vs {expected[:16]}): install the same "
                        "etc_jax version on every worker")
                if worker_settings != settings:
                    raise RuntimeError(_settings_mismatch(worker or "?", worker_settings, settings))
                self.log.append({"index": index, "worker": worker, "seconds": seconds})
                future.release()
                # Since the previous result: the seconds add up to the wall time.
                now = time.perf_counter()
                seconds, waited = now - waited, now
                yield index, result, seconds
        finally:
            # Interrupted (or failed): nothing more is wanted from the cluster.
            if futures:
                self.client.cancel(list(futures))

    def _worker_of(self, future):
        try:
            who = self.client.who_has([future]).get(future.key, ())
        except Exception:  # a diagnostic only
            return None
        return next(iter(who), None)

    def describe(self) -> dict:
        workers = self.client.scheduler_info().get("workers", {})
        return {"kind": "dask", "scheduler": self.client.scheduler.address, "workers": len(workers),
                "threads": sum(w.get("nthreads", 0) for w in workers.values())}

    @classmethod
    @contextlib.contextmanager
    def local(cls, workers: int, *, host_devices: int | None = None, environ: dict | None = None,
              retries: int = 2, dashboard: bool = False, **cluster_options):
        """A `distributed.LocalCluster` of `workers` worker processes with one thread
        each, listening on 127.0.0.1 only, closed on exit.

        Each worker gets ETC_JAX_HOST_DEVICES=`host_devices` (default
        `host_devices_per_worker(workers)`) in its environment, which etc_jax applies
        when the worker first imports it, before any JAX computation: the workers
        together ask for as many JAX host devices as there are cores. `environ`:
        more variables for the workers (they also inherit this process's
        environment, e.g. JAX_COMPILATION_CACHE_DIR, a compilation cache shared
        by the workers). `cluster_options` go to `LocalCluster`.
        """
        if isinstance(workers, bool) or not isinstance(workers, int) or workers < 1:
            raise ValueError(f"workers must be a positive int, got {workers!r}")
        from distributed import Client, LocalCluster

        devices = host_devices_per_worker(workers) if host_devices is None else host_devices
        env = {**(environ or {}), "ETC_JAX_HOST_DEVICES": str(devices)}
        options = dict(n_workers=workers, threads_per_worker=1, processes=True, host="127.0.0.1",
                       dashboard_address=":0" if dashboard else None, env=env)
        options.update(cluster_options)
        with LocalCluster(**options) as cluster, Client(cluster) as client:
            yield cls(client, retries=retries)

    @classmethod
    @contextlib.contextmanager
    def connect(cls, address: str, *, retries: int = 2, timeout: float = 30):
        """The cluster whose scheduler listens at `address` (e.g. tcp://host:8786).
        Its workers are started by whoever runs the cluster: see the README for
        their host devices (ETC_JAX_HOST_DEVICES) and thread count."""
        from distributed import Client

        with Client(address, timeout=timeout) as client:
            yield cls(client, retries=retries)


def open_executor(workers: int | None = None, scheduler: str | None = None):
    """A context manager giving the executor for `--workers N` (a local Dask
    cluster), `--scheduler ADDRESS` (an existing one) or neither (this process)."""
    if workers is not None and scheduler is not None:
        raise ValueError("give either workers (a local Dask cluster) or scheduler (an existing one), not both")
    if workers is not None:
        return DaskExecutor.local(workers)
    if scheduler is not None:
        return DaskExecutor.connect(scheduler)
    return contextlib.nullcontext(LocalExecutor())
