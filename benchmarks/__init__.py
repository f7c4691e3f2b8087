"""Command lines over the etc_jax library (run from the repository root:
`python -m benchmarks.<name>`). The library never imports this package."""
