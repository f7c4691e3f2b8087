"""Throughput of etc_jax against its peers, side by side; scaling in batch and agents.

    python -m benchmarks.perf --help

The modules, one job each: `workloads` (what is simulated), `implementations`
(one measurement per implementation, in a worker process), `flops` (operations of
one scenario-step), `workers` (the subprocess of each measurement), `cases` (the
cases of each table), `io` (machine, CSV files, printed table), `plots` (the
figures) and `main` (the command: which tables run, their ratios, what is kept).
"""

from . import io, workers
from .io import read_csv, write_csv
from .main import PARTS, main
from .workloads import sparse_workload, workload

# A test stubs the measurements by replacing `workers.spawn` (and the machine by
# `io.machine`) where the command looks them up, so neither is re-exported here.
__all__ = ["main", "PARTS", "read_csv", "write_csv", "sparse_workload", "workload", "io", "workers"]
