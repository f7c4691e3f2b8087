"""Tests run in float64 (x64 on) unless a test says otherwise: the reference
comparisons need it. Tests of the float32 default switch x64 off locally.

Each device computes shares of 16 scenarios (ETC_JAX_CHUNK_PER_DEVICE=16; the
default is up to 512, `etc_jax.execution.sharding`): a share is one program shape per
workload, so a call of one scenario computes a whole share, and a located program
whose share is larger than its work queue compiles the queue's instants too. The
suite makes hundreds of small calls, which thus compile and run about as cheaply
as before shares had one size. Tests of the default shares set the variable themselves
(tests/test_sharding.py); subprocesses inherit it."""

import os

import jax

import etc_jax

jax.config.update("jax_enable_x64", True)
# As the command lines do: one host device per core and each simulation loop one
# XLA:CPU kernel (before any computation; subprocesses inherit XLA_FLAGS).
etc_jax.use_host_devices()
etc_jax.use_loop_kernels()
os.environ.setdefault("ETC_JAX_CHUNK_PER_DEVICE", "16")


import pytest  # noqa: E402


@pytest.fixture
def no_sweep_figures():
    """run_sweep without its figures and REPORT.md (a few seconds of matplotlib per run),
    for tests that compare only tables, where another run of the same config in the
    same file draws and checks them. A context of its own: a test's monkeypatch.undo()
    leaves it on."""
    import etc_jax.sweep.runner as runner

    with pytest.MonkeyPatch.context() as patch:
        patch.setattr(runner, "write_figures_and_report", lambda *args, **kwargs: [])
        yield
