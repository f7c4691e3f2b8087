"""Foundations (pytrees, input checks, the Registry, plugins): imports nothing else of etc_jax."""
