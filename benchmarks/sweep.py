"""`python -m benchmarks.sweep` from a source checkout: the `etc-jax sweep` command
(`etc_jax.cli.sweep`), with the same options."""

import sys

from etc_jax.cli import run

if __name__ == "__main__":
    sys.exit(run("sweep", sys.argv[1:], prog="python -m benchmarks.sweep"))
