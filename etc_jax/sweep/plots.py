"""Figures of a sweep, from its tables (no simulation here).

The rule every figure follows: a broadcast count is never shown without its
outcome. A run that diverged stops broadcasting when it blows up, and a run that
never settled may broadcast little because it never gets near the leader, so

- broadcasts are medians over the runs that did not diverge (`triggers_ok_*` of
  the summary), or over the settled runs, and say which;
- curves over a grid parameter are not drawn through a point where most runs
  diverged (the point is a cross, unconnected), mark each point by its settled
  rate (filled: most runs settled; hollow: most did not), and have the settled
  and diverged rates in a panel below;
- mechanisms without the grid parameter (the reference, the open loop) are
  horizontal lines whose legend entry gives their settled and diverged rates;
- nothing is pooled across topology blocks, agent counts, steps or event modes:
  each (topology, agents, dt, events) block has its own panel or figure, titled
  with N;
- every figure carries the setting (T, dt, runs per point, dtype, method,
  settling tolerance).

Each function takes tables (and the setting, a dict from `setting_of`) and
returns a `matplotlib.figure.Figure`, or None when there is nothing to draw.
"""

from __future__ import annotations

import math
import os
import pickle
import subprocess
import sys
import tempfile
import textwrap
from pathlib import Path

import matplotlib
import numpy as np
import pandas as pd
from matplotlib import patheffects
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.colors import to_rgb
from matplotlib.figure import Figure
from matplotlib.lines import Line2D
from matplotlib.patches import Patch
from matplotlib.text import Text
from matplotlib.transforms import Bbox

from .labels import (BLOCK, CHANNEL_AXES, block_keys, block_stem, block_title, blocks, cause_text,  # noqa: F401
                     diverged_text, grid_text, method_text, percent, point_label, setting_line, setting_of,
                     stem_of, title_of, varying_channel_columns)
from .tables import median_interval

__all__ = ["BLOCK", "setting_of", "setting_line", "block_title", "block_keys", "blocks", "block_stem", "stem_of", "title_of",
           "point_label", "broken_curve",
           "tradeoff", "parameter_curves", "agent_curve_table", "all_figures", "save_figure", "save_figures", "DPI",
           "channel_figures", "CHANNEL_AXES", "events_convergence"]

DPI = 150
MAJORITY = 0.5  # a point where more than this fraction diverged is not joined to its neighbours
MARKERS = "osD^v<>pPXh"
FLAGGED_MARKER = "*"  # a trade-off point with runs flagged at the event cap (zeno_suspected, event_overflow)
NEVER_COLOUR = "0.62"  # a mechanism that never settles: grey, so that it never reads as the best curve


def _causes_of(rows):
    """' (cause step 3, state 5)' over summary rows, '' where the summary has no causes."""
    if not rows or any("diverged_step_count" not in r or not np.isfinite(r["diverged_step_count"]) for r in rows):
        return ""
    counts = [(name, int(sum(r[f"diverged_{name}_count"] for r in rows))) for name in ("step", "state")]
    return " (cause " + ", ".join(f"{name} {n}" for name, n in counts if n) + ")" if any(n for _, n in counts) \
        else ""


# Matplotlib's ten, then ten more: with ten, a sweep of more than ten mechanism labels
# would give its eleventh the first's colour (monte_carlo has exactly ten).
COLOURS = ["tab:blue", "tab:orange", "tab:green", "tab:red", "tab:purple", "tab:brown", "tab:pink",
           "tab:gray", "tab:olive", "tab:cyan", "black", "darkgoldenrod", "navy", "magenta", "teal",
           "maroon", "yellowgreen", "indigo", "coral", "slateblue"]


def _colours(labels):
    return {label: COLOURS[i % len(COLOURS)] for i, label in enumerate(labels)}


def _shades(base, count):
    """`count` shades of the colour `base`, dark to light (`base` itself for one):
    the variants of one mechanism (its grid values) stay its colour and apart."""
    if count == 1:
        return [base]
    rgb = np.asarray(to_rgb(base))
    return [tuple(rgb * (1 + t) if t < 0 else rgb + (1 - rgb) * t) for t in np.linspace(-0.45, 0.45, count)]


def _order(labels, setting):
    known = [m for m in setting["mechanisms"] if m in set(labels)]
    return known + sorted(set(labels) - set(known))


def _scale(ax, values, axis="y"):
    """The count axis: logarithmic where the positive counts span a decade or more,
    ticked at 1, 2 and 5 times each power of ten within them (at least three labelled
    ticks; only the powers of ten over three decades or more), else linear, so that
    no log axis shows a range its ticks cannot name (86k to 120k had two labels).
    Counts of 0 (the open loop) on a log axis: symmetric log whose linear part below
    the lowest decade is a fifth of a decade wide, so that the "0" tick is not spaced
    like one more decade."""
    from matplotlib.ticker import FixedLocator, FuncFormatter, MaxNLocator, NullLocator

    values = np.asarray(values, float)
    values = values[np.isfinite(values)]
    if not values.size:
        return
    axis_ = ax.yaxis if axis == "y" else ax.xaxis
    setter = ax.set_yscale if axis == "y" else ax.set_xscale
    limits = ax.set_ylim if axis == "y" else ax.set_xlim
    positive = values[values > 0]
    zero = bool((values <= 0).any())
    if not positive.size or positive.max() < 10 * positive.min():
        setter("linear")
        axis_.set_major_locator(MaxNLocator(nbins=6, min_n_ticks=3))
        axis_.set_major_formatter(FuncFormatter(_count_tick))
        if zero or not positive.size:
            top = positive.max() if positive.size else 1.0
            limits(-0.05 * top, 1.08 * top)
        return
    low, high = positive.min(), positive.max()
    decades = math.log10(high / low)
    first, last = math.floor(math.log10(low)), math.ceil(math.log10(high))
    subs = (1,) if decades >= 3 else (1, 2, 5)
    ticks = [m * 10.0 ** k for k in range(first, last + 1) for m in subs]
    if zero:
        threshold = 10.0 ** first
        setter("symlog", linthresh=threshold, linscale=0.2)
        # Counts are never negative: 0 at the edge, not a mirrored negative decade.
        limits(-0.05 * threshold, high * 1.6)
        ticks = [0.0] + [t for t in ticks if t >= threshold]
    else:
        setter("log")
        limits(low / 1.6, high * 1.6)
    axis_.set_major_locator(FixedLocator(ticks))
    axis_.set_major_formatter(FuncFormatter(_count_tick))
    axis_.set_minor_locator(NullLocator())


def _count_tick(value, _):
    """A count tick: '0', '20', '5,000', '100,000' (module level: figures are pickled)."""
    return f"{value:,.0f}" if abs(value) >= 1 or value == 0 else f"{value:g}"


def _grid_axis(ax, values):
    """A grid parameter's x axis (rho), ticked at the values that were run and at 0:
    symmetric log, linear from 0 to the smallest positive value, where the values
    span a decade or more (on a linear axis 0-1 every point of 0.01-0.1 was in its
    first tenth), else linear from 0."""
    values = np.unique(np.asarray(values, float)[np.isfinite(values)])
    positive = values[values > 0]
    if positive.size and positive.max() >= 10 * positive.min():
        ax.set_xscale("symlog", linthresh=positive.min(), linscale=0.5)
        ax.set_xlim(-0.1 * positive.min(), positive.max() * 1.35)
    elif values.size:
        ax.set_xscale("linear")
        top = values.max() if values.max() > 0 else 1.0
        ax.set_xlim(min(0.0, values.min()) - 0.05 * top, 1.05 * top)
    _ticks_at(ax, np.union1d(values, [0.0]))
    _thin_labels(ax, np.union1d(values, [0.0]))


def _thin_labels(ax, ticks, fontsize=None):
    """Label the x ticks from the left, each where it clears the last labelled one by
    its own width (estimated from its characters), so that labels never print over
    each other (0.6, 0.7, 0.8, 0.9, 1 at the end of a symmetric log axis did); a tick
    without room keeps its mark. The first and last stay labelled."""
    from matplotlib.ticker import FixedFormatter

    ticks = np.asarray(sorted(ticks), float)
    texts = [_tick_label(t, None) for t in ticks]
    scale = ax.xaxis.get_transform()
    low, high = scale.transform(np.asarray(ax.get_xlim(), float).reshape(-1, 1)).ravel()
    where = (scale.transform(ticks.reshape(-1, 1)).ravel() - low) / (high - low)
    fig = ax.get_figure()
    width = ax.get_position().width * fig.get_figwidth() * 72  # the panel, in points
    size = fontsize or matplotlib.rcParams["xtick.labelsize"]
    size = size if isinstance(size, (int, float)) else matplotlib.font_manager.FontProperties(size=size).get_size()
    half = [0.32 * size * len(t) / width for t in texts]  # half a label's width, in panel fractions
    def clear(i, j):
        return where[j] - half[j] >= where[i] + half[i] + 0.01

    shown = [False] * len(ticks)
    kept = []
    for i in range(len(ticks)):
        if not kept or clear(kept[-1], i):
            kept.append(i)
    # The last value is labelled: it gives way to none, its left neighbours give way to it.
    last = len(ticks) - 1
    if kept and kept[-1] != last:
        while len(kept) > 1 and not clear(kept[-1], last):
            kept.pop()
        kept.append(last)
    for i in kept:
        shown[i] = True
    ax.xaxis.set_major_formatter(FixedFormatter([t if keep else "" for t, keep in zip(texts, shown)]))


def _dt_axis(ax, dts):
    """An axis of time steps, ticked at the steps that were run (`_ticks_at`):
    logarithmic where they span a decade or more, else linear (a log axis over less
    than a decade shows no more than a linear one, and reads as if it did)."""
    dts = np.asarray(dts, float)
    dts = dts[np.isfinite(dts) & (dts > 0)]
    if dts.size and dts.max() >= 10 * dts.min():
        ax.set_xscale("log")
    else:
        ax.set_xscale("linear")
        if dts.size:
            pad = 0.08 * (dts.max() - dts.min() or dts.max())
            ax.set_xlim(dts.min() - pad, dts.max() + pad)
    _ticks_at(ax, dts)


def _ticks_at(ax, values):
    """The x axis ticked at the values that were run, labelled as written: matplotlib's
    own minor ticks of a log axis (2e-3, 3e-3, ... within a decade) overlap, and its
    major ones (decades) leave most points of a grid unnamed."""
    from matplotlib.ticker import FixedLocator, FuncFormatter, NullLocator

    ax.xaxis.set_major_locator(FixedLocator(sorted({float(v) for v in values})))
    ax.xaxis.set_major_formatter(FuncFormatter(_tick_label))
    ax.xaxis.set_minor_locator(NullLocator())


def _tick_label(value, _):
    # Module level: figures are pickled to the process that saves them.
    return f"{value:g}"


def _errors(centre, low, high):
    centre, low, high = (np.asarray(a, float) for a in (centre, low, high))
    return np.vstack([np.clip(centre - low, 0, None), np.clip(high - centre, 0, None)])


def _note(ax, lines):
    """Lines under the axis label (not inside the axes, where they could hide a point)."""
    if lines:
        ax.set_xlabel("\n".join(([ax.get_xlabel()] if ax.get_xlabel() else []) + list(lines)), fontsize=8)


OFFSETS = ((4, 3), (4, -9), (-4, 3), (-4, -9))  # label offsets (points), cycled so neighbours do not overlap


def _compact(points):
    """[(mechanism, 'rho=0.1'), (mechanism, 'rho=0.2')] -> ['mechanism at rho=0.1, 0.2']; texts
    of other keys or of several values ('delay=0.01', 'ideal') are listed after a ';'."""
    out = {}
    for mech, text in points:
        out.setdefault(mech, []).append(text)
    items = []
    for mech, texts in out.items():
        texts = [t for t in texts if t]
        if not texts:
            items.append(mech)
            continue
        groups = {}
        for t in texts:
            key, value = t.split("=", 1) if "=" in t and " " not in t else ("", t)
            groups.setdefault(key, []).append(value)
        parts = [f"{key}={', '.join(values)}" if key else ", ".join(values) for key, values in groups.items()]
        items.append(f"{mech} at {'; '.join(parts)}")
    return items


def _wrap(names, width=70):
    """'header: a, b, c' in lines of at most `width` characters (broken between words)."""
    text = names[0] + (" " + ", ".join(names[1:]) if len(names) > 1 else "")
    return textwrap.wrap(text, width, break_on_hyphens=False)


# -- trade-off per block ------------------------------------------------------------------


def tradeoff(block: pd.DataFrame, setting, title) -> Figure | None:
    """Broadcasts against outcome for one (topology, agents, dt) block, every
    mechanism and grid point: left, median broadcasts of the runs that did not
    diverge against the settled rate (95 % bootstrap and Wilson intervals); right,
    median broadcasts against median settling time, both among settled runs."""
    if block.empty:
        return None
    # Channel values are summary keys too: label the points by them where they vary.
    grid = list(setting["grid_columns"]) + varying_channel_columns(block)
    order = _order(block["mechanism"].unique(), setting)
    colour = _colours(order)
    # Many points (a channel grid): a larger canvas, so that their labels overlap less.
    fig = Figure(figsize=(12, 5.2) if len(block) <= 20 else (16, 9), layout="constrained")
    left, right = fig.subplots(1, 2)
    not_left, not_right = [], []
    gone = []  # the rows of the points not shown on the left (every run diverged)
    handles, labels = [], []
    diverging = set()  # id() of the labels that say how many of their point's runs diverged
    drawn = set()  # the markers of the points drawn: the legend explains only those
    # On the settling-time axis too, labels point inwards (to the left of a point in
    # the right half of the times shown), so that none is cut at the panel's edge.
    shown = block.loc[block["settled_count"] > 0, "settling_time_median"]
    shown = shown[np.isfinite(shown)]
    middle = (shown.min() + shown.max()) / 2 if len(shown) else 0.0
    for i, mech in enumerate(order):
        rows = block[block["mechanism"] == mech]
        marker = MARKERS[i % len(MARKERS)]
        shown_here = False  # a mechanism gets a legend entry where some point of it is drawn
        for j, (_, row) in enumerate(rows.iterrows()):
            dx, dy = OFFSETS[j % len(OFFSETS)]
            align = dict(ha="left" if dx > 0 else "right", fontsize=6, textcoords="offset points",
                         color=colour[mech], xytext=(dx, dy), clip_on=True, path_effects=LABEL_HALO,
                         arrowprops=_leader(colour[mech]))
            # On the rate axis labels point inwards, so that they stay inside the panel.
            inward = dict(align, ha="left" if row["settled_rate"] < 0.5 else "right",
                          xytext=(4 if row["settled_rate"] < 0.5 else -4, dy))
            text = grid_text(row, grid)
            name = (mech, text)
            most_diverged = row["diverged_rate"] > MAJORITY
            flagged = _flagged_rate(row) > 0
            style = dict(color=colour[mech], marker="x" if most_diverged else FLAGGED_MARKER if flagged else marker,
                         ms=7 if most_diverged else 9 if flagged else 6, capsize=2, lw=0.8, ls="")
            flag = f"{percent(_flagged_rate(row))} flagged" if flagged else ""
            if np.isfinite(row["triggers_ok_median"]):
                drawn.add(style["marker"])
                shown_here = True
                left.errorbar(
                    row["settled_rate"], row["triggers_ok_median"],
                    xerr=_errors([row["settled_rate"]], [row["settled_rate_low"]], [row["settled_rate_high"]]),
                    yerr=_errors([row["triggers_ok_median"]], [row["triggers_ok_ci_low"]],
                                 [row["triggers_ok_ci_high"]]), **style)
                tag = text + _parts([diverged_text(row) if row["diverged_rate"] > 0 else "", flag])
                if tag.strip():
                    labels.append(left.annotate(tag.strip(), (row["settled_rate"], row["triggers_ok_median"]),
                                                **inward))
                    if row["diverged_rate"] > 0:
                        diverging.add(id(labels[-1]))
            else:
                not_left.append(name)
                gone.append(row)
            if row["settled_count"] > 0 and np.isfinite(row["settling_time_median"]):
                drawn.add(style["marker"])
                shown_here = True
                right.errorbar(
                    row["settling_time_median"], row["triggers_settled_median"],
                    xerr=_errors([row["settling_time_median"]], [row["settling_time_ci_low"]],
                                 [row["settling_time_ci_high"]]),
                    yerr=_errors([row["triggers_settled_median"]], [row["triggers_settled_ci_low"]],
                                 [row["triggers_settled_ci_high"]]), **style)
                later = row["settling_time_median"] > middle
                labels.append(right.annotate((text + _parts([f"{percent(row['settled_rate'])} settled", flag])).strip(),
                                             (row["settling_time_median"], row["triggers_settled_median"]),
                                             **dict(align, ha="right" if later else "left",
                                                    xytext=(-abs(dx) if later else abs(dx), dy))))
            else:
                not_right.append(name)
        if shown_here:
            handles.append(Line2D([], [], color=colour[mech], marker=marker, ls="", label=mech))
    _scale(left, block["triggers_ok_median"])
    _scale(right, block.loc[block["settled_count"] > 0, "triggers_settled_median"])
    left.set_xlim(-0.04, 1.04)
    left.set(xlabel="settled rate (fraction of runs, 95 % Wilson interval)",
             ylabel="broadcasts, all agents (median of runs that did not diverge)",
             title="broadcasts against settled rate")
    right.set(xlabel="settling time (s), median of settled runs",
              ylabel="broadcasts, all agents (median of settled runs)",
              title="broadcasts against settling time (settled runs only)")
    # Each mechanism not shown with the causes of its divergences.
    cause = {m: _causes_of([r for r in gone if r["mechanism"] == m]) for m, _ in not_left}
    not_left = [(m + cause[m], t) for m, t in not_left]
    _note(left, _wrap(["not shown, every run diverged:"] + _compact(not_left), 80) if not_left else [])
    _note(right, _wrap(["not shown, no run settled:"] + _compact(not_right), 80) if not_right else [])
    for ax in (left, right):
        ax.grid(alpha=0.3, which="both")
    if "x" in drawn:
        handles.append(Line2D([], [], color="k", marker="x", ls="",
                              label=f"more than {MAJORITY:.0%} of runs diverged".replace("%", " %")))
    if FLAGGED_MARKER in drawn:
        handles.append(Line2D([], [], color="k", marker=FLAGGED_MARKER, ms=9, ls="",
                              label="some runs flagged at the event cap (zeno_suspected or event_overflow): "
                                    "counts include them"))
    if handles:  # none where no point is drawn: the notes under the panels name every rule
        fig.legend(handles=handles, fontsize=7, loc="outside lower center", ncol=min(6, len(handles)))
    heading = (f"{setting['name']}: {title}: broadcasts and outcome, with 95 % bootstrap intervals of the "
               f"medians\n{setting_line(setting)}")
    fig.suptitle(heading, fontsize=9)
    # Labels that tell of diverged runs are placed first: where labels compete for
    # room, a point's divergence is the last thing left out (the marker shows it
    # only above MAJORITY).
    labels.sort(key=lambda label: id(label) not in diverging)
    offsets = [tuple(label.xyann) for label in labels]
    if not declutter(fig, labels, offsets):
        # The note changes the layout a little: the labels are placed again after it,
        # and each panel names the labels it left out (the title alone said some were).
        fig.suptitle(heading + "\npoint labels without room beside their point are left out (every point is "
                     "a row of summary.csv); each panel names its own under it", fontsize=9)
        base = {ax: ax.get_xlabel() for ax in (left, right)}
        hidden = None
        for _ in range(4):  # until the notes name the labels that are left out
            now = {ax: [t.get_text() for t in labels if t.axes is ax and not t.get_visible()] for ax in base}
            if now == hidden:
                break
            hidden = now
            for ax, text in base.items():
                ax.set_xlabel(text)
                _note(ax, _wrap(["labels left out for room:"] + [", ".join(hidden[ax])], 100) if hidden[ax] else [])
            declutter(fig, labels, offsets)
    return fig


def _parts(items):
    """' (a, b)' of the non-empty items; '' where there is none."""
    items = [i for i in items if i]
    return f" ({', '.join(items)})" if items else ""


def _flagged_rate(row):
    """The share of a summary row's runs flagged at the event cap (0 for a table from before)."""
    value = row.get("flagged_rate", np.nan) if hasattr(row, "get") else np.nan
    return float(value) if pd.notna(value) else 0.0


# Where a label may go instead of its first place (offsets in points, the side
# kept: a label that points inwards stays on its side of the point).
_OTHER_ROWS = (3, -9, 10, -16)
# Half a marker's size (points; `ms=6`, 7 for a cross) and the white edge that lets
# a label be read across the error bars behind it.
MARKER_HALF_POINTS = 3.5
LABEL_HALO = (patheffects.withStroke(linewidth=2, foreground="white"),)


def _leader(colour):
    """A thin line from a label to its point, shown by `declutter` only where the
    label had to leave its first place (a row up or down, beside other points)."""
    return dict(arrowstyle="-", lw=0.4, color=colour, shrinkA=0, shrinkB=MARKER_HALF_POINTS)


def declutter(fig, labels, offsets) -> bool:
    """Show each label (an `Annotation` in offset points) only where it has room: at
    its offset (`offsets`, one per label), else one row higher or lower
    (`_OTHER_ROWS`) on the same side of its point, wherever it overlaps no label
    shown before it and no labelled point's marker and stays inside its panel;
    else it is hidden. A label moved from its offset shows its leader (the
    annotation's arrow, if it has one) to its point. Returns whether every label
    is shown. The labels take no part in the layout.

    A channel grid puts tens of points of one mechanism within a few pixels (a
    settled rate of 0, counts alike), and their labels were printed over each
    other, unreadable."""
    if not labels:
        return True
    for label in labels:
        label.set_in_layout(False)
        label.set_visible(True)
    canvas = fig.canvas if isinstance(fig.canvas, FigureCanvasAgg) else FigureCanvasAgg(fig)
    fig.draw_without_rendering()  # the layout, so that extents are final
    renderer = canvas.get_renderer()
    # The labelled points' markers too: a label never covers one.
    half = MARKER_HALF_POINTS * fig.dpi / 72
    kept = [Bbox.from_extents(x - half, y - half, x + half, y + half)
            for x, y in (label.axes.transData.transform(label.xy) for label in labels)]
    every = True
    for label, (dx, dy) in zip(labels, offsets):
        panel = label.axes.get_window_extent(renderer)
        for row in (dy,) + tuple(r for r in _OTHER_ROWS if r != dy):
            label.xyann = (dx, row)
            label.update_positions(renderer)
            box = Text.get_window_extent(label, renderer)  # the text alone, not its leader
            inside = panel.x0 <= box.x0 and box.x1 <= panel.x1 and panel.y0 <= box.y0 and box.y1 <= panel.y1
            if inside and not any(box.overlaps(other) for other in kept):
                kept.append(box)
                if label.arrow_patch is not None:
                    label.arrow_patch.set_visible(row != dy)
                break
        else:
            label.xyann = (dx, dy)
            label.set_visible(False)
            every = False
    return every


# -- curves over a grid parameter -----------------------------------------------------------


def broken_curve(x, y, diverged_rate, majority=MAJORITY):
    """The (x, y) of a line that is never drawn through a point where more than
    `majority` of the runs diverged: such points become NaN (a gap in the line)."""
    x = np.asarray(x, float)
    y = np.asarray(y, float).copy()
    y[np.asarray(diverged_rate, float) > majority] = np.nan
    return x, y


def _series(table, x, grid):
    """Rows of the table with `x` on their grid, split by mechanism and the other grid values."""
    curves = table[table[x].notna()] if x in table else table.iloc[:0]
    others = [c for c in grid if c != x and c in table]
    keys = ["mechanism", *others]
    for key, group in curves.groupby(keys, dropna=False, sort=False):
        key = key if isinstance(key, tuple) else (key,)
        extra = " ".join(f"{c}={v:g}" for c, v in zip(others, key[1:]) if pd.notna(v))
        yield (f"{key[0]} {extra}".strip(), key[0]), group.sort_values(x)


def parameter_curves(summary: pd.DataFrame, x: str, setting, *, column="triggers_ok",
                     ylabel="broadcasts, all agents") -> Figure | None:
    """Median `column` (over runs that did not diverge) against grid parameter `x`,
    one column of panels per block, with the settled and diverged rates below."""
    if x not in summary or summary[x].dropna().nunique() < 2:
        return None
    panels = list(blocks(summary, drop=(x,)))
    ncols = min(3, len(panels))
    nrows = math.ceil(len(panels) / ncols)
    # A panel's reference lines are named in its own legend (each with its numbers);
    # more than REFERENCES_INSIDE of them go in a row of their own under the panel,
    # since inside it they covered the curves (monte_carlo: nine per panel).
    references_most = max(_flat(block, x)["mechanism"].nunique() for _, block in panels)
    legend_row = references_most > REFERENCES_INSIDE
    legend_inches = 0.15 * references_most + 0.25 if legend_row else 0.0
    rows = (2.2, 1.0) + ((legend_inches / 2.0,) if legend_row else ())  # 2 inches a unit
    fig = Figure(figsize=(5.2 * ncols, (6.4 + legend_inches) * nrows), layout="constrained")
    axes = fig.subplots(len(rows) * nrows, ncols, squeeze=False, sharex="col",
                        gridspec_kw={"height_ratios": list(rows) * nrows})
    reference = setting.get("reference")
    order = _order(summary["mechanism"].unique(), setting)
    colour = _colours(order)
    # One colour per curve, the same in every panel: a mechanism's colour, in shades
    # for its grid values (the relative baseline's five rho values were one orange).
    variants = {}
    for _, block in panels:
        for (name, mech), _ in _series(block, x, setting["grid_columns"]):
            variants.setdefault(mech, {})[name] = None
    shade = {name: c for mech, names in variants.items() for name, c in zip(names, _shades(colour[mech], len(names)))}
    # A curve that never settles in a panel is grey there, each curve its own grey (its
    # markers and rates stay its own), the same in every panel.
    grey_of = {name: str(round(0.35 + 0.07 * (k % 6), 2)) for k, name in enumerate(shade)}
    # Each curve its own marker too: curves greyed together (every rule of a sweep that
    # never settles) stay told apart by it, in the panels and in the legend.
    marker_of = {name: MARKERS[k % len(MARKERS)] for k, name in enumerate(shade)}
    # The curves' legend is the figure's, below the panels (in a panel it covered
    # curves); a panel keeps the legend of its reference lines, whose labels are its own.
    curve_handles = {}
    # Whether a curve has a point to draw in some panel: one with none is named so in the
    # legend; one with none in a panel but some elsewhere, under that panel.
    drawn = {}
    for _, block in panels:
        for (name, _), group in _series(block, x, setting["grid_columns"]):
            kept = broken_curve(group[x], group[f"{column}_median"], group["diverged_rate"])[1]
            drawn[name] = drawn.get(name, False) or bool(np.isfinite(kept).any())
    shaded_label = f"more than {100 * MAJORITY:.0f} % of a drawn curve's runs diverged: no count"
    shaded_any = flagged_any = False
    greyed = set()  # curves grey in some panel
    ever_settles = {}  # curve -> whether it settles in some panel
    for b, (values, block) in enumerate(panels):
        first, col = len(rows) * (b // ncols), b % ncols  # the panel's first row of axes
        top, bottom = axes[first, col], axes[first + 1, col]
        title = title_of(values, setting)
        # The x axis first: shading and the notes are placed in its coordinates.
        for ax in (top, bottom):
            if x == "dt":
                _dt_axis(ax, block["dt"].dropna())
            else:
                _grid_axis(ax, summary[x].dropna())
        bad_x, absent, never_here, flagged_here = [], [], [], []
        for (name, mech), group in _series(block, x, setting["grid_columns"]):
            # A curve that never settles in this panel is grey and dotted: drawn in its
            # colour it was the lowest, best-looking curve.
            never = bool((group["settled_rate"] == 0).all())  # agent tables have no counts
            c = grey_of[name] if never else shade[name]
            line = dict(color=c, lw=1.0, ls=":") if never else dict(color=c, lw=1.2)
            gx, gy = broken_curve(group[x], group[f"{column}_median"], group["diverged_rate"])
            lo = np.where(np.isnan(gy), np.nan, group[f"{column}_ci_low"])
            hi = np.where(np.isnan(gy), np.nan, group[f"{column}_ci_high"])
            top.plot(gx, gy, label=f"{name} (never settles)" if never else name, **line)
            top.fill_between(gx, lo, hi, color=c, alpha=0.18, lw=0)
            settled = group["settled_rate"].to_numpy() >= 0.5
            ok = ~np.isnan(gy)
            mark = marker_of[name]
            top.plot(gx[ok & settled], gy[ok & settled], ls="", marker=mark, ms=5, color=c)
            top.plot(gx[ok & ~settled], gy[ok & ~settled], ls="", marker=mark, ms=5, mfc="white", color=c)
            if never and ok.any():
                never_here.append(name)
            flagged = group.apply(_flagged_rate, axis=1).to_numpy() > 0
            if (flagged & ok).any():
                top.plot(gx[flagged & ok], gy[flagged & ok], ls="", marker="o", ms=10, mfc="none", mec=FLAG_COLOUR,
                         mew=1.2)
                flagged_here.append(f"{name} at {x} = " + ", ".join(
                    f"{v:g} ({percent(r)})" for v, r in zip(gx[flagged & ok], group["flagged_rate"].to_numpy()[flagged & ok])))
            ever_settles[name] = ever_settles.get(name, False) or not never
            curve_handles.setdefault(name, Line2D([], [], color=shade[name], lw=1.2, marker=mark, ms=4, label=name))
            # A majority-diverged point gets no count (the few runs left say little), and nothing
            # that could be read as one: a shaded column marks it, once however many curves
            # diverged there; the rates panel says whose. Only for a curve drawn in this panel:
            # one that diverges at every point (a large rho) shaded every column, and the shading
            # then told nothing about the curves shown; it is named under the panel instead.
            bad = group["diverged_rate"].to_numpy() > MAJORITY
            if ok.any():
                bad_x.extend(np.asarray(gx, float)[bad])
            elif drawn[name]:
                absent.append(name)
            bottom.plot(gx, group["settled_rate"], color=c, marker=mark, ms=3.5, lw=1.0)
            bottom.plot(gx, group["diverged_rate"], color=c, marker="x", ms=4, lw=1.0, ls=":")
        if bad_x:
            shaded_any = True
            columns = np.asarray(block[x].dropna().unique(), float)
            _shade(top, columns, np.isin(columns, bad_x))
        flat = _flat(block, x)
        rates_handles = []
        for mech in _order(flat["mechanism"].unique(), setting):
            row = flat[flat["mechanism"] == mech].iloc[0]
            # A line across of a mechanism that never settles is grey, and says so.
            never = row["settled_rate"] == 0
            c = NEVER_COLOUR if never else colour[mech]
            is_ref = mech == reference
            median = row[f"{column}_median"]
            tags = ", ".join(t for t in ("reference" if is_ref else "", "never settles" if never else "") if t)
            label = (f"{mech}{f' ({tags})' if tags else ''}: median {_count(median)}, "
                     f"settled {percent(row['settled_rate'])}, diverged {percent(row['diverged_rate'])}"
                     + (f": {cause_text(row)}" if cause_text(row) else "")
                     + (f", {percent(_flagged_rate(row))} flagged at the event cap" if _flagged_rate(row) > 0 else ""))
            if np.isfinite(median):
                top.axhline(median, color=c, ls="--", lw=1.0 if never else 1.2, label=label)
            else:
                top.plot([], [], color=c, ls="--", label=label + " (all diverged)")
            if is_ref:
                # On top of the curves (at 0 it hid under them), in its colour, its rate in its legend entry.
                rates_handles.append(bottom.axhline(row["settled_rate"], color=c, ls="--", lw=1.4, zorder=4,
                                                    label=f"{mech} settled ({percent(row['settled_rate'])})"))
        plotted = pd.concat([block[f"{column}_median"], block[f"{column}_ci_low"], block[f"{column}_ci_high"]])
        _scale(top, plotted)
        top.set(title=title, ylabel=f"{ylabel}\n(median of runs that did not diverge)")
        top.grid(alpha=0.3, which="both")
        references = [line for line in top.get_lines() if line.get_linestyle() == "--"]
        if legend_row:
            below = axes[first + 2, col]
            below.axis("off")
            if references:
                below.legend(handles=references, fontsize=6.5, loc="upper left", mode="expand",
                             borderaxespad=0, title="other mechanisms (lines across)", title_fontsize=6.5)
        elif references:
            top.legend(handles=references, fontsize=6.5, loc="best")
        bottom.set_ylim(-0.04, 1.04)
        # Tick labels under every panel, not only the lowest row's (shared x).
        bottom.tick_params(labelbottom=True)
        bottom.set_ylabel("fraction of runs")
        bottom.set_xlabel(x if x != "dt" else "time step dt (s)", fontsize=8)  # the size of a note under it
        _note(bottom, (_wrap([f"not drawn here, more than {100 * MAJORITY:.0f} % diverged at every point:"]
                             + absent, 80) if absent else [])
              + (_wrap(["grey and dotted, never settles here:"] + never_here, 65) if never_here else [])
              + (_wrap(["red ring, some runs flagged at the event cap (counts include them):"]
                       + flagged_here, 65) if flagged_here else []))
        flagged_any |= bool(flagged_here)
        greyed.update(never_here)
        bottom.grid(alpha=0.3)
        bottom.legend(handles=[Line2D([], [], color="0.3", marker="o", ms=3.5, label="settled"),
                               Line2D([], [], color="0.3", marker="x", ls=":",
                                      label="diverged (any cause; REPORT.md gives each)")]
                      + rates_handles, fontsize=6.5, loc="best")
    for b in range(len(panels), nrows * ncols):
        for r in range(len(rows)):
            axes[len(rows) * (b // ncols) + r, b % ncols].set_visible(False)
    for name, handle in curve_handles.items():
        if not drawn[name]:  # in the legend, but no count anywhere: say why
            handle.set_label(f"{name} (not drawn: more than {100 * MAJORITY:.0f} % diverged at every point)")
    for name, handle in curve_handles.items():
        if not ever_settles.get(name, True):  # grey wherever it is drawn: so in the legend
            handle.set_color(grey_of[name])
            handle.set_linestyle(":")
            handle.set_label(handle.get_label() + " (never settles)")
    handles = list(curve_handles.values())
    # A key for the grey curves where some is in colour elsewhere (its legend entry shows the colour).
    if any(ever_settles.get(name, False) for name in greyed):
        handles.append(Line2D([], [], color=NEVER_COLOUR, lw=1.0, ls=":", marker="o", ms=4,
                              label="grey, dotted: never settles in that panel"))
    if flagged_any:
        handles.append(Line2D([], [], ls="", marker="o", ms=8, mfc="none", mec=FLAG_COLOUR, mew=1.2,
                              label="red ring: some runs flagged at the event cap (counts include them)"))
    if shaded_any:
        handles.append(Patch(**SHADE, label=shaded_label))
    if handles:
        # As many columns as the longest entry leaves room for (about 17 characters
        # an inch at this font size), at most 4.
        longest = max(len(h.get_label()) for h in handles) + 6
        ncol = max(1, min(4, len(handles), int(17 * fig.get_figwidth() / longest)))
        fig.legend(handles=handles, fontsize=7, loc="outside lower center", ncol=ncol)
    title = (f"{setting['name']}: {ylabel} against {x}, median and 95 % bootstrap interval over the runs that did "
             f"not diverge\nfilled: most runs settled; hollow: most did not; shaded, no count and not "
             f"joined: more than {100 * MAJORITY:.0f} % diverged\n{setting_line(setting)}")
    # Wrapped to the figure's width (about 14 characters an inch at this size): one
    # column of panels is narrower than the title's lines.
    width = int(14 * fig.get_figwidth())
    fig.suptitle("\n".join(textwrap.fill(line, width) for line in title.split("\n")), fontsize=9)
    return fig


SHADE = dict(color="tab:red", alpha=0.12, lw=0)  # a majority-diverged column (and its legend patch)
FLAG_COLOUR = "tab:red"  # the ring of a point with runs flagged at the event cap
REFERENCES_INSIDE = 3  # at most this many reference lines are named inside their panel


def _flat(block, x):
    """The rows of a panel without `x`: the mechanisms drawn as lines across."""
    return block[block[x].isna()] if x in block else block


def _shade(ax, x, bad):
    """Shade a column around each x[bad], in the x axis's own coordinates (log for
    dt, symmetric log for a grid over decades): 0.3 of the smallest gap each side."""
    x = np.asarray(x, float)
    scale = ax.xaxis.get_transform()
    pos = scale.transform(x.reshape(-1, 1)).ravel()
    gaps = np.diff(np.unique(pos))
    half = 0.3 * (gaps.min() if gaps.size else 1.0)
    inverse = scale.inverted()
    for p in pos[bad]:
        low, high = inverse.transform(np.array([[p - half], [p + half]])).ravel()
        ax.axvspan(low, high, **SHADE)


def _count(value):
    return "n/a" if not np.isfinite(value) else f"{value:,.0f}" if value >= 10 else f"{value:.3g}"


def agent_curve_table(agents: pd.DataFrame, summary: pd.DataFrame, grid_columns, agent=1, seed=0):
    """Agent `agent`'s broadcasts per block, mechanism and grid point, as columns
    `events_ok_median`, `_ci_low`, `_ci_high` (runs that did not diverge), with the
    summary's settled and diverged rates."""
    keys = ["mechanism", *grid_columns, *block_keys(agents)]
    one = agents[agents["agent"] == agent]
    rows = []
    for i, (key, group) in enumerate(one.groupby(keys, dropna=False, sort=False)):
        rng = np.random.default_rng([seed, agent, i])
        values = group.loc[~group["diverged"].astype(bool), "triggers"].to_numpy(float)
        median, low, high = median_interval(values, rng)
        rows.append({**dict(zip(keys, key)), "events_ok_median": median, "events_ok_ci_low": low,
                     "events_ok_ci_high": high})
    table = pd.DataFrame(rows)
    # The flagged share too, so that agent 1's curve rings the points whose runs reached the cap.
    rates = summary[keys + ["settled_rate", "diverged_rate"] + [c for c in ("flagged_rate",) if c in summary]]
    return table.merge(rates, on=keys, how="left")


# -- broadcasts against dt, grid beside located events -------------------------------------

MODE_STYLE = {"grid": dict(ls="--", marker="s", mfc="white"), "located": dict(ls="-", marker="o")}


def events_convergence(summary: pd.DataFrame, setting) -> Figure | None:
    """Median broadcasts (runs that did not diverge, 95 % bootstrap interval)
    against dt, one panel per mechanism point (rows) and topology block (columns),
    one line per event mode: located counts that stay put as dt shrinks measure
    the rule; grid counts that move with dt measure the grid. A point where more
    than half the runs diverged is not joined (a cross); a point where some runs
    reached the cap of located events is ringed in red and its share given. The
    notes go under each panel (`_note`), not over its points; a panel where no
    run of any mode finished without diverging says so instead of showing an
    empty axis."""
    if "events" not in summary or summary["events"].nunique() < 2 or summary["dt"].nunique() < 2:
        return None
    grid = setting["grid_columns"]
    keys = [k for k in ("topology", "agents") if k in summary]
    columns = list(summary.groupby(keys, sort=False).groups)
    labels = summary.assign(point=[point_label(r, grid) for _, r in summary.iterrows()])
    order = _order(labels["mechanism"].unique(), setting)
    points = [p for m in order for p in dict.fromkeys(labels.loc[labels["mechanism"] == m, "point"])]
    fig = Figure(figsize=(6.0 * len(columns), 2.6 * len(points) + 1.4), layout="constrained")
    axes = fig.subplots(len(points), len(columns), squeeze=False, sharex=True)
    runs = int(summary["count"].max())
    for j, column in enumerate(columns):
        column = column if isinstance(column, tuple) else (column,)
        pick = np.ones(len(labels), bool)
        for k, v in zip(keys, column):
            pick &= (labels[k] == v).to_numpy()
        for i, point in enumerate(points):
            ax = axes[i, j]
            rows = labels[pick & (labels["point"] == point).to_numpy()]
            notes, shown = [], False
            for mode in ("grid", "located"):
                curve = rows[rows["events"] == mode].sort_values("dt")
                if curve.empty:
                    continue
                shown |= bool(curve["triggers_ok_median"].notna().any())
                style = MODE_STYLE[mode]
                x, y = broken_curve(curve["dt"], curve["triggers_ok_median"], curve["diverged_rate"])
                colour = "tab:blue" if mode == "located" else "tab:gray"
                ax.plot(x, y, color=colour, lw=1.2, ms=4.5, label=f"{mode} events", **style)
                ax.errorbar(x, y, yerr=_errors(y, curve["triggers_ok_ci_low"], curve["triggers_ok_ci_high"]),
                            color=colour, capsize=2, lw=0.8, fmt="none")
                bad = curve["diverged_rate"].to_numpy() > MAJORITY
                if bad.any():
                    ax.plot(curve["dt"].to_numpy()[bad], curve["triggers_ok_median"].to_numpy()[bad], ls="",
                            marker="x", color=colour, ms=7)
                    notes.append(f"{mode}: most runs diverged at dt = "
                                 + ", ".join(f"{d:g}" + (f" ({cause_text(r)})" if cause_text(r) else "")
                                             for d, (_, r) in zip(curve["dt"].to_numpy()[bad], curve[bad].iterrows())))
                if "zeno_suspected_rate" in curve:
                    zeno = curve["zeno_suspected_rate"].to_numpy() > 0
                    if zeno.any():
                        ax.plot(curve["dt"].to_numpy()[zeno], curve["triggers_ok_median"].to_numpy()[zeno], ls="",
                                marker="o", ms=10, mfc="none", mec="tab:red", mew=1.2)
                        notes.append(f"{mode}: cap reached in " + ", ".join(
                            f"{percent(r)} of runs at dt = {d:g}"
                            for d, r in zip(curve["dt"].to_numpy()[zeno], curve["zeno_suspected_rate"].to_numpy()[zeno])))
            notes = [piece for note in notes for piece in textwrap.wrap(note, 90)]
            _dt_axis(ax, summary["dt"].dropna())
            ax.grid(alpha=0.3, which="both")
            ax.set_title(f"{point}, {', '.join(f'{v}' if k == 'topology' else f'N = {v}' for k, v in zip(keys, column))}",
                         fontsize=8)
            if not shown:
                # Medians are over the runs that did not diverge: here there is none.
                ax.set_yticks([])
                every = bool((rows["diverged_rate"] >= 1).all())
                ax.text(0.5, 0.5, "every run diverged" if every else "no median to show", transform=ax.transAxes,
                        ha="center", va="center", fontsize=8, color="0.35")
            if j == 0:
                ax.set_ylabel("broadcasts, all agents\n(median, not diverged)", fontsize=8)
            if i == len(points) - 1:
                ax.set_xlabel("time step dt (s)", fontsize=8)  # the size of the notes under it
            _note(ax, notes)
            if i == 0 and j == 0:
                ax.legend(fontsize=7, loc="best")
    cap = setting.get("max_events_per_step")
    fig.suptitle(f"{setting['name']}: broadcasts against dt, grid and located events "
                 f"(T = {setting['T']:g} s, {runs} runs per point, {setting['dtype']}, {method_text(setting)}"
                 + (f", at most {cap} located events per step" if cap else "") + ")\n"
                 "median and 95 % bootstrap interval over the runs that did not diverge; cross: most runs "
                 "diverged (not joined); red ring: some runs reached the cap (zeno_suspected)", fontsize=9)
    return fig


def all_figures(summary, agents, setting, seed=0) -> dict:
    """File stem -> Figure for every figure the tables support."""
    figures = {}
    for values, block in blocks(summary):
        figures[stem_of(values, setting)] = tradeoff(block, setting, title_of(values, setting))
    figures["dt_events_convergence"] = events_convergence(summary, setting)
    # Switching columns vary with the topology block, which the trade-off figures
    # separate already: no curves against them.
    axes = [c for c in setting["grid_columns"] if not c.startswith("switching_")]
    axes += ["dt"] if len(setting["dt"]) > 1 else []
    for x in axes:
        figures[f"{x}_triggers"] = parameter_curves(summary, x, setting)
        if agents is not None and len(agents):
            events = agent_curve_table(agents, summary, setting["grid_columns"], seed=seed)
            figures[f"{x}_agent1_events"] = parameter_curves(
                events, x, setting, column="events_ok", ylabel="broadcasts of agent 1 (events R)")
    return {name: fig for name, fig in figures.items() if fig is not None}


def save_figure(fig, out_dir, stem) -> list[str]:
    """`stem`.png (DPI, 256-colour palette) and `stem`.svg in `out_dir`; the file names."""
    from ..reports.figures import save

    save(fig, out_dir / f"{stem}.png", dpi=DPI)
    # The SVG keeps the layout that drawing the PNG computed: the constrained layout
    # is about a third of a figure's drawing time (it measures every text), and the
    # axes then sit where they sit in the PNG.
    engine = fig.get_layout_engine()
    fig.set_layout_engine("none")
    try:
        # Text stays text in the SVG (a third of the size of glyphs drawn as paths).
        with matplotlib.rc_context({"svg.fonttype": "none", "svg.hashsalt": "etc-jax"}):
            fig.savefig(out_dir / f"{stem}.svg", format="svg", metadata={"Date": None})
    finally:
        fig.set_layout_engine(engine)
    return _file_names(stem)


def _file_names(stem):
    return [f"{stem}.png", f"{stem}.svg"]


# Below this many figures per process, saving them here is quicker than starting
# another interpreter (about 3 s: it imports etc_jax, hence JAX, to unpickle them).
FIGURES_PER_PROCESS = 6


def save_figures(figures: dict, out_dir, processes: int | None = None) -> list[str]:
    """`save_figure` for every (stem -> Figure) of `figures`; the file names, in order.

    Drawing is most of a large sweep's time after its chunks (the Monte Carlo's 18
    figures: about 50 s, matplotlib's text layout mostly) and runs in one thread, so
    with `processes` > 1 the figures are pickled and shared out by size: this
    process draws one share, `processes - 1` fresh interpreters
    (`python -m etc_jax.sweep._figure_worker`) the others. Fresh interpreters, not
    `multiprocessing`: its start methods re-import the caller's main script, which
    would rerun a user's script that has no `if __name__ == "__main__"` guard.
    Default: the CPU count, at most one process per FIGURES_PER_PROCESS figures. The
    files are the same either way (tests/test_sweep_outputs.py).
    """
    out_dir = Path(out_dir)
    if processes is None:
        processes = min(os.cpu_count() or 1, len(figures) // FIGURES_PER_PROCESS)
    if processes <= 1:
        return [name for stem, fig in figures.items() for name in save_figure(fig, out_dir, stem)]
    pickled = {stem: pickle.dumps(fig) for stem, fig in figures.items()}
    # Largest first onto the lightest share (a pickle's size stands for its drawing time).
    shares = [[] for _ in range(processes)]
    for stem in sorted(pickled, key=lambda s: -len(pickled[s])):
        min(shares, key=lambda share: sum(len(pickled[s]) for s in share)).append(stem)
    package_root = str(Path(__file__).resolve().parents[2])
    env = dict(os.environ, PYTHONPATH=os.pathsep.join(filter(None, [package_root, os.environ.get("PYTHONPATH")])))
    with tempfile.TemporaryDirectory(prefix="etc-jax-figures-") as tmp:
        workers = []
        for k, share in enumerate(shares[1:]):
            job = Path(tmp) / f"share{k}.pickle"
            job.write_bytes(pickle.dumps((str(out_dir.resolve()), [(stem, pickled[stem]) for stem in share])))
            workers.append(subprocess.Popen([sys.executable, "-m", "etc_jax.sweep._figure_worker", str(job)],
                                            env=env, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE))
        for stem in shares[0]:
            save_figure(figures[stem], out_dir, stem)
        for worker in workers:
            _, err = worker.communicate()
            if worker.returncode != 0:
                raise RuntimeError(f"saving figures in a worker process failed: {err.decode().strip()}")
    return [name for stem in figures for name in _file_names(stem)]


def _one_effect(runs, x):
    """The runs where every channel effect but `x` is off (at its smallest value)."""
    pick = runs[x].notna()
    for other in CHANNEL_AXES:
        if other != x and other in runs:
            pick &= runs[other] == runs[other].min()
    return runs[pick]


def channel_curve(runs: pd.DataFrame, x: str):
    """Against one channel effect (the others off): settled rate, median broadcasts
    per agent among settled runs, and median minimum inter-event time, per
    mechanism and topology."""
    if x not in runs:
        return None
    table = _one_effect(runs, x)
    if table[x].nunique() < 2:
        return None
    fig = Figure(figsize=(15, 6.0), layout="constrained")
    axes = fig.subplots(1, 3, sharex=True)
    mechanisms = list(dict.fromkeys(table["mechanism"]))
    colour = _colours(mechanisms)
    styles = dict(zip(sorted(table["topology"].unique()), ["-", "--", ":", "-."]))
    settled = table[table["settled"].astype(bool)]
    for (mech, topology), group in table.groupby(["mechanism", "topology"]):
        style = dict(color=colour[mech], ls=styles.get(topology, "-"), marker="o", ms=4,
                     label=f"{mech}, {topology}")
        rate = group.groupby(x)["settled"].mean()
        axes[0].plot(rate.index, rate.to_numpy(), **style)
        ok = settled[(settled["mechanism"] == mech) & (settled["topology"] == topology)]
        if len(ok):
            per_agent = (ok["triggers_total"] / ok["agents"]).groupby(ok[x]).median()
            axes[1].plot(per_agent.index, per_agent.to_numpy(), **style)
        # Only runs that did not diverge: a diverged run stops broadcasting, and its gaps
        # before the blow-up say nothing about the rule (as broadcasts use settled runs).
        alive = group[~group["diverged"].astype(bool)]
        gap = alive.assign(gap=alive["min_inter_event"].replace(np.inf, np.nan)).groupby(x)["gap"].median()
        axes[2].plot(gap.index, gap.to_numpy(), **style)
    dt = table["dt"].min()
    axes[2].axhline(dt, color="k", lw=0.8, ls=":", label=f"grid step dt = {dt:g} s")
    axes[0].set_ylabel("settled rate (fraction of runs)")
    axes[0].set_ylim(-0.03, 1.03)
    axes[1].set_ylabel("broadcasts per agent, settled runs (median)")
    axes[2].set_ylabel("minimum inter-event time (s), median of non-diverged runs")
    for ax in axes[1:]:
        ax.set_yscale("log")
    for ax in axes:
        ax.set_xlabel(CHANNEL_AXES[x])
        ax.grid(alpha=0.3)
        values = np.unique(table[x])
        if (values > 0).all():
            ax.set_xscale("log")
        elif values.size > 2 and values[0] == 0:
            # Linear from 0 to the smallest positive value, logarithmic above it.
            ax.set_xscale("symlog", linthresh=values[1])
            ax.set_xlim(0, values[-1] * 1.3)
        _ticks_at(ax, values)
    handles, labels = axes[2].get_legend_handles_labels()
    # Long handles: in the default length a directed topology's dashes hid under the
    # marker, and its entry looked like the undirected one's.
    fig.legend(handles, labels, fontsize=7, loc="outside lower center", ncol=4, handlelength=4.5)
    per_point = table.groupby(["mechanism", "topology", x]).size()
    runs_text = (f"{per_point.min()} runs per point" if per_point.min() == per_point.max()
                 else f"{per_point.min()}-{per_point.max()} runs per point")
    agents = ", ".join(str(n) for n in sorted(table["agents"].unique()))
    horizon = ", ".join(f"{t:g}" for t in sorted(table["T"].unique())) if "T" in table else "?"
    fig.suptitle(f"Robustness against {CHANNEL_AXES[x]}, other channel effects off: T = {horizon} s, "
                 f"N = {agents} agents, dt = {dt:g} s, {runs_text}\nsettled rate over all runs; broadcasts "
                 "per agent over settled runs; minimum inter-event time over runs that did not diverge "
                 "(medians)", fontsize=10)
    return fig


def channel_figures(runs: pd.DataFrame) -> dict:
    """File stem -> Figure: one `channel_curve` per channel effect with several values."""
    figures = {x: channel_curve(runs, x) for x in CHANNEL_AXES}
    return {name: fig for name, fig in figures.items() if fig is not None}
