"""`python -m benchmarks.score` from a source checkout: the `etc-jax score` command
(`etc_jax.score.cli`), with the same options."""

import sys

from etc_jax.cli import run

if __name__ == "__main__":
    sys.exit(run("score", sys.argv[1:], prog="python -m benchmarks.score"))
