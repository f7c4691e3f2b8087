"""Checkout-only tools beside the etc_jax package, run from the repository root:
`python -m benchmarks.perf` and its numpy and numba peers (numpy_sim, numba_sim,
numba_located), profiles (mc_profile, sparse_apply), and `python -m
benchmarks.<command>` for each `etc-jax` command (`etc_jax.cli`). The wheel does
not install this package; the library never imports it (`etc-jax perf` runs
benchmarks.perf where a checkout has it)."""
