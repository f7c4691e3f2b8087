"""`python -m benchmarks.score`: the same as `etc-jax score` (etc_jax/score/cli.py)."""

import sys

from etc_jax.score.cli import main

if __name__ == "__main__":
    sys.exit(main(prog="python -m benchmarks.score"))
