"""REPORT.md of a scorecard: the battery, the protocol as run, a verdict per case in words."""

from __future__ import annotations

import math

import pandas as pd


from .metrics import MARGIN_SHARE, METRICS
from .protocol import builtin_kinds
from .scorecard import GOOD_SHARE

__all__ = ["score_report"]


def _markdown(frame: pd.DataFrame) -> str:
    """A markdown table (floats to 3 significant digits)."""
    def cell(v):
        if isinstance(v, float):
            return "--" if not math.isfinite(v) else f"{v:.3g}"
        return str(v)

    head = "| " + " | ".join(map(str, frame.columns)) + " |"
    rule = "|" + "|".join("---" for _ in frame.columns) + "|"
    body = ["| " + " | ".join(cell(v) for v in row) + " |" for row in frame.itertuples(index=False)]
    return "\n".join([head, rule, *body])


def _pct(x):
    return "--" if not math.isfinite(x) else f"{100 * x:.0f} %"


def _num(x, unit=""):
    return "--" if not math.isfinite(x) else f"{x:.3g}{unit}"


def _verdict(case, part: pd.DataFrame) -> str:
    """One paragraph on a case: who settles, who broadcasts least among those, who fails."""
    wide = part.pivot_table(index="mechanism", columns="metric", values="value", aggfunc="first")
    settled = wide["settled_share"]
    good = wide[settled >= GOOD_SHARE]
    words = [f"**{case.name}** ({case.description}; {case.events} events, T = {case.T:g} s):"]
    if len(good):
        best = good["broadcast_rate_median"].dropna().sort_values()
        words.append(f"{len(good)} of {len(wide)} rules settle in at least {_pct(GOOD_SHARE)} of the runs")
        if len(best):
            words[-1] += (f"; the fewest broadcasts among them: {best.index[0]} "
                          f"({_num(best.iloc[0])} per agent per second)")
            if len(best) > 1:
                words[-1] += f", then {best.index[1]} ({_num(best.iloc[1])})"
        words[-1] += "."
    else:
        words.append(f"no rule settles in {_pct(GOOD_SHARE)} of the runs "
                     f"(best: {settled.idxmax()}, {_pct(settled.max())}).")
    poor = settled[settled < GOOD_SHARE].sort_values()
    if len(poor):
        words.append("Below that: " + ", ".join(f"{m} {_pct(s)}" for m, s in poor.items()) + ".")
    diverged = wide["diverged_share"][wide["diverged_share"] > 0]
    if len(diverged):
        step = wide["diverged_step_share"]
        words.append("Diverged runs: " + ", ".join(
            f"{m} {_pct(s)}" + (f" ({_pct(step[m])} of the runs with cause 'step')" if step[m] > 0 else "")
            for m, s in diverged.items()) + ".")
        if (step > 0).any():
            words.append("A divergence with cause 'step' is the integrator's (its step did not resolve the "
                         "dynamics), not the rule's: a smaller dt or method = \"dopri5\" would tell.")
    zeno = wide["zeno_share"][wide["zeno_share"] > 0]
    if len(zeno):
        words.append("Zeno-flagged runs: " + ", ".join(f"{m} {_pct(s)}" for m, s in zeno.items()) + ".")
    for metric in ("delay_margin", "dropout_margin"):
        if metric in wide:
            field = metric.split("_")[0]
            words.append(f"{field.capitalize()} margin (largest tested {field} with settled share >= "
                         f"{_pct(MARGIN_SHARE)}; 0: none): "
                         + ", ".join(f"{m} {_num(v)}" for m, v in wide[metric].sort_values(ascending=False).items())
                         + ".")
    return " ".join(words)


def score_report(battery, scorecard: pd.DataFrame, board: pd.DataFrame, meta: dict) -> str:
    mode = meta["mode"]
    lines = [f"# ETC-Bench scorecard: battery {battery.name} (version {battery.version}, hash {battery.hash})", ""]
    if meta["quick"]:
        lines += ["**Quick run** (`--quick`): the battery's cases with fewer replicates "
                  "(each case's `quick_replicates`); intervals are wide.", ""]
    if getattr(battery, "partial", False):
        lines += [f"**Part of the battery only**: cases {', '.join(c.name for c in battery.cases)}.", ""]
    builtin = builtin_kinds()
    present = {m["kind"] for m in meta["mechanisms"]} | set(board["mechanism"])
    missing = [kind for kind in builtin if kind not in present]
    if missing:
        lines += [f"**Not every built-in rule is on this scorecard**: {len(builtin) - len(missing)} of "
                  f"{len(builtin)}; missing: {', '.join(missing)}.", ""]
    protocol = ("each rule at its given parameters" if not meta["tune"] else
                "each rule at the value of its trade-off parameter chosen per case on tuning replicates "
                f"(fewest broadcasts with a settled share >= {_pct(meta['tune_share'])}), then scored on fresh "
                "replicates (another seed); rules without a declared trade-off at their given parameters")
    lines += [f"Mode: {mode}; protocol: {protocol}.", "",
              f"Command: `{meta['command']}`", "",
              "## Leaderboard", "",
              "Rank by the mean cell score over the cases (docs/benchmark.md, \"Score and rank\"); "
              "broadcast_rate_median: the median over cases of each case's median broadcasts per agent "
              "per second (settled, unflagged runs); margins: largest tested delay (s) and dropout with a "
              f"settled share >= {_pct(MARGIN_SHARE)} (0: not even the smallest).", ""]
    lines += [_markdown(board), ""]
    lines += ["## Cases", ""]
    for case in battery.cases:
        part = scorecard[scorecard["case"] == case.name]
        if len(part):
            lines += [_verdict(case, part), ""]
    if meta["tune"]:
        lines += ["## Tuning", "", "Chosen trade-off value per rule and case (tuning seed, then fresh scored seed):", ""]
        rows = []
        for item in meta["tuning"]:
            t = item["tuning"]
            if not t or not t.get("parameter"):
                rows.append((item["mechanism"], item["case"], "--", "no trade-off declared"))
                continue
            chosen = "none qualified" if t["chosen"] is None else f"{t['parameter']} = {t['chosen']:g}"
            rows.append((item["mechanism"], item["case"], chosen, f"seeds {t['seed']} -> {t['scored_seed']}"))
        lines += [_markdown(pd.DataFrame(rows, columns=["mechanism", "case", "chosen", "replicates"])),
                  ""]
    lines += ["## Metrics", ""] + [f"- `{name}`: {text}" for name, text in METRICS.items()] + [""]
    lines += ["## Meta", "", f"- battery: {battery.name}, version {battery.version}, hash {battery.hash}",
              f"- cases: {len(battery.cases)}; rules: {len(board)}; scored runs: {meta['runs']}",
              ("- wall seconds: none measured; rebuilt with --reuse from the runs of earlier scores"
               if meta.get("reused") else
               f"- wall seconds: {meta['wall_seconds']:.0f} ({meta['workers'] or 1} "
               f"worker{'s' if (meta['workers'] or 1) > 1 else ''}, {meta['cpu_count']} cores); seconds per rule: "
               + ", ".join(f"{m} {s:.0f}" for m, s in meta["seconds_per_rule"].items())),
              f"- etc-jax commit: {meta['git_commit']}" + (" (modified)" if meta.get("git_modified") else ""), ""]
    return "\n".join(lines)


