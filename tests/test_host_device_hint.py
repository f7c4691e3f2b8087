"""The host-device hint of `simulate` (`simulator.HostDevicesHint`): once per
process whatever the warning filters, one line naming the call, and never where
the device count was chosen, as every command does first."""

import os
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
CORES = len(os.sched_getaffinity(0))
HINTS = """
import warnings, etc_jax as ej
{before}
with warnings.catch_warnings(record=True) as caught:
    warnings.simplefilter("always")  # every warning every time: the hint must count itself
    for _ in range(3):
        ej.simulate(ej.paper_scenario("G1", 0), ej.OpenLoop(), T=0.01, dt=1e-3)
hints = [str(w.message) for w in caught if issubclass(w.category, ej.simulation.simulator.HostDevicesHint)]
print(len(hints))
for text in hints:
    print(text)
"""


def _python(args, cwd=ROOT, **env):
    # Nobody's choice of devices inherited: not the tests' XLA_FLAGS, not the user's.
    base = {k: v for k, v in os.environ.items()
            if k not in ("XLA_FLAGS", "JAX_NUM_CPU_DEVICES", "ETC_JAX_HOST_DEVICES")}
    done = subprocess.run([sys.executable, "-W", "always", *args], cwd=cwd, capture_output=True, text=True,
                          env=dict(base, JAX_PLATFORMS="cpu", PYTHONPATH=str(ROOT), **env), timeout=300)
    assert done.returncode == 0, done.stderr[-2000:]
    return done


@pytest.mark.skipif(CORES < 2, reason="the hint is for machines with several cores")
def test_the_hint_comes_once_per_process_in_one_line_naming_the_call():
    lines = _python(["-c", HINTS.format(before="")]).stdout.strip().splitlines()
    assert lines[0] == "1", lines
    assert len(lines) == 2 and "call etc_jax.use_host_devices()" in lines[1], lines


@pytest.mark.parametrize("before, env", [
    ("ej.use_host_devices(1)", {}),  # one device, chosen on purpose
    ("ej.use_host_devices()", {}),
    ("", {"ETC_JAX_HOST_DEVICES": "off"}),
    ("", {"ETC_JAX_HOST_DEVICES": "1"}),
])
def test_no_hint_where_the_device_count_was_chosen(before, env):
    assert _python(["-c", HINTS.format(before=before)], **env).stdout.strip() == "0"


def test_no_hint_under_the_commands(tmp_path):
    (tmp_path / "tiny.toml").write_text('name = "tiny"\nseed = 1\nreplicates = 2\nT = 0.05\ndt = 0.001\n'
                                        '[topology]\nfamily = "paper:G1"\n[[mechanism]]\nkind = "open_loop"\n')
    for env in ({}, {"ETC_JAX_HOST_DEVICES": "1"}):
        done = _python(["-m", "etc_jax.cli", "sweep", "tiny.toml", "--quiet", "--out", "out"], cwd=tmp_path, **env)
        assert "HostDevicesHint" not in done.stderr and "use_host_devices" not in done.stderr, done.stderr
