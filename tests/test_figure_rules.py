"""Figures a reader cannot misread, checked on the figure objects (no simulation):
the grid axis shows where the points are, a mechanism that never settles is grey
and says so, legend entries are the lines drawn, a log axis spans a decade with
three labelled ticks (else it is linear), a label left out is named in its panel,
and a point with runs flagged at the event cap has its own marker and share."""

import numpy as np
import pandas as pd
import pytest
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.colors import to_rgba

from etc_jax.sweep import plots
import synthetic_points as P


def drawn(fig):
    FigureCanvasAgg(fig).draw()
    return fig.canvas.get_renderer()


def labelled_ticks(ax, renderer, axis="y"):
    """(value, text) of the ticks with a visible label inside the axis's view."""
    which = ax.yaxis if axis == "y" else ax.xaxis
    low, high = sorted(ax.get_ylim() if axis == "y" else ax.get_xlim())
    return [(t.get_loc(), t.label1.get_text()) for t in which.get_major_ticks()
            if t.label1.get_visible() and t.label1.get_text() and low <= t.get_loc() <= high]


def grey(colour):
    r, g, b, _ = to_rgba(colour)
    return r == g == b


def curves(ax, name):
    return [line for line in ax.get_lines() if line.get_label().split(" (")[0].split(":")[0] == name]


# -- the grid axis -------------------------------------------------------------------------


def test_the_rho_axis_shows_where_the_points_are_and_marks_zero():
    # rho in {0.01, ..., 1}: every count drawn lies in 0.01-0.1 (rho = 1 diverged). On a
    # linear 0-1 axis those points filled its first tenth.
    fig = plots.parameter_curves(P.issue_block(), "rho", P.SETTING)
    renderer = drawn(fig)
    top, rates = fig.axes[:2]
    (ct,) = [line for line in top.get_lines() if line.get_label() == "ct"]
    x = np.asarray(ct.get_xdata(), float)[np.isfinite(np.asarray(ct.get_ydata(), float))]
    assert x.min() == 0.01 and x.max() == 0.1
    pixels = top.transData.transform(np.c_[x, np.ones_like(x)])[:, 0]
    box = top.get_window_extent(renderer)
    assert (pixels.max() - pixels.min()) / box.width > 0.3
    # Ticked at every value run, and at 0.
    assert [text for _, text in labelled_ticks(rates, renderer, "x")] == ["0", "0.01", "0.02", "0.05", "0.1", "1"]
    # Neighbouring grid values stay apart (on a linear axis 0.01 and 0.02 were 4 pixels apart).
    gaps = np.diff(np.sort(pixels))
    assert gaps.min() > 0.08 * box.width


def test_a_grid_within_a_decade_is_linear_from_zero():
    block = P.table([P.point("ct", r, settled=50, triggers=1000.0 / r) for r in (0.1, 0.2, 0.3)]
                    + [P.point("open_loop", triggers=0.0)])
    fig = plots.parameter_curves(block, "rho", P.SETTING)
    renderer = drawn(fig)
    rates = fig.axes[1]
    assert rates.get_xscale() == "linear" and rates.get_xlim()[0] <= 0
    assert [t for _, t in labelled_ticks(rates, renderer, "x")] == ["0", "0.1", "0.2", "0.3"]


# -- a mechanism that never settles ----------------------------------------------------------


def test_a_reference_that_never_settles_is_grey_and_says_so():
    # The adaptive ETM's 12 broadcasts were the lowest line, in colour: the best-looking
    # rule, its failure only in the legend text.
    fig = plots.parameter_curves(P.issue_block(), "rho", P.SETTING)
    top = fig.axes[0]
    for name in ("adaptive", "open_loop"):
        (line,) = curves(top, name)
        assert grey(line.get_color()) and "never settles" in line.get_label(), line.get_label()
    (ct,) = [line for line in top.get_lines() if line.get_label() == "ct"]
    assert not grey(ct.get_color())


def test_a_curve_that_never_settles_is_grey_in_its_panel_and_in_the_legend():
    block = P.table([P.point("ct", r, settled=0, triggers=50.0 / r) for r in (0.01, 0.1, 0.5)]
                    + [P.point("adaptive", settled=40, triggers=300.0)])
    fig = plots.parameter_curves(block, "rho", P.SETTING)
    top, rates = fig.axes[:2]
    (ct,) = curves(top, "ct")
    assert grey(ct.get_color()) and ct.get_label() == "ct (never settles)"
    (adaptive,) = curves(top, "adaptive")
    assert not grey(adaptive.get_color()) and "never settles" not in adaptive.get_label()
    entries = {t.get_text(): h for t, h in zip(fig.legends[0].get_texts(), fig.legends[0].legend_handles)}
    assert grey(entries["ct (never settles)"].get_color())
    assert "never settles here: ct" in rates.get_xlabel()


def test_curves_greyed_together_keep_markers_of_their_own():
    # step_size_check: no rule settles, every curve grey and dotted; told apart by
    # their markers, in the panel and in the legend.
    block = P.table([P.point("ct", r, settled=0, triggers=50.0 / r) for r in (0.01, 0.1, 0.5)]
                    + [P.point("open_loop", r, settled=0, triggers=1.0) for r in (0.01, 0.1, 0.5)])
    fig = plots.parameter_curves(block, "rho", P.SETTING)
    top = fig.axes[0]
    shapes = {}
    for line in top.get_lines():
        if line.get_linestyle() == "None" and line.get_markerfacecolor() != "none" and len(line.get_xdata()):
            shapes.setdefault(line.get_color(), set()).add(line.get_marker())
    assert len(shapes) == 2 and all(len(s) == 1 for s in shapes.values())
    (a,), (b,) = shapes.values()
    assert a != b
    entries = {t.get_text(): h for t, h in zip(fig.legends[0].get_texts(), fig.legends[0].legend_handles)}
    assert entries["ct (never settles)"].get_marker() != entries["open_loop (never settles)"].get_marker()


# -- legend entries are the lines drawn -----------------------------------------------------


def test_the_rates_panel_legend_shows_the_reference_line_as_drawn_and_on_top():
    block = P.issue_block()
    block.loc[block["mechanism"] == "adaptive", ["settled_count", "settled_rate"]] = [16, 0.25]
    fig = plots.parameter_curves(block, "rho", P.SETTING)
    rates = fig.axes[1]
    legend = rates.get_legend()
    entry = {t.get_text(): h for t, h in zip(legend.get_texts(), legend.legend_handles)}["adaptive settled (25 %)"]
    (line,) = [line for line in rates.get_lines() if line.get_label() == "adaptive settled (25 %)"]
    assert to_rgba(entry.get_color()) == to_rgba(line.get_color())
    assert entry.get_linestyle() == line.get_linestyle()
    assert np.allclose(line.get_ydata(), 0.25)
    # Above every curve of the panel: at 0 it hid under a curve's settled rate.
    assert line.get_zorder() > max(other.get_zorder() for other in rates.get_lines() if other is not line)


def test_every_reference_entry_of_a_panel_is_a_line_of_that_panel():
    fig = plots.parameter_curves(P.issue_block(), "rho", P.SETTING)
    top = fig.axes[0]
    legend = top.get_legend()
    lines = {line.get_label(): line for line in top.get_lines()}
    for text, handle in zip(legend.get_texts(), legend.legend_handles):
        line = lines[text.get_text()]
        assert to_rgba(handle.get_color()) == to_rgba(line.get_color()) and handle.get_linestyle() == line.get_linestyle()


# -- count axes -----------------------------------------------------------------------------


def _count_axes(fig):
    renderer = drawn(fig)
    return [(ax, labelled_ticks(ax, renderer)) for ax in fig.axes if ax.get_visible() and ax.axison
            and ax.get_ylabel().startswith("broadcasts")]


def _check_log_rule(ax, ticks):
    """A log axis spans a decade with three labelled ticks; a 0 tick is not a decade's width away."""
    if ax.get_yscale() not in ("log", "symlog"):
        return
    low, high = ax.get_ylim()
    values = [v for v, _ in ticks]
    positive = [v for v in values if v > 0]
    assert high / max(low, min(positive)) >= 10, (low, high)
    assert len(positive) >= 3, ticks
    if ax.get_yscale() == "symlog" and 0.0 in values:
        y = lambda v: ax.transData.transform((0, v))[1]  # noqa: E731
        decade = y(10 * positive[0]) - y(positive[0])
        assert y(positive[0]) - y(0.0) < 0.5 * decade


@pytest.mark.parametrize("counts", [(86000.0, 120000.0), (0.0, 86000.0, 120000.0), (0.0, 12.0, 2000.0, 90000.0),
                                    (30.0, 300.0), (0.0, 5.0)])
def test_a_log_count_axis_spans_a_decade_with_three_labels_else_it_is_linear(counts):
    rows = [P.point("ct", 0.01 * (i + 1), settled=40, triggers=c, settling=1.0 + i) for i, c in enumerate(counts)]
    block = P.table(rows)
    for fig in (plots.tradeoff(block, P.SETTING, "t"), plots.parameter_curves(block, "rho", P.SETTING)):
        checked = _count_axes(fig)
        assert checked
        for ax, ticks in checked:
            _check_log_rule(ax, ticks)
            positive = [c for c in counts if c > 0]
            if max(positive) < 10 * min(positive):
                assert ax.get_yscale() == "linear", (counts, ax.get_yscale())
                assert len(ticks) >= 3


def test_the_issue_block_has_no_misleading_count_axis():
    block = P.issue_block()
    for fig in (plots.tradeoff(block, P.SETTING, "t"), plots.parameter_curves(block, "rho", P.SETTING)):
        for ax, ticks in _count_axes(fig):
            _check_log_rule(ax, ticks)


# -- labels left out, flagged points ---------------------------------------------------------


def test_labels_left_out_for_room_are_named_under_their_panel():
    rows = [P.point("ct", 0.01 * (i + 1), settled=0, triggers=1000.0 + i) for i in range(12)]
    rows += [P.point("open_loop", settled=32, triggers=t) for t in (10.0, 1e5)]
    fig = plots.tradeoff(P.table(rows), dict(P.SETTING, mechanisms=["ct", "open_loop"]), "g, N = 4")
    drawn(fig)
    left = fig.axes[0]
    hidden = [t.get_text() for t in left.texts if not t.get_visible()]
    assert hidden, "crowded: some labels are left out"
    note = left.get_xlabel().split("labels left out for room:", 1)[1].replace("\n", " ")
    named = [part.strip() for part in note.split(",")]
    assert sorted(named) == sorted(hidden)


def test_a_tradeoff_point_with_flagged_runs_has_its_own_marker_and_its_share():
    fig = plots.tradeoff(P.issue_block(), P.SETTING, "t")
    left, right = fig.axes[:2]
    markers = {}
    for container in left.containers:
        line = container.lines[0]
        markers[(float(line.get_xdata()[0]), float(line.get_ydata()[0]))] = line.get_marker()
    assert markers[(40 / 64, 6000.0)] == plots.FLAGGED_MARKER
    assert sum(m == plots.FLAGGED_MARKER for m in markers.values()) == 1
    texts = [t.get_text() for t in left.texts + right.texts]
    assert "rho=0.05 (16 % flagged)" in texts and "rho=0.05 (62 % settled, 16 % flagged)" in texts
    assert not any("flagged" in t for t in texts if not t.startswith("rho=0.05"))
    assert any("flagged at the event cap" in t.get_text() for t in fig.legends[0].get_texts())


def test_a_tradeoff_legend_explains_only_what_is_drawn():
    # The stiff sweep's figure: one rule drawn; one whose every run diverged (and hit
    # the cap on the way) is named under the panel, not in the legend, and neither the
    # cross of a mostly diverged point nor the star of a flagged one is drawn.
    block = P.table([P.point("adaptive", count=64, diverged=64, flagged=58, step=64),
                     P.point("ct", 0.1, count=64, diverged=5, triggers=50000.0)])
    fig = plots.tradeoff(block, P.SETTING, "t")
    entries = [t.get_text() for t in fig.legends[0].get_texts()]
    assert entries == ["ct"], entries
    assert "adaptive" in fig.axes[0].get_xlabel()


def test_a_curve_point_with_flagged_runs_is_ringed_and_its_share_given():
    fig = plots.parameter_curves(P.issue_block(), "rho", P.SETTING)
    top, rates = fig.axes[:2]
    rings = [line for line in top.get_lines() if line.get_marker() == "o" and line.get_markerfacecolor() == "none"]
    assert len(rings) == 1 and list(rings[0].get_xdata()) == [0.05]
    assert "ct at rho = 0.05 (16 %)" in rates.get_xlabel().replace("\n", " ")


@pytest.mark.parametrize("dts, scale", [([0.001, 0.002], "linear"), ([0.00025, 0.001, 0.004], "log")])
def test_a_dt_axis_is_logarithmic_only_over_a_decade(dts, scale):
    setting = dict(P.SETTING, dt=dts)
    block = pd.concat([P.table([P.point("ct", 0.1, settled=40, triggers=1000.0, dt=d),
                                P.point("adaptive", settled=40, triggers=20.0, dt=d)]) for d in dts])
    fig = plots.parameter_curves(block, "dt", setting)
    renderer = drawn(fig)
    top, rates = fig.axes[:2]
    assert top.get_xscale() == rates.get_xscale() == scale
    assert [float(v) for v, _ in labelled_ticks(rates, renderer, "x")] == dts
