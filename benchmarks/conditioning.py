"""`python -m benchmarks.conditioning` from a source checkout: the `etc-jax conditioning` command
(`etc_jax.cli.conditioning`), with the same options."""

import sys

from etc_jax.cli import run

if __name__ == "__main__":
    sys.exit(run("conditioning", sys.argv[1:], prog="python -m benchmarks.conditioning"))
