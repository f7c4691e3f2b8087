"""`python tests/held_sweep.py ARGS`: `etc-jax sweep ARGS`, except that
after writing its first chunk file the sweep waits (a sleep, which a signal ends).

Tests that interrupt a sweep once a chunk is on disk run this, so that the signal
always lands in the chunk loop with exactly one chunk kept: a sweep left to itself
can write its other chunks, on a fast or a busy machine, before the signal arrives
(a CI run's Ctrl-C test exited 0 so). Only the timing is pinned: the signal, its
handling and the files are the real ones."""

import signal
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from etc_jax.cli import run  # noqa: E402
from etc_jax.sweep import runner  # noqa: E402

write_csv = runner._atomic_csv


def write_then_wait(frame, path):
    write_csv(frame, path)
    if path.name.endswith(".runs.csv"):  # a chunk's runs file: the chunk is finished
        time.sleep(600)


if __name__ == "__main__":
    # Ctrl-C as at a terminal: a test run started in the background (`... &` in a
    # script) has SIGINT ignored, which children inherit and Python keeps ignored.
    # Set here rather than in a preexec_fn of the test: forking the test's
    # multithreaded (JAX) process to run Python before exec can deadlock.
    signal.signal(signal.SIGINT, signal.default_int_handler)
    runner._atomic_csv = write_then_wait
    sys.exit(run("sweep", sys.argv[1:]))
