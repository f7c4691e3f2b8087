"""`python -m benchmarks.paper` from a source checkout: the `etc-jax paper` command
(`etc_jax.cli.paper`), with the same options."""

import sys

from etc_jax.cli import run

if __name__ == "__main__":
    sys.exit(run("paper", sys.argv[1:], prog="python -m benchmarks.paper"))
