"""Running a sweep: chunks, resume, tables, plots, metadata.

Each finished chunk is written atomically (a temporary file, then `os.replace`)
under ``<out>/chunks/<hash>/``, where the hash covers the config as run (with
command-line overrides), the chunk size, the source of etc_jax itself and the
source file of every plugin the config names by import path. A rerun
skips finished chunks; a changed config or code gets a new hash and never mixes
with old chunks. The final tables are always assembled from the chunk files, so
an interrupted and resumed sweep gives the same tables as an uninterrupted one.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import os
import platform
import shutil
import subprocess
import sys
import time
from importlib import metadata
from pathlib import Path

import jax
import numpy as np
import pandas as pd

from .. import plugins
from ..simulator import simulate
from . import plots, tables
from .config import SweepConfig
from .config import CHANNEL_FIELDS
from .plan import Group, build_channel, build_mechanism, chunk_ranges, plan, sample_scenarios

__all__ = ["run_sweep", "SweepResult", "config_hash"]

_PACKAGE_DIR = Path(__file__).resolve().parents[1]


@dataclasses.dataclass
class SweepResult:
    out_dir: Path
    runs: pd.DataFrame
    agents: pd.DataFrame
    summary: pd.DataFrame
    meta: dict


def _source_digest():
    digest = hashlib.sha256()
    for path in sorted(_PACKAGE_DIR.rglob("*.py")):
        digest.update(path.relative_to(_PACKAGE_DIR).as_posix().encode())
        digest.update(path.read_bytes())
    return digest.hexdigest()


def _plugin_digests(config: SweepConfig) -> dict:
    """import path -> sha256 of the source file that defines it (None if it has none)."""
    out = {}
    for path in config.plugins():
        source = plugins.source_file(plugins.load(path))
        out[path] = hashlib.sha256(source.read_bytes()).hexdigest() if source is not None else None
    return out


def config_hash(config: SweepConfig) -> str:
    """Covers the config as run, the package's source and every plugin's source file."""
    content = {"config": config.as_dict(), "source": _source_digest()}
    plugin_digests = _plugin_digests(config)
    if plugin_digests:  # absent otherwise, so that configs without plugins keep their hash
        content["plugins"] = plugin_digests
    text = json.dumps(content, sort_keys=True)
    return hashlib.sha256(text.encode()).hexdigest()[:16]


def _atomic_write(path: Path, write):
    tmp = path.with_name(path.name + f".{os.getpid()}.tmp")
    write(tmp)
    os.replace(tmp, path)


def _atomic_csv(frame: pd.DataFrame, path: Path):
    _atomic_write(path, lambda tmp: frame.to_csv(tmp, index=False))


def _columns(config: SweepConfig):
    grid, params = [], []
    for mech in config.mechanisms:
        for name in mech.grid:
            grid.append(name)
        params.extend(mech.grid)
        params.extend(mech.drawn)
    params.extend(f"dynamics_{name}" for name in config.dynamics_drawn)
    if config.channels:
        # Channel values are summary keys unless some block draws them per replicate.
        drawn = {name for spec in config.channels for name in spec.drawn}
        grid.extend(f"channel_{name}" for name in CHANNEL_FIELDS if name not in drawn)
        params.extend(f"channel_{name}" for name in CHANNEL_FIELDS)
    return list(dict.fromkeys(grid)), list(dict.fromkeys(params))


class _Progress:
    """One line on stderr: chunks done, scenarios per second, time left."""

    def __init__(self, total_chunks, total_units, enabled):
        self.total_chunks, self.total_units = total_chunks, total_units
        self.enabled = enabled
        self.done_chunks = self.done_units = 0
        self.computed_units = 0
        self.compute_seconds = 0.0
        self.tty = enabled and sys.stderr.isatty()

    def update(self, units, seconds, computed):
        self.done_chunks += 1
        self.done_units += units
        if computed:
            self.computed_units += units
            self.compute_seconds += seconds
        if not self.enabled:
            return
        rate = self.computed_units / self.compute_seconds if self.compute_seconds else float("nan")
        left = (self.total_units - self.done_units) / rate if rate == rate and rate > 0 else float("nan")
        width = 30
        filled = int(width * self.done_chunks / max(1, self.total_chunks))
        eta = time.strftime("%H:%M:%S", time.gmtime(left)) if left == left else "--:--:--"
        line = (f"[{'#' * filled}{'.' * (width - filled)}] {self.done_chunks}/{self.total_chunks} chunks  "
                f"{rate:,.0f} scenarios/s  left {eta}")
        print(("\r" if self.tty else "") + line, end="" if self.tty else "\n", file=sys.stderr, flush=True)

    def close(self):
        if self.tty:
            print(file=sys.stderr)


def _run_chunk(config: SweepConfig, group: Group, start, stop, param_columns):
    # Every chunk of a group has the same batch shape (the last is padded with
    # copies of its last unit, then trimmed), so the group compiles once.
    size = min(config.chunk, group.units(config.replicates))
    n = stop - start
    units = np.minimum(np.arange(start, start + size), stop - 1)
    point_index, channel_index, replicates = group.unit_indices(units, config.replicates)
    sc, info = sample_scenarios(config, group.topology, group.agents, replicates)
    mechanism, params = build_mechanism(config, group, point_index, replicates)
    params = {**params, **{f"dynamics_{k}": v for k, v in info["dynamics"].items()}}
    channel, keys, channel_columns = build_channel(config, group, channel_index, replicates)
    params = {**params, **channel_columns}
    res = simulate(sc, mechanism, T=config.T, dt=group.dt, method=config.method, tol=config.tol,
                   channel=channel, key=keys)
    res, info, params = jax.tree_util.tree_map(lambda a: np.asarray(a)[:n], (res, info, params))
    replicates = replicates[:n]
    common = dict(label=group.mechanism.label, topology=group.topology.name(), dt=group.dt,
                  replicates=replicates, params=params, param_columns=param_columns, res=res, info=info,
                  with_lost=bool(config.channels))
    runs = tables.run_rows(sweep=config.name, kind=group.mechanism.kind, family=group.topology.family,
                           T=config.T, dtype=config.dtype, **common)
    agents = tables.agent_rows(**common)
    return runs, agents


def _environment():
    versions = {"python": platform.python_version()}
    for package in ("etc-jax", "jax", "jaxlib", "numpy", "pandas", "optax", "matplotlib"):
        try:
            versions[package] = metadata.version(package)
        except metadata.PackageNotFoundError:
            versions[package] = None
    try:
        commit = subprocess.run(["git", "rev-parse", "HEAD"], capture_output=True, text=True,
                                cwd=_PACKAGE_DIR, timeout=5).stdout.strip() or None
    except (OSError, subprocess.SubprocessError):
        commit = None
    return {
        "versions": versions,
        "devices": [str(d) for d in jax.devices()],
        "platform": platform.platform(),
        "processor": platform.processor() or platform.machine(),
        "cpu_count": os.cpu_count(),
        "git_commit": commit,
    }


def run_sweep(config: SweepConfig, out_dir=None, *, resume=True, progress=True, on_chunk=None) -> SweepResult:
    """Run (or resume) `config`; write tables, plots and meta.json to `out_dir`.

    `on_chunk(group, start, stop)` is called after each chunk is written (tests use
    it to simulate a crash).
    """
    out = Path(out_dir) if out_dir is not None else Path("results") / config.name
    chunk_root = out / "chunks"
    if not resume and chunk_root.exists():
        shutil.rmtree(chunk_root)
    digest = config_hash(config)
    chunk_dir = chunk_root / digest
    chunk_dir.mkdir(parents=True, exist_ok=True)
    grid_columns, param_columns = _columns(config)

    groups = plan(config)
    work = [(g, a, b) for g in groups for a, b in chunk_ranges(g.units(config.replicates), config.chunk)]
    bar = _Progress(len(work), sum(g.units(config.replicates) for g in groups), progress)
    started = time.perf_counter()
    reused = 0
    files = []
    with jax.enable_x64(config.dtype == "float64"):
        for i, (group, start, stop) in enumerate(work):
            stem = chunk_dir / f"g{group.index:03d}-c{i:05d}"
            runs_path, agents_path = stem.with_suffix(".runs.csv"), stem.with_suffix(".agents.csv")
            files.append((runs_path, agents_path))
            if runs_path.exists() and agents_path.exists():
                reused += 1
                bar.update(stop - start, 0.0, computed=False)
                continue
            t0 = time.perf_counter()
            runs, agents = _run_chunk(config, group, start, stop, param_columns)
            # agents first: a runs file marks a finished chunk.
            _atomic_csv(agents, agents_path)
            _atomic_csv(runs, runs_path)
            bar.update(stop - start, time.perf_counter() - t0, computed=True)
            if on_chunk is not None:
                on_chunk(group, start, stop)
    bar.close()

    runs = pd.concat([pd.read_csv(r) for r, _ in files], ignore_index=True)
    agents = pd.concat([pd.read_csv(a) for _, a in files], ignore_index=True)
    channel_keys = [c for c in grid_columns if c.startswith("channel_")]
    summary = tables.summarize(runs, grid_columns, config.reference, config.seed, paired_on=channel_keys)
    meta = {
        "config": config.as_dict(),
        "config_file": config.source,
        "config_hash": digest,
        "dtype": config.dtype,
        "scenarios": int(len(runs)),
        "chunks": len(work),
        "chunks_reused": reused,
        "compute_seconds": bar.compute_seconds,
        "scenarios_per_second": bar.computed_units / bar.compute_seconds if bar.compute_seconds else None,
        **_environment(),
    }
    _atomic_csv(runs, out / "runs.csv")
    _atomic_csv(agents, out / "agents.csv")
    _atomic_csv(summary, out / "summary.csv")
    # Channel axes get their own figures (one effect at a time, `plots.channel_figures`).
    plain_grid = [c for c in grid_columns if not c.startswith("channel_")]
    figures = plots.all_figures(runs, agents, plain_grid, config.reference, len(config.dt) > 1, config.seed)
    if config.channels:
        figures.update(plots.channel_figures(runs))
    for name, fig in figures.items():
        _atomic_write(out / name, lambda tmp, fig=fig: fig.savefig(tmp, dpi=100, format="png"))
        plots.plt.close(fig)
    meta["figures"] = sorted(figures)
    meta["wall_seconds"] = time.perf_counter() - started
    _atomic_write(out / "meta.json", lambda tmp: tmp.write_text(json.dumps(meta, indent=2, default=str)))
    return SweepResult(out, runs, agents, summary, meta)
