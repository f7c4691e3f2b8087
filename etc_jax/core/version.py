"""The package's version, in core so that a job can record it without importing etc_jax itself."""

__version__ = "0.1.0"
