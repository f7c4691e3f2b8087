"""What a sweep's results came from: the package's source, the plugins' sources,
the execution settings, the git commit and the machine.

`config_hash` is the config's own hash (meta.json and REPORT.md give it);
`resume_key` names a sweep's chunk folder (a changed config, code or setting never
mixes with old chunks); `source_digest` is also what a Dask worker reports, so that
the client refuses chunks computed by other code (`executor`); `environment` is
run.json's record of where and with what the sweep ran (never a committed file's:
it changes with the machine, the installed versions and the commit).
"""

from __future__ import annotations

import hashlib
import json
import os
import platform
import subprocess
from importlib import metadata
from pathlib import Path

from ..core import plugins
from ..execution import sharding
from .config import SweepConfig

__all__ = ["PACKAGE_DIR", "source_digest", "plugin_digests", "config_hash", "resume_key", "git_state",
           "source_version", "environment"]

# The etc_jax package folder: its source files are hashed, its checkout's commit recorded.
PACKAGE_DIR = Path(__file__).resolve().parents[1]


def source_digest() -> str:
    """sha256 of every .py file of the package (paths and contents, in path order)."""
    digest = hashlib.sha256()
    for path in sorted(PACKAGE_DIR.rglob("*.py")):
        digest.update(path.relative_to(PACKAGE_DIR).as_posix().encode())
        digest.update(path.read_bytes())
    return digest.hexdigest()


def plugin_digests(config: SweepConfig) -> dict:
    """import path -> sha256 of the source file that defines it (None if it has none)."""
    out = {}
    for path in config.plugins():
        source = plugins.source_file(plugins.load(path))
        out[path] = hashlib.sha256(source.read_bytes()).hexdigest() if source is not None else None
    return out


def config_hash(config: SweepConfig) -> str:
    """The config's own hash: of the config as run, alone (REPORT.md and meta.json
    give it). The same on every machine and at every commit; what else a sweep's
    numbers depend on is in `resume_key`."""
    text = json.dumps({"config": config.as_dict()}, sort_keys=True)
    return hashlib.sha256(text.encode()).hexdigest()[:16]


def resume_key(config: SweepConfig) -> str:
    """The name of the folder of a sweep's chunk files, under which a rerun resumes:
    covers the config as run, the package's source, every plugin's source file and
    the settings that choose how this process compiles a workload
    (`etc_jax.execution.sharding.execution_settings`: whether XLA:CPU compiles loops as one
    kernel, `etc_jax.use_loop_kernels`, and the budgets that set each workload's
    share), under which located runs and some grid runs round differently, so that
    a resumed sweep never mixes chunks of two sources or settings."""
    content = {"config": config.as_dict(), "source": source_digest(),
               "execution": sharding.execution_settings()}
    digests = plugin_digests(config)
    if digests:  # absent otherwise, so that configs without plugins keep their key
        content["plugins"] = digests
    text = json.dumps(content, sort_keys=True)
    return hashlib.sha256(text.encode()).hexdigest()[:16]


def git_state(directory):
    """(the checkout's HEAD commit, whether tracked files under `directory` differ
    from it), or (None, None) outside a git checkout or without git. A sweep run
    from a modified package records its commit with `git_modified` true, so that
    its report does not pass the run off as that commit's."""
    def git(*args):
        return subprocess.run(["git", *args], capture_output=True, text=True, cwd=directory, timeout=5)

    try:
        head = git("rev-parse", "HEAD")
        if head.returncode != 0 or not head.stdout.strip():
            return None, None
        status = git("status", "--porcelain", "--untracked-files=no", "--", ".")
    except (OSError, subprocess.SubprocessError):
        return None, None
    return head.stdout.strip(), (bool(status.stdout.strip()) if status.returncode == 0 else None)


def source_version() -> str:
    """The package's version, and where it runs from a git checkout, `git describe`
    of it (`0.1.0 (git <commit>-dirty)`: the commit, and -dirty where tracked
    files differ from it)."""
    from ..core.version import __version__

    try:
        described = subprocess.run(["git", "describe", "--always", "--dirty", "--tags"], capture_output=True,
                                   text=True, cwd=PACKAGE_DIR, timeout=5)
    except (OSError, subprocess.SubprocessError):
        return __version__
    text = described.stdout.strip()
    return f"{__version__} (git {text})" if described.returncode == 0 and text else __version__


def environment() -> dict:
    """Source version, versions, devices, machine, commit and execution settings,
    for run.json."""
    import jax

    versions = {"python": platform.python_version()}
    for package in ("etc-jax", "jax", "jaxlib", "numpy", "pandas", "optax", "matplotlib"):
        try:
            versions[package] = metadata.version(package)
        except metadata.PackageNotFoundError:
            versions[package] = None
    commit, modified = git_state(PACKAGE_DIR)
    return {
        "source": source_version(),
        "versions": versions,
        "devices": [str(d) for d in jax.devices()],
        "platform": platform.platform(),
        "processor": platform.processor() or platform.machine(),
        "cpu_count": os.cpu_count(),
        "git_commit": commit,
        "git_modified": modified,
        "execution": sharding.execution_settings(),
    }
