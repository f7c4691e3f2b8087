"""Running a sweep: chunks, resume, tables, plots, metadata.

Each finished chunk is written atomically (a temporary file, then `os.replace`)
under ``<out>/chunks/<hash>/``, named by its group and unit range, where the hash
covers the config as run (with command-line overrides), the chunk size, the
source of etc_jax itself and the source file of every plugin the config names by
import path. A group's chunk is the configured one, or fewer scenarios where that
many of its size would not fit the memory budget (`plan.group_chunk`). A rerun
skips finished chunks; a changed config or code gets a new hash and never mixes
with old chunks. The final tables are always assembled from the chunk files, so
an interrupted and resumed sweep gives the same tables as an uninterrupted one.
"""

from __future__ import annotations

import contextlib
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

from .. import plugins, sharding
from ..simulator import simulate
from . import tables
from .config import CHANNEL_FIELDS, SweepConfig, check_default_gains
from .executor import LocalExecutor
from .outputs import write_figures_and_report
from .plan import (build_channel, call_key, chunk_ranges, group_chunk, mechanism_parameters, pack_calls, plan,
                   sample_parts)

__all__ = ["run_sweep", "SweepResult", "SweepInterrupted", "config_hash", "resume_key"]

_PACKAGE_DIR = Path(__file__).resolve().parents[1]


@dataclasses.dataclass
class SweepResult:
    """What `run_sweep` wrote to `out_dir`, and its tables (pandas) and meta."""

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
    """The config's own hash: of the config as run, alone (REPORT.md and meta.json
    give it). The same on every machine and at every commit; what else a sweep's
    numbers depend on is in `resume_key`."""
    text = json.dumps({"config": config.as_dict()}, sort_keys=True)
    return hashlib.sha256(text.encode()).hexdigest()[:16]


def resume_key(config: SweepConfig) -> str:
    """The name of the folder of a sweep's chunk files, under which a rerun resumes:
    covers the config as run, the package's source, every plugin's source file and
    the settings that choose how this process compiles a workload
    (`etc_jax.sharding.execution_settings`: whether XLA:CPU compiles loops as one
    kernel, `etc_jax.use_loop_kernels`, and the budgets that set each workload's
    share), under which located runs and some grid runs round differently, so that
    a resumed sweep never mixes chunks of two sources or settings."""
    content = {"config": config.as_dict(), "source": _source_digest(),
               "execution": sharding.execution_settings()}
    plugin_digests = _plugin_digests(config)
    if plugin_digests:  # absent otherwise, so that configs without plugins keep their key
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
    for name, draw in config.dynamics_drawn.items():
        params.append(f"dynamics_{name}")
        leader = f"leader_{name}"
        if draw.per_agent and leader not in config.dynamics_fixed and leader not in config.dynamics_drawn:
            params.append(f"dynamics_{leader}")  # drawn with the followers' values (agent 0)
    if config.channels:
        # Channel values are summary keys unless some block draws them per replicate.
        drawn = {name for spec in config.channels for name in spec.drawn}
        grid.extend(f"channel_{name}" for name in CHANNEL_FIELDS if name not in drawn)
        params.extend(f"channel_{name}" for name in CHANNEL_FIELDS)
    switching = {t.switching[:2] if t.switching else None for t in config.topologies}
    if switching != {None}:
        # Empty (NaN) for a fixed graph; summary keys when they vary between blocks.
        params.extend(SWITCHING_COLUMNS)
        if len(switching) > 1:
            grid.extend(SWITCHING_COLUMNS)
    return list(dict.fromkeys(grid)), list(dict.fromkeys(params))


# The columns of a switching topology (README, "Switching topologies").
SWITCHING_COLUMNS = ("switching_graphs", "switching_dwell")


class SweepInterrupted(KeyboardInterrupt):
    """Ctrl-C during a sweep: the finished chunks are kept, and rerunning resumes."""

    def __init__(self, kept, total, chunk_dir):
        super().__init__(f"{kept} of {total} chunks kept in {chunk_dir}")
        self.kept, self.total, self.chunk_dir = kept, total, chunk_dir


def _clock(seconds):
    return time.strftime("%H:%M:%S", time.gmtime(seconds)) if seconds == seconds else "--:--:--"


class _Progress:
    """Progress on stderr: what is being compiled, chunks done and reused, the
    scenario rate of the chunks computed so far, and the time left.

    On a terminal one line is rewritten; otherwise (a log file) one line per chunk.
    The rate counts computed chunks only, compile included, so it is unknown until
    the first chunk finishes (then "rate --", never nan).
    """

    def __init__(self, name, total_chunks, total_units, enabled):
        self.name = name
        self.total_chunks, self.total_units = total_chunks, total_units
        self.enabled = enabled
        self.done_chunks = self.done_units = 0
        self.reused_chunks = 0
        self.computed_units = 0
        self.compute_seconds = 0.0
        self.tty = enabled and sys.stderr.isatty()
        self.open_line = False

    def _print(self, line, final=False):
        if not self.enabled:
            return
        if self.tty:
            print("\r" + line.ljust(100), end="\n" if final else "", file=sys.stderr, flush=True)
            self.open_line = not final
        else:
            print(line, file=sys.stderr, flush=True)

    def start(self, reusable):
        self._print(f"{self.name}: {self.total_chunks} chunks of {self.total_units} scenarios"
                    + (f", {reusable} already finished (reused)" if reusable else ""), final=True)

    def compiling(self, what):
        self._print(f"{self._status()}  compiling {what} ...")

    def update(self, units, seconds, computed):
        self.done_chunks += 1
        self.done_units += units
        if computed:
            self.computed_units += units
            self.compute_seconds += seconds
        else:
            self.reused_chunks += 1
        self._print(self._status())

    def rate(self):
        return self.computed_units / self.compute_seconds if self.compute_seconds > 0 else None

    def _status(self):
        width = 30
        filled = int(width * self.done_chunks / max(1, self.total_chunks))
        rate = self.rate()
        left = (self.total_units - self.done_units) / rate if rate else float("nan")
        if self.done_units == self.total_units:
            left = 0.0
        return (f"[{'#' * filled}{'.' * (width - filled)}] {self.done_chunks}/{self.total_chunks} chunks"
                f" ({self.reused_chunks} reused)  "
                + (f"{rate:,.0f} scenarios/s" if rate else "rate --")
                + f"  left {_clock(left)}")

    def close(self):
        if self.open_line:
            print(file=sys.stderr, flush=True)
            self.open_line = False


def _run_call(config: SweepConfig, pieces, param_columns, size):
    """The (runs, agents) tables of each chunk of a call: `pieces` the chunks'
    (group, start unit, stop unit), computed as one batch of `size` scenarios (the
    call's, chosen by the runner). Runs wherever the executor puts it (this process
    or a Dask worker), so it sets the dtype itself."""
    with jax.enable_x64(config.dtype == "float64"):
        return _call_tables(config, pieces, param_columns, size)


def _call_tables(config: SweepConfig, pieces, param_columns, size):
    # Every call of a kind has the same batch shape (the last chunk is padded with
    # copies of its last unit, then trimmed), so the kind compiles once. `size`
    # comes from the runner, not from this process's memory budget, which may
    # differ on a Dask worker.
    group = pieces[0][0]
    counts = [stop - start for _, start, stop in pieces]
    padding = size - sum(counts)
    parts, params = [], []
    for p, (g, start, stop) in enumerate(pieces):
        last = p == len(pieces) - 1
        units = np.minimum(np.arange(start, stop + (padding if last else 0)), stop - 1)
        point_index, channel_index, replicates = g.unit_indices(units, config.replicates)
        parts.append((g.topology, replicates))
        params.append(mechanism_parameters(config, g, point_index, replicates))
    sc, info = sample_parts(config, parts, group.agents)
    params = {name: np.concatenate([pp[name] for pp in params]) for name in params[0]}
    mechanism = group.mechanism.cls(**group.mechanism.fixed, **params)
    params = {**params, **{f"dynamics_{k}": v for k, v in info["dynamics"].items()}, **info["switching"]}
    assert len(pieces) == 1 or group.channel is None, "a channel block's chunks run alone (call_key)"
    channel, keys, channel_columns = build_channel(config, group, channel_index, replicates)
    params = {**params, **channel_columns}
    res = simulate(sc, mechanism, T=config.T, dt=group.dt, **config.method_arguments(), tol=config.tol,
                   channel=channel, key=keys, events=group.events,
                   max_events_per_step=config.max_events_per_step)
    tables_of = []
    offset = 0
    for (g, start, stop), n, (_, replicates) in zip(pieces, counts, parts):
        rows = slice(offset, offset + n)
        offset += len(replicates)
        piece = jax.tree_util.tree_map(lambda a: np.asarray(a)[rows], (res, info, params))
        tables_of.append(_piece_tables(config, g, replicates[:n], *piece, param_columns))
    return tables_of


def _piece_tables(config, group, replicates, res, info, params, param_columns):
    common = dict(label=group.mechanism.label, topology=group.topology.name(), dt=group.dt,
                  events=group.events, replicates=replicates, params=params, param_columns=param_columns, res=res,
                  info=info, with_lost=bool(config.channels))
    runs = tables.run_rows(sweep=config.name, kind=group.mechanism.kind, family=group.topology.family,
                           T=config.T, dtype=config.dtype, **common)
    agents = tables.agent_rows(**common)
    return runs, agents


def _environment():
    """What this run ran on: run.json's, never a committed file's (it changes with
    the machine, the installed versions and the commit)."""
    versions = {"python": platform.python_version()}
    for package in ("etc-jax", "jax", "jaxlib", "numpy", "pandas", "optax", "matplotlib"):
        try:
            versions[package] = metadata.version(package)
        except metadata.PackageNotFoundError:
            versions[package] = None
    commit, modified = git_state(_PACKAGE_DIR)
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


def source_version() -> str:
    """The package's version, and where it runs from a git checkout, `git describe`
    of it (`0.1.0 (git <commit>-dirty)`: the commit, and -dirty where tracked
    files differ from it)."""
    from .. import __version__

    try:
        described = subprocess.run(["git", "describe", "--always", "--dirty", "--tags"], capture_output=True,
                                   text=True, cwd=_PACKAGE_DIR, timeout=5)
    except (OSError, subprocess.SubprocessError):
        return __version__
    text = described.stdout.strip()
    return f"{__version__} (git {text})" if described.returncode == 0 and text else __version__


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


def run_sweep(config: SweepConfig, out_dir=None, *, resume=True, progress=True, on_chunk=None,
              executor=None) -> SweepResult:
    """Run (or resume) `config`; write tables, plots and meta.json to `out_dir`.

    `executor` runs the chunks still missing (`etc_jax.sweep.executor`: default
    `LocalExecutor()`, this process; `DaskExecutor`, tasks on a Dask cluster).
    Chunk files are written here as results arrive, whichever executor runs.

    `on_chunk(group, start, stop)` is called after each chunk is written (tests use
    it to simulate a crash).
    """
    check_default_gains(config)  # a ConfigError before any chunk (see there)
    out = Path(out_dir) if out_dir is not None else Path("results") / config.name
    chunk_root = out / "chunks"
    if not resume and chunk_root.exists():
        shutil.rmtree(chunk_root)
    chunk_dir = chunk_root / resume_key(config)
    chunk_dir.mkdir(parents=True, exist_ok=True)
    grid_columns, param_columns = _columns(config)

    groups = plan(config)
    # Per group, the configured chunk or fewer scenarios where a chunk of that size
    # would not fit the memory budget (large N).
    chunks = {g.index: group_chunk(config, g) for g in groups}
    work = [(g, a, b) for g in groups for a, b in chunk_ranges(g.units(config.replicates), chunks[g.index])]
    bar = _Progress(config.name, len(work), sum(g.units(config.replicates) for g in groups), progress)
    started = time.perf_counter()
    files, pending, reused_sizes = [], [], []
    for group, start, stop in work:
        # Named by group and unit range (not by position in the work list), so that
        # chunks of another size (another memory budget) are never taken for these.
        stem = chunk_dir / f"g{group.index:03d}-u{start:07d}-{stop:07d}"
        runs_path, agents_path = stem.with_suffix(".runs.csv"), stem.with_suffix(".agents.csv")
        files.append((runs_path, agents_path))
        if runs_path.exists() and agents_path.exists():
            reused_sizes.append(stop - start)
        else:
            pending.append((group, start, stop, runs_path, agents_path))
    reused = len(reused_sizes)
    bar.start(reused)
    for size in reused_sizes:
        bar.update(size, 0.0, computed=False)
    executor = LocalExecutor() if executor is None else executor
    # Chunks that share a program run together, in calls of up to a chunk's
    # scenarios (`plan.call_key`), each padded to the size of its key's calls, so
    # that a key compiles once. That size is the configured chunk (or what fits
    # the memory budget), or all the units of the key where they are fewer; the
    # same whatever has been finished before a resume.
    keys = {g.index: call_key(config, g) for g in groups}
    members = {}
    for g in groups:
        if keys[g.index] is not None:
            members.setdefault(keys[g.index], []).append(g)
    limits = {key: min(group_chunk(config, gs[0], units=config.chunk), sum(g.units(config.replicates) for g in gs))
              for key, gs in members.items()}
    calls = pack_calls([keys[group.index] for group, *_ in pending],
                       [stop - start for _, start, stop, _, _ in pending], limits)

    def call_size(call):
        group = pending[call[0]][0]
        key = keys[group.index]
        return chunks[group.index] if key is None else limits[key]

    arguments = [(config, [pending[i][:3] for i in call], param_columns, call_size(call)) for call in calls]
    compiled = set()

    def starting(index):
        group = pending[calls[index][0]][0]
        # The calls of one key (or a group's chunks) share one batch shape: the
        # first compiles. Groups that differ only in dt share the program (the number
        # of steps is an argument of it), except with a channel: its delay buffer has
        # a slot per step.
        key = keys[group.index]
        program = (key[:1] + key[2:] if key is not None  # the call key without dt
                   else (group.topology, group.agents, group.mechanism.label, group.events,
                         None if group.channel is None else (group.channel[0], group.dt)))
        if program not in compiled:
            compiled.add(program)
            bar.compiling(f"{group.mechanism.label} on {group.topology.name()} "
                          f"(N = {group.agents}, dt = {group.dt:g}, {group.events} events)")

    try:
        # closing: an interruption here stops the executor's work at once.
        with contextlib.closing(executor.map(_run_call, arguments, on_start=starting)) as results:
            for index, call_tables, seconds in results:
                units = sum(pending[i][2] - pending[i][1] for i in calls[index])
                for i, (runs, agents) in zip(calls[index], call_tables):
                    group, start, stop, runs_path, agents_path = pending[i]
                    # agents first: a runs file marks a finished chunk.
                    _atomic_csv(agents, agents_path)
                    _atomic_csv(runs, runs_path)
                    bar.update(stop - start, seconds * (stop - start) / units, computed=True)
                    if on_chunk is not None:
                        on_chunk(group, start, stop)
    except KeyboardInterrupt:
        bar.close()
        kept = sum(r.exists() and a.exists() for r, a in files)
        raise SweepInterrupted(kept, len(work), chunk_dir) from None
    bar.close()

    runs = pd.concat([pd.read_csv(r) for r, _ in files], ignore_index=True)
    agents = pd.concat([pd.read_csv(a) for _, a in files], ignore_index=True)
    channel_keys = [c for c in grid_columns if c.startswith("channel_")]
    summary = tables.summarize(runs, grid_columns, config.reference, config.seed, paired_on=channel_keys)
    # meta.json holds what the numbers are of, the same at every rerun (a committed
    # reference stays unchanged); run.json, which git ignores, how this run went.
    from .. import __version__

    meta = {
        "config": config.as_dict(),
        "config_file": config.source,
        "config_hash": config_hash(config),
        "source_version": __version__,
        "dtype": config.dtype,
        "scenarios": int(len(runs)),
    }
    run = {
        "resume_key": chunk_dir.name,
        "chunks": len(work),
        "chunks_reused": reused,
        "calls": len(calls),
        "executor": executor.describe(),
        "compute_seconds": bar.compute_seconds,
        "scenarios_per_second": bar.rate(),
        **_environment(),
    }
    _atomic_csv(runs, out / "runs.csv")
    _atomic_csv(agents, out / "agents.csv")
    _atomic_csv(summary, out / "summary.csv")
    run["tables_seconds"] = time.perf_counter() - started
    meta["figures"] = write_figures_and_report(out, runs, agents, summary, meta)
    run["wall_seconds"] = time.perf_counter() - started
    _atomic_write(out / "meta.json", lambda tmp: tmp.write_text(json.dumps(meta, indent=2, default=str)))
    _atomic_write(out / "run.json", lambda tmp: tmp.write_text(json.dumps(run, indent=2, default=str)))
    meta = {**meta, **run}
    return SweepResult(out, runs, agents, summary, meta)
