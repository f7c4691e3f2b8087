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
import json
import os
import shutil
import sys
import time
from pathlib import Path

import jax
import numpy as np
import pandas as pd

from ..simulation import event_log
from ..simulation.simulator import simulate
from . import tables
from .config import CHANNEL_FIELDS, SweepConfig, check_default_gains
from .executor import LocalExecutor
from .outputs import write_figures_and_report
from .plan import (Group, build_channel, build_mechanism, call_key, chunk_ranges, group_chunk, pack_calls, plan,
                   sample_parts)
from .provenance import config_hash, environment, resume_key

__all__ = ["run_sweep", "SweepResult", "SweepInterrupted", "config_hash", "resume_key"]


@dataclasses.dataclass
class SweepResult:
    """What `run_sweep` wrote to `out_dir`, and its tables (pandas) and meta."""

    out_dir: Path
    runs: pd.DataFrame
    agents: pd.DataFrame
    summary: pd.DataFrame
    meta: dict


def _atomic_write(path: Path, write):
    tmp = path.with_name(path.name + f".{os.getpid()}.tmp")
    write(tmp)
    os.replace(tmp, path)


# The sweep's event logs (`keep_events`), a gzip-compressed long table.
EVENTS_FILE = "events.csv.gz"


def _events_path(runs_path: Path) -> Path:
    """A chunk's events file beside its runs file."""
    return runs_path.with_name(runs_path.name.replace(".runs.csv", ".events.csv"))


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
    parts, points = [], []
    for p, (g, start, stop) in enumerate(pieces):
        last = p == len(pieces) - 1
        units = np.minimum(np.arange(start, stop + (padding if last else 0)), stop - 1)
        point_index, channel_index, replicates = g.unit_indices(units, config.replicates)
        parts.append((g.topology, replicates))
        points.append(point_index)
    sc, info = sample_parts(config, parts, group.agents)
    # The pieces' groups share their mechanism block (`call_key`), and a unit's draws
    # depend on its replicate alone: one mechanism for the whole call.
    mechanism, params = build_mechanism(config, group, np.concatenate(points),
                                        np.concatenate([replicates for _, replicates in parts]))
    params = {**params, **{f"dynamics_{k}": v for k, v in info["dynamics"].items()}, **info["switching"]}
    assert len(pieces) == 1 or group.channel is None, "a channel block's chunks run alone (call_key)"
    channel, keys, channel_columns = build_channel(config, group, channel_index, replicates)
    params = {**params, **channel_columns}
    # With `keep_events` every run of the call keeps its log (one program for the
    # call), and the tables keep those of the first `keep_events` replicates.
    res = simulate(sc, mechanism, T=config.T, dt=group.dt, **config.method_arguments(), tol=config.tol,
                   channel=channel, key=keys, events=group.events,
                   max_events_per_step=config.max_events_per_step,
                   record_events=config.event_log_size if config.keep_events else None)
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
    return runs, agents, _event_rows(config, runs, res, param_columns)


# The columns of events.csv.gz that say which run an event belongs to (runs.csv's).
EVENT_RUN_COLUMNS = ("mechanism", "topology", "dt", "events", "replicate")


def _event_rows(config, runs, res, param_columns):
    """The long event table of a piece's first `config.keep_events` replicates
    (None without `keep_events`): the run's columns of runs.csv, then `agent`,
    `time`, `kind` of each event and `dropped` (the run's events past
    `event_log_size`, not kept)."""
    if not config.keep_events:
        return None
    table = event_log.frame(res.event_log)
    ids = [c for c in (*EVENT_RUN_COLUMNS[:2], *param_columns, *EVENT_RUN_COLUMNS[2:]) if c in runs.columns]
    kept = np.flatnonzero(runs["replicate"].to_numpy() < config.keep_events)
    table = table[table["scenario"].isin(kept)]
    head = runs[ids].iloc[table["scenario"].to_numpy()].reset_index(drop=True)
    out = pd.concat([head, table[["agent", "time", "kind"]].reset_index(drop=True)], axis=1)
    out["dropped"] = np.asarray(res.event_log.dropped)[table["scenario"].to_numpy()]
    return out


@dataclasses.dataclass(frozen=True)
class _Chunk:
    """One chunk of a group: units [start, stop), its files under the chunk folder
    (with `keep_events`, also its events file)."""

    group: Group
    start: int
    stop: int
    runs_path: Path
    agents_path: Path
    keeps_events: bool = False

    @property
    def units(self):
        return self.stop - self.start

    @property
    def events_path(self):
        return _events_path(self.runs_path)

    def finished(self):
        return (self.runs_path.exists() and self.agents_path.exists()
                and (not self.keeps_events or self.events_path.exists()))


@dataclasses.dataclass(frozen=True)
class _Calls:
    """The chunks still missing, packed into calls (lists of indices into `pending`),
    and the batch size of each call."""

    pending: list
    calls: list
    sizes: list
    programs: list  # per call: what it compiles (calls of one program compile once)


def _chunks(config: SweepConfig, groups, chunk_dir: Path) -> list[_Chunk]:
    """Every chunk of the sweep, in order. Per group, the configured chunk or fewer
    scenarios where a chunk of that size would not fit the memory budget (large N).
    A chunk's files are named by group and unit range (not by position in the list),
    so that chunks of another size (another memory budget) are never taken for these."""
    out = []
    for g in groups:
        for start, stop in chunk_ranges(g.units(config.replicates), group_chunk(config, g)):
            stem = chunk_dir / f"g{g.index:03d}-u{start:07d}-{stop:07d}"
            out.append(_Chunk(g, start, stop, stem.with_suffix(".runs.csv"), stem.with_suffix(".agents.csv"),
                              keeps_events=bool(config.keep_events)))
    return out


def _pack(config: SweepConfig, groups, pending: list[_Chunk]) -> _Calls:
    """Chunks that share a program run together, in calls of up to a chunk's
    scenarios (`plan.call_key`), each padded to the size of its key's calls, so that
    a key compiles once. That size is the configured chunk (or what fits the memory
    budget), or all the units of the key where they are fewer; the same whatever has
    been finished before a resume."""
    keys = {g.index: call_key(config, g) for g in groups}
    members = {}
    for g in groups:
        if keys[g.index] is not None:
            members.setdefault(keys[g.index], []).append(g)
    limits = {key: min(group_chunk(config, gs[0], units=config.chunk), sum(g.units(config.replicates) for g in gs))
              for key, gs in members.items()}
    calls = pack_calls([keys[c.group.index] for c in pending], [c.units for c in pending], limits)
    sizes, programs = [], []
    for call in calls:
        group = pending[call[0]].group
        key = keys[group.index]
        sizes.append(group_chunk(config, group) if key is None else limits[key])
        # Groups that differ only in dt share the program (the number of steps is an
        # argument of it), except with a channel: its delay buffer has a slot per step.
        programs.append(key[:1] + key[2:] if key is not None  # the call key without dt
                        else (group.topology, group.agents, group.mechanism.label, group.events,
                              None if group.channel is None else (group.channel[0], group.dt)))
    return _Calls(pending, calls, sizes, programs)


def _execute(config: SweepConfig, executor, work: _Calls, param_columns, bar: _Progress, on_chunk):
    """Run the calls on `executor`; write each chunk's files as its call's result arrives."""
    arguments = [(config, [(c.group, c.start, c.stop) for c in (work.pending[i] for i in call)], param_columns,
                  size) for call, size in zip(work.calls, work.sizes)]
    compiled = set()

    def starting(index):
        # The calls of one program share one batch shape: the first compiles.
        if work.programs[index] not in compiled:
            compiled.add(work.programs[index])
            group = work.pending[work.calls[index][0]].group
            bar.compiling(f"{group.mechanism.label} on {group.topology.name()} "
                          f"(N = {group.agents}, dt = {group.dt:g}, {group.events} events)")

    # closing: an interruption here stops the executor's work at once.
    with contextlib.closing(executor.map(_run_call, arguments, on_start=starting)) as results:
        for index, call_tables, seconds in results:
            units = sum(work.pending[i].units for i in work.calls[index])
            for i, (runs, agents, events) in zip(work.calls[index], call_tables):
                chunk = work.pending[i]
                # agents (and events) first: a runs file marks a finished chunk.
                if events is not None:
                    _atomic_csv(events, chunk.events_path)
                _atomic_csv(agents, chunk.agents_path)
                _atomic_csv(runs, chunk.runs_path)
                bar.update(chunk.units, seconds * chunk.units / units, computed=True)
                if on_chunk is not None:
                    on_chunk(chunk.group, chunk.start, chunk.stop)


def _assemble(config: SweepConfig, chunks: list[_Chunk], grid_columns):
    """(runs, agents, summary) from the chunk files, whichever run wrote them."""
    runs = pd.concat([pd.read_csv(c.runs_path) for c in chunks], ignore_index=True)
    agents = pd.concat([pd.read_csv(c.agents_path) for c in chunks], ignore_index=True)
    channel_keys = [c for c in grid_columns if c.startswith("channel_")]
    summary = tables.summarize(runs, grid_columns, config.reference, config.seed, paired_on=channel_keys)
    return runs, agents, summary


def run_sweep(config: SweepConfig, out_dir=None, *, resume=True, progress=True, on_chunk=None,
              executor=None, figures=True) -> SweepResult:
    """Run (or resume) `config`; write tables, plots and meta.json to `out_dir`.

    `executor` runs the chunks still missing (`etc_jax.sweep.executor`: default
    `LocalExecutor()`, this process; `DaskExecutor`, tasks on a Dask cluster).
    Chunk files are written here as results arrive, whichever executor runs.

    `on_chunk(group, start, stop)` is called after each chunk is written (tests use
    it to simulate a crash). `figures=False` writes the tables and meta.json only
    (no figures, no REPORT.md: for callers that report themselves, `etc_jax.score`).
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
    chunks = _chunks(config, groups, chunk_dir)
    started = time.perf_counter()
    reused = [c for c in chunks if c.finished()]
    work = _pack(config, groups, [c for c in chunks if not c.finished()])
    bar = _Progress(config.name, len(chunks), sum(g.units(config.replicates) for g in groups), progress)
    bar.start(len(reused))
    for chunk in reused:
        bar.update(chunk.units, 0.0, computed=False)
    executor = LocalExecutor() if executor is None else executor
    try:
        _execute(config, executor, work, param_columns, bar, on_chunk)
    except KeyboardInterrupt:
        bar.close()
        raise SweepInterrupted(sum(c.finished() for c in chunks), len(chunks), chunk_dir) from None
    bar.close()

    runs, agents, summary = _assemble(config, chunks, grid_columns)
    # meta.json holds what the numbers are of, the same at every rerun (a committed
    # reference stays unchanged); run.json, which git ignores, how this run went.
    from ..core.version import __version__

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
        "chunks": len(chunks),
        "chunks_reused": len(reused),
        "calls": len(work.calls),
        "executor": executor.describe(),
        "compute_seconds": bar.compute_seconds,
        "scenarios_per_second": bar.rate(),
        **environment(),
    }
    _atomic_csv(runs, out / "runs.csv")
    _atomic_csv(agents, out / "agents.csv")
    _atomic_csv(summary, out / "summary.csv")
    if config.keep_events:
        events = pd.concat([pd.read_csv(c.events_path) for c in chunks], ignore_index=True)
        _atomic_write(out / EVENTS_FILE, lambda tmp: events.to_csv(tmp, index=False, compression="gzip"))
    run["tables_seconds"] = time.perf_counter() - started
    meta["figures"] = write_figures_and_report(out, runs, agents, summary, meta) if figures else []
    run["wall_seconds"] = time.perf_counter() - started
    _atomic_write(out / "meta.json", lambda tmp: tmp.write_text(json.dumps(meta, indent=2, default=str)))
    _atomic_write(out / "run.json", lambda tmp: tmp.write_text(json.dumps(run, indent=2, default=str)))
    meta = {**meta, **run}
    return SweepResult(out, runs, agents, summary, meta)
