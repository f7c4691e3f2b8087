"""`python -m benchmarks.cli COMMAND ...` from a source checkout: the `etc-jax`
command (`etc_jax.cli`)."""

import sys

from etc_jax.cli import main

if __name__ == "__main__":
    sys.exit(main())
