"""`python -m etc_jax.cli ARGS`: the `etc-jax` command without its console script."""

import sys

from . import main

sys.exit(main())
