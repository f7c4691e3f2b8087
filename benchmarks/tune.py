"""`python -m benchmarks.tune` from a source checkout: the `etc-jax tune` command
(`etc_jax.cli.tune`), with the same options."""

import sys

from etc_jax.cli import run

if __name__ == "__main__":
    sys.exit(run("tune", sys.argv[1:], prog="python -m benchmarks.tune"))
