"""Score rules on a battery: every case through the protocol, then the outputs.

`score(entries, battery, out)` writes into `out`: scorecard.csv (long format),
leaderboard.csv, scorecard.png/.svg, REPORT.md and meta.json; the sweeps it ran
are kept under ``out/chunks/`` (ignored by git), so that an interrupted run resumes.
A rule's scorecard does not depend on the rules scored beside it; its cell scores
and rank do (they compare broadcasts with the fewest of the rules scored together).
"""

from __future__ import annotations

import json
import os
import re
import time
from pathlib import Path

import jax
import pandas as pd

from ..sweep.provenance import environment as run_environment
from .battery import Battery
from .figure import scorecard_figure
from .protocol import TUNE_SHARE, Entry, score_case
from .report import score_report
from .scorecard import cell_scores, leaderboard, scorecard_rows

__all__ = ["score", "ScoreResult", "read_scorecard"]


class ScoreResult:
    """What `score` wrote to `out`: the scorecard and leaderboard (pandas) and meta."""

    def __init__(self, out, scorecard, board, meta):
        self.out, self.scorecard, self.leaderboard, self.meta = out, scorecard, board, meta


def _folder(label: str) -> str:
    return re.sub(r"[^A-Za-z0-9_.=,+-]", "_", label)


def read_scorecard(folder) -> tuple[pd.DataFrame, dict] | None:
    """(scorecard, meta) of a finished score folder, or None where it has none."""
    folder = Path(folder)
    if not (folder / "scorecard.csv").is_file() or not (folder / "meta.json").is_file():
        return None
    return pd.read_csv(folder / "scorecard.csv", keep_default_na=True), json.loads((folder / "meta.json").read_text())


def score(entries: list[Entry], battery: Battery, out, *, quick=False, tune=False, executor=None, workers=None,
          against=None, progress=True, command="", reuse=False) -> ScoreResult:
    """Score `entries` on every case of `battery` into folder `out` (module docstring).

    `against`: a (scorecard, meta) of earlier rules (`read_scorecard`) on the same
    battery hash and mode, whose rows join this scorecard (rules of the same label
    are replaced by this run's). `reuse`: take the runs of earlier sweeps of the same
    configs in `out` whatever package made them (`protocol._sweep`)."""
    labels = [e.label for e in entries]
    if len(set(labels)) != len(labels):
        raise ValueError(f"two rules are labelled alike ({labels}); label them apart in a config file")
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    started = time.perf_counter()
    results, tuning, seconds = [], [], {}
    for entry in entries:
        t0 = time.perf_counter()
        for case in battery.cases:
            if progress:
                print(f"score: {entry.label} on {case.name}", flush=True)
            res = score_case(entry, case, work=out / "chunks" / _folder(entry.label) / case.name, quick=quick,
                             tune=tune, executor=executor, progress=False, reuse=reuse)
            results.append(res)
            # Each case compiles its own programs, and a process keeps every compiled
            # program (its machine code in memory maps of its own) until the caches
            # are cleared: the whole battery for every rule, in one process, reached
            # the kernel's limit of maps per process (vm.max_map_count, 65530) and
            # crashed inside LLVM. Cases share no program, so clearing costs nothing.
            jax.clear_caches()
            if tune:
                tuning.append({"mechanism": entry.label, "case": case.name, "tuning": res.tuning})
        seconds[entry.label] = time.perf_counter() - t0
    card = scorecard_rows(results)
    if against is not None:
        earlier, _ = against
        card = pd.concat([earlier[~earlier["mechanism"].isin(labels)], card], ignore_index=True)
    board = leaderboard(card)
    mode = ("quick" if quick else "full") + (", tuned" if tune else ", given parameters")
    environment = run_environment()
    meta = {"battery": battery.name, "battery_version": battery.version, "battery_hash": battery.hash,
            "battery_partial": battery.partial,
            "mode": mode, "quick": quick, "tune": tune, "tune_share": TUNE_SHARE,
            "mechanisms": [{"label": e.label, "kind": e.kind, "parameters": dict(e.parameters)} for e in entries],
            "cases": [{"name": c.name, "replicates": c.scored_replicates(quick), "T": c.T, "events": c.events,
                       "seed": c.seed, "tuning_seed": c.tuning_seed, "tuning_replicates": c.tuning_count(quick)}
                      for c in battery.cases],
            "runs": int(sum(len(r.runs) for r in results)), "tuning": tuning, "seconds_per_rule": seconds,
            "workers": workers, "cpu_count": os.cpu_count(), "command": command, "reused": reuse,
            "git_commit": environment["git_commit"], "git_modified": environment["git_modified"],
            "versions": environment["versions"]}
    card.to_csv(out / "scorecard.csv", index=False)
    board.to_csv(out / "leaderboard.csv", index=False)
    scores = cell_scores(card)
    settled = card[card["metric"] == "settled_share"].pivot_table(index="mechanism", columns="case", values="value",
                                                                  aggfunc="first")
    cases = [c.name for c in battery.cases if c.name in scores.columns]
    title = (f"ETC-Bench battery {battery.name} (hash {battery.hash}), {mode}\n"
             "colour: cell score; text: settled share")
    meta["figures"] = scorecard_figure(scores[cases], settled[cases], list(board["mechanism"]), title, out)
    meta["wall_seconds"] = time.perf_counter() - started
    (out / "REPORT.md").write_text(score_report(battery, card, board, meta))
    (out / "meta.json").write_text(json.dumps(meta, indent=2, default=str))
    return ScoreResult(out, card, board, meta)
