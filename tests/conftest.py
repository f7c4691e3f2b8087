"""Tests run in float64 (x64 on) unless a test says otherwise: the reference
comparisons need it. Tests of the float32 default switch x64 off locally."""

import jax

import etc_jax

jax.config.update("jax_enable_x64", True)
# As the command lines do: one host device per core (before any computation).
etc_jax.use_host_devices()
