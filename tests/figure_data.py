"""What a sweep's figures draw, checked against its tables.

The figures are matplotlib objects before they are files: these checks read the
drawn data back (line data, error bars, markers, bands, reference lines) and
compare them with what the tables say each figure shows (README, "Sweep
outputs"), computed here from summary.csv, agents.csv and runs.csv. Nothing here
computes a figure's numbers the way `etc_jax.sweep.plots` does: the expected
values come from the documented definitions (e.g. agent 1's median broadcasts
over the runs that did not diverge, a curve cut where more than half of a
point's runs diverged).
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pandas as pd
from matplotlib.colors import to_rgba

import summary_reference as S
from etc_jax.sweep import labels

MAJORITY = 0.5  # README: a point where more than half of the runs diverged gets no count
BLOCK = ["topology", "agents", "dt", "events"]


def _same(a, b, what="drawn data"):
    a, b = np.asarray(a, float), np.asarray(b, float)
    ok = a.shape == b.shape
    if ok:
        with np.errstate(invalid="ignore"):
            ok = bool(np.all((np.isnan(a) & np.isnan(b)) | (a == b) | (np.abs(a - b) <= 1e-12 * (1 + np.abs(b)))))
    assert ok, f"{what}: drawn {a.tolist()[:8]}, the tables say {b.tolist()[:8]}"


def _colour(artist):
    return to_rgba(artist.get_color())


def _points(ax):
    """(x, y) of the points the axes' error bars are drawn at (one point each)."""
    out = []
    for container in ax.containers:
        line = container.lines[0]
        assert len(line.get_xdata()) == 1
        out.append((float(line.get_xdata()[0]), float(line.get_ydata()[0])))
    return sorted(out)


def _sorted_points(pairs):
    return sorted((float(x), float(y)) for x, y in pairs)


def sweep_tables(out: Path):
    out = Path(out)
    meta = json.loads((out / "meta.json").read_text())
    read = {name: pd.read_csv(out / f"{name}.csv") for name in ("runs", "agents", "summary")}
    return read["runs"], read["agents"], read["summary"], meta


def grid_columns(meta):
    """The grid parameters named in the config, in order (the curves' x axes)."""
    return list(dict.fromkeys(name for m in meta["config"]["mechanisms"] for name in m["grid"]))


# -- the trade-off figure (one per block) ------------------------------------------------------


def check_tradeoff(fig, block: pd.DataFrame):
    """Left: every row with a median over non-diverged runs at (settled rate, that
    median), with its Wilson and bootstrap intervals; right: every row with settled
    runs at (median settling time, median broadcasts of settled runs)."""
    left, right = fig.axes[:2]
    shown = block[np.isfinite(block["triggers_ok_median"])]
    assert _points(left) == _sorted_points(zip(shown["settled_rate"], shown["triggers_ok_median"]))
    bars = {}
    for container in left.containers:
        line, _, (xbar, ybar) = container.lines
        bars[(float(line.get_xdata()[0]), float(line.get_ydata()[0]))] = (xbar.get_segments()[0],
                                                                          ybar.get_segments()[0])
    for row in shown.itertuples():
        x, y = row.settled_rate, row.triggers_ok_median
        xseg, yseg = bars[(x, y)]
        _same([xseg[0][0], xseg[1][0]], [min(row.settled_rate_low, x), max(row.settled_rate_high, x)])
        _same([yseg[0][1], yseg[1][1]], [min(row.triggers_ok_ci_low, y), max(row.triggers_ok_ci_high, y)])
    settled = block[(block["settled_count"] > 0) & np.isfinite(block["settling_time_median"])]
    assert _points(right) == _sorted_points(zip(settled["settling_time_median"],
                                                            settled["triggers_settled_median"]))
    # Every label sits on a drawn point.
    for ax, points in ((left, _points(left)), (right, _points(right))):
        for text in ax.texts:
            assert tuple(float(v) for v in text.xy) in points, text.get_text()


# -- curves against a grid parameter ------------------------------------------------------------


def _panels(fig):
    """{title: (top axes, bottom axes)}: a panel's rates are the axes below its top one."""
    by_place = {}
    for ax in fig.axes:
        spec = ax.get_subplotspec()
        if spec is not None and ax.axison:
            by_place[(spec.rowspan.start, spec.colspan.start)] = ax
    out = {}
    for (r, c), ax in by_place.items():
        if ax.get_title():
            out[ax.get_title()] = (ax, by_place[(r + 1, c)])
    return out


def expected_curves(table, x, grid, column):
    """{curve name: rows sorted by x} for the rows that have `x`, by mechanism and the
    other grid columns (README: one curve per mechanism and grid value)."""
    rows = table[table[x].notna()]
    others = [c for c in grid if c != x and c in table]
    out = {}
    for _, row in rows.iterrows():
        extra = " ".join(f"{c}={row[c]:g}" for c in others if pd.notna(row[c]))
        out.setdefault(f"{row['mechanism']} {extra}".strip(), []).append(row)
    return {name: pd.DataFrame(r).sort_values(x) for name, r in out.items()}


def check_curves(fig, table, x, grid, column, title_of):
    """Each panel (one per block, `title_of(block values)` its title): every curve's
    line is the median `column` against x, cut (NaN) where more than half the runs
    diverged; its band the bootstrap interval there; filled markers where at least
    half settled, hollow where fewer did; below, the settled and diverged rates;
    mechanisms without x as horizontal lines at their median."""
    panels = _panels(fig)
    keys = [k for k in BLOCK if k in table and k != x]
    seen = 0
    for values, block in table.groupby(keys, sort=False):
        values = dict(zip(keys, values if isinstance(values, tuple) else (values,)))
        top, bottom = panels[title_of(values)]
        seen += 1
        lines = {line.get_label(): line for line in top.get_lines()}
        for name, rows in expected_curves(block, x, grid, column).items():
            # A curve none of whose points settles is grey and says so (issue 37).
            never = bool((rows["settled_rate"] == 0).all())
            line = lines[f"{name} (never settles)" if never else name]
            r, g, b, _ = _colour(line)
            assert (r == g == b) == never, (name, _colour(line))
            xs = rows[x].to_numpy(float)
            ys = np.where(rows["diverged_rate"] > MAJORITY, np.nan, rows[f"{column}_median"].to_numpy(float))
            _same(line.get_xdata(), xs, f"{name} against {x}: x")
            _same(line.get_ydata(), ys, f"{name} against {x}: the median {column}")
            colour = _colour(line)
            ok = np.isfinite(ys)
            filled = ok & (rows["settled_rate"].to_numpy() >= 0.5)
            markers = [m for m in top.get_lines() if m.get_linestyle() == "None" and _colour(m) == colour]
            drawn_filled = [m for m in markers if to_rgba(m.get_markerfacecolor()) == colour]
            drawn_hollow = [m for m in markers if to_rgba(m.get_markerfacecolor()) == to_rgba("white")]
            assert sum(len(m.get_xdata()) for m in drawn_filled) == filled.sum()
            _same(np.concatenate([m.get_xdata() for m in drawn_filled] or [[]]), xs[filled], f"{name}: filled markers")
            _same(np.concatenate([m.get_xdata() for m in drawn_hollow] or [[]]), xs[ok & ~filled],
                  f"{name}: hollow markers")
            band = [c for c in top.collections if to_rgba(c.get_facecolor()[0])[:3] == colour[:3]
                    and len(c.get_paths())]
            vertices = {tuple(np.round(v, 12)) for c in band for p in c.get_paths() for v in p.vertices}
            for xi, lo, hi, good in zip(xs, rows[f"{column}_ci_low"], rows[f"{column}_ci_high"], ok):
                if good and np.isfinite(lo):
                    assert tuple(np.round((xi, lo), 12)) in vertices and tuple(np.round((xi, hi), 12)) in vertices
            rates = [r for r in bottom.get_lines() if _colour(r) == colour]
            drawn = {tuple(np.round(np.asarray(r.get_ydata(), float), 12)) for r in rates}
            for what in ("settled_rate", "diverged_rate"):
                assert tuple(np.round(rows[what].to_numpy(float), 12)) in drawn, (name, what)
        flat = block[block[x].isna()] if x in block else block
        for mech, rows in flat.groupby("mechanism", sort=False):
            median = float(rows[f"{column}_median"].iloc[0])
            across = [line for line in top.get_lines() if line.get_linestyle() == "--"
                      and line.get_label().startswith((f"{mech}:", f"{mech} (reference):", f"{mech} (never settles):",
                                                       f"{mech} (reference, never settles):"))]
            assert len(across) == 1, mech
            if np.isfinite(median):
                _same(across[0].get_ydata(), [median, median], f"{mech}'s line across")
    assert seen == len(panels)


def agent_events(agents, summary, grid, seed, agent=1):
    """Agent `agent`'s broadcasts per point: median over the runs that did not diverge
    and its bootstrap interval (rng = default_rng([seed, agent, i]) for the i-th point
    in the order of agents.csv), with the point's settled and diverged rates."""
    keys = ["mechanism", *grid, *[k for k in BLOCK if k in agents]]
    one = agents[agents["agent"] == agent]
    groups = {}
    for pos, key in enumerate(S._tuples(one, keys)):
        groups.setdefault(key, []).append(pos)
    rows = []
    for i, positions in enumerate(groups.values()):
        group = one.iloc[positions]
        values = group.loc[~group["diverged"].astype(bool), "triggers"].to_numpy(float)
        low, high = S.bootstrap(values, np.random.default_rng([seed, agent, i]))
        rows.append({**{k: group[k].iloc[0] for k in keys}, "events_ok_median": S.median(values),
                     "events_ok_ci_low": low, "events_ok_ci_high": high})
    table = pd.DataFrame(rows)
    return table.merge(summary[keys + ["settled_rate", "diverged_rate"]], on=keys, how="left")


def check_sweep_figures(out: Path, plots):
    """Every figure of the sweep in `out`, drawn again from its tables by `plots`
    (`etc_jax.sweep.plots`), checked against those tables; the stems drawn are those
    meta.json lists. Returns the stems checked."""
    runs, agents, summary, meta = sweep_tables(out)
    setting = labels.setting_of(meta["config"])
    seed = meta["config"]["seed"]
    figures = plots.all_figures(summary, agents, setting, seed=seed)
    figures.update(plots.channel_figures(runs))
    assert sorted(f"{s}.{e}" for s in figures for e in ("png", "svg")) == sorted(meta["figures"])
    grid = grid_columns(meta)
    title = lambda values: labels.title_of(values, setting)  # noqa: E731
    for stem, fig in figures.items():
        if stem.startswith("tradeoff_"):
            keys = [k for k in BLOCK if k in summary]
            block = next(b for v, b in summary.groupby(keys, sort=False)
                         if labels.stem_of(dict(zip(keys, v if isinstance(v, tuple) else (v,))), setting) == stem)
            check_tradeoff(fig, block)
        elif stem.endswith("_agent1_events"):
            x = stem[: -len("_agent1_events")]
            check_curves(fig, agent_events(agents, summary, grid, seed), x, grid, "events_ok", title)
        elif stem.endswith("_triggers"):
            x = stem[: -len("_triggers")]
            check_curves(fig, summary, x, grid, "triggers_ok", title)
        elif stem.startswith("channel_"):
            check_channel_curve(fig, runs, stem)
        else:
            raise AssertionError(f"figure {stem}: no check for it in tests/figure_data.py")
    return sorted(figures)


def check_channel_curve(fig, runs, x):
    """Against one channel effect with the others at their smallest value: the
    settled rate, the median broadcasts per agent of settled runs and the median
    smallest inter-event time of the runs that did not diverge, per mechanism and
    topology."""
    pick = runs[x].notna()
    for other in [c for c in runs if c.startswith("channel_") and c != x]:
        pick &= runs[other] == runs[other].min()
    table = runs[pick]
    rate_ax, agent_ax, gap_ax = fig.axes[:3]
    for (mech, topology), group in table.groupby(["mechanism", "topology"]):
        label = f"{mech}, {topology}"
        xs = np.sort(group[x].unique())
        rate = [group.loc[group[x] == v, "settled"].astype(bool).mean() for v in xs]
        (line,) = [ln for ln in rate_ax.get_lines() if ln.get_label() == label]
        _same(line.get_xdata(), xs)
        _same(line.get_ydata(), rate)
        settled = group[group["settled"].astype(bool)]
        if len(settled):
            xs_ok = np.sort(settled[x].unique())
            per = [S.median((g["triggers_total"] / g["agents"]).to_numpy(float))
                   for g in (settled[settled[x] == v] for v in xs_ok)]
            (line,) = [ln for ln in agent_ax.get_lines() if ln.get_label() == label]
            _same(line.get_xdata(), xs_ok)
            _same(line.get_ydata(), per)
        alive = group[~group["diverged"].astype(bool)]
        xs_alive = np.sort(alive[x].unique())
        gaps = [S.median(S.finite(alive.loc[alive[x] == v, "min_inter_event"])) for v in xs_alive]
        (line,) = [ln for ln in gap_ax.get_lines() if ln.get_label() == label]
        _same(line.get_xdata(), xs_alive)
        _same(line.get_ydata(), gaps)
