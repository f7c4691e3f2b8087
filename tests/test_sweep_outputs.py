"""What a sweep hands its reader: the console command (from another directory),
validation errors (one line, file and key, exit 2), Ctrl-C (one line, exit 130,
resumable), `load_sweep`, `--replot`, and the plotting and report helpers on small
hand-made tables."""

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.text import Text

import etc_jax as ej
from etc_jax.sweep import labels, plots
from etc_jax.sweep.report import STEP_LIMIT, _step_sentence

ROOT = Path(__file__).resolve().parents[1]
ENV = {**os.environ, "PYTHONPATH": str(ROOT), "JAX_PLATFORMS": "cpu"}
CLI = [sys.executable, "-m", "benchmarks.cli"]

SMALL = ('name = "small"\nseed = 2\nreplicates = 16\nT = 1.0\ndt = 0.001\nchunk = 8\n'
         '[topology]\nfamily = "paper:G1"\n'
         '[[mechanism]]\nkind = "adaptive"\n'
         '[[mechanism]]\nkind = "constant_threshold"\ngrid = { rho = [0.05, 0.2] }\n')


def cli(args, cwd, **kwargs):
    return subprocess.run(CLI + list(args), cwd=cwd, env=ENV, capture_output=True, text=True, timeout=600,
                          **kwargs)


def tables(out):
    return {name: pd.read_csv(out / f"{name}.csv") for name in ("runs", "agents", "summary")}


# -- the console command -------------------------------------------------------------------


def test_help_lists_the_shipped_configs_and_the_config_reference(tmp_path):
    top = cli(["--help"], tmp_path)
    assert top.returncode == 0
    for text in ("sweep", "paper", "tune", "perf", "conditioning", "monte_carlo", "paper_rho_curve", "docs/config.md"):
        assert text in top.stdout, text
    sweep = cli(["sweep", "--help"], tmp_path)
    assert sweep.returncode == 0 and "monte_carlo" in sweep.stdout and "docs/config.md" in sweep.stdout
    # A battery's case files are not configs to sweep: the listings name the battery.
    assert "battery/v1/" not in top.stdout and "battery/v1/" not in sweep.stdout
    assert "shipped batteries (etc-jax score --battery NAME): v1" in top.stdout


@pytest.mark.parametrize("command, some_options", [
    ("paper", {"--out", "--seed", "--T", "--replicates", "--lmi-steps", "--lmi-starts"}),
    ("conditioning", {"--out", "--copies", "--T", "--ulps", "--events"})])
def test_command_help_gives_every_option_its_default(tmp_path, command, some_options):
    text = cli([command, "--help"], tmp_path).stdout
    options = [w for w in text.split() if w.startswith("--") and w != "--help"]
    assert some_options <= set(options)
    # argparse prints "(default: ...)" once per documented option
    assert text.count("(default:") == len(set(options))


def test_sweep_runs_from_another_directory_and_finds_shipped_configs_by_name(interrupted_and_resumed, tmp_path):
    # The fixture's uninterrupted run: `sweep small.toml --quiet` in a temporary folder
    # (not the repository), default output folder results/small.
    out = interrupted_and_resumed[0] / "results" / "small"
    for name in ("runs.csv", "agents.csv", "summary.csv", "meta.json", "REPORT.md",
                 "rho_triggers.png", "rho_triggers.svg", "tradeoff_paper_G1_N6.png"):
        assert (out / name).is_file(), name
    # A shipped config by name (replotting an empty folder: no simulation, a clear error).
    missing = cli(["sweep", "monte_carlo", "--replot", "--out", "nowhere"], tmp_path)
    assert missing.returncode == 2
    assert missing.stderr.strip().count("\n") == 0 and "nowhere/summary.csv: not found" in missing.stderr
    unknown = cli(["sweep", "no_such_config"], tmp_path)
    assert unknown.returncode == 2 and "not a shipped config" in unknown.stderr and "monte_carlo" in unknown.stderr


# -- validation before compute -------------------------------------------------------------


BAD_CONFIGS = {
    "string_rho": (SMALL.replace('grid = { rho = [0.05, 0.2] }', 'rho = "0.05"'),
                   "string_rho.toml: mechanism[1].rho must be a number"),
    "period": (SMALL + '[[mechanism]]\nkind = "periodic"\nperiod = 0.0105\n',
               "period.toml: mechanism[2].period (periodic): Periodic.period must be a multiple of the step dt"),
    "no_topology": (SMALL.replace('[topology]\nfamily = "paper:G1"\n', ''), "no_topology.toml: topology is required"),
    # Found when the rule is bound to its scenarios: a traceback after other chunks, before.
    "no_default_gain": (SMALL.replace('family = "paper:G1"\n',
                                      'family = "paper:G1"\n[dynamics]\nmodel = "van_der_pol"\n'),
                        "no_default_gain.toml: mechanism[1].gain is required (constant_threshold): VanDerPol's f has "
                        "no global Lipschitz constant"),
}


@pytest.mark.parametrize("name", sorted(BAD_CONFIGS))
def test_config_errors_are_one_line_naming_file_and_key_with_exit_2(tmp_path, name):
    text, expected = BAD_CONFIGS[name]
    (tmp_path / f"{name}.toml").write_text(text)
    done = cli(["sweep", f"{name}.toml"], tmp_path)
    assert done.returncode == 2
    assert done.stderr.strip() == "error: " + done.stderr.strip()[len("error: "):]
    assert len(done.stderr.strip().splitlines()) == 1, done.stderr
    assert expected in done.stderr
    assert not (tmp_path / "results").exists()  # nothing was computed or written


@pytest.mark.parametrize("value", ["0.05", ["0.05", 0.1], True])
def test_python_arguments_of_the_wrong_type_are_a_clear_error(value):
    with pytest.raises(ValueError) as err:
        ej.ConstantThresholdETM(rho=value)
    assert str(err.value) == f"ConstantThresholdETM.rho must be a number or an array of numbers, got {value!r}"
    with pytest.raises(ValueError, match=r"^Periodic.period must be a number"):
        ej.Periodic(period="0.01")


# -- Ctrl-C, resume, load_sweep, replot ------------------------------------------------------


@pytest.fixture(scope="module")
def interrupted_and_resumed(tmp_path_factory):
    """A sweep sent SIGINT once a chunk is on disk, then rerun; and an uninterrupted one
    into the default folder results/small. The three share a compilation cache: the
    other two load what the first compiled (the same machine code, tables equal bit
    for bit)."""
    root = tmp_path_factory.mktemp("sigint")
    (root / "small.toml").write_text(SMALL)
    command = CLI + ["sweep", "small.toml", "--out", "out"]
    # The interrupted run waits after its first chunk until the Ctrl-C comes (held_sweep.py).
    held = [sys.executable, str(ROOT / "tests" / "held_sweep.py"), "small.toml", "--out", "out"]
    env = {**ENV, "JAX_COMPILATION_CACHE_DIR": str(root / "xla-cache"),
           "JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS": "0"}
    # held_sweep.py restores Python's Ctrl-C handler itself (a test run in the background
    # has SIGINT ignored, and children inherit that).
    proc = subprocess.Popen(held, cwd=root, env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    deadline = time.time() + 300
    while time.time() < deadline and proc.poll() is None and not list(root.glob("out/chunks/*/*.runs.csv")):
        time.sleep(0.05)
    assert proc.poll() is None, "the sweep ended before it could be interrupted: " + proc.stderr.read()
    proc.send_signal(signal.SIGINT)
    _, stderr = proc.communicate(timeout=300)
    interrupted = (proc.returncode, stderr, len(list(root.glob("out/chunks/*/*.runs.csv"))))
    resumed = subprocess.run(command, cwd=root, env=env, capture_output=True, text=True, timeout=600)
    fresh = subprocess.run(CLI + ["sweep", "small.toml", "--quiet"], cwd=root, env=env,
                           capture_output=True, text=True, timeout=600)
    assert resumed.returncode == 0 and fresh.returncode == 0, resumed.stderr + fresh.stderr
    return root, interrupted, resumed


def test_ctrl_c_is_one_line_exit_130_and_rerunning_resumes(interrupted_and_resumed):
    root, (code, stderr, kept), resumed = interrupted_and_resumed
    assert code == 130
    assert "Traceback" not in stderr
    last = stderr.strip().splitlines()[-1]
    assert last.startswith(f"interrupted: {kept} of 6 chunks of small are kept in ")
    assert last.endswith("rerun the same command to resume")
    assert kept == 1
    # Progress of the resumed run: reused chunks, a rate, never nan; said before the first chunk.
    lines = resumed.stderr.splitlines()
    assert lines[0] == f"small: 6 chunks of 48 scenarios, {kept} already finished (reused)"
    assert "nan" not in resumed.stderr and "compiling" in resumed.stderr
    assert f"6/6 chunks ({kept} reused)" in resumed.stderr and "scenarios/s" in resumed.stderr
    a, b = tables(root / "out"), tables(root / "results" / "small")
    for name in a:
        pd.testing.assert_frame_equal(a[name], b[name], check_exact=True, obj=name)


def test_load_sweep_returns_the_tables_and_meta(interrupted_and_resumed):
    root = interrupted_and_resumed[0]
    loaded = ej.load_sweep(root / "out")
    on_disk = tables(root / "out")
    for name in ("runs", "agents", "summary"):
        pd.testing.assert_frame_equal(getattr(loaded, name), on_disk[name], obj=name)
    assert loaded.meta["config"]["name"] == "small" and loaded.meta["scenarios"] == 16 * 3
    assert len(loaded.runs) == 16 * 3 and len(loaded.agents) == 16 * 3 * 6
    with pytest.raises(ValueError, match=r"nowhere/summary.csv: not found"):
        ej.load_sweep(root / "nowhere")


def test_replot_redraws_figures_and_report_from_the_tables(interrupted_and_resumed):
    root = interrupted_and_resumed[0]
    out = root / "out"
    for path in list(out.glob("*.png")) + list(out.glob("*.svg")) + [out / "REPORT.md"]:
        path.unlink()
    done = cli(["sweep", "small.toml", "--out", "out", "--replot"], root)
    assert done.returncode == 0, done.stderr
    for name in ("rho_triggers.png", "rho_agent1_events.svg", "tradeoff_paper_G1_N6.png", "REPORT.md"):
        assert (out / name).is_file(), name
    report = (out / "REPORT.md").read_text()
    assert "### paper:G1, N = 6" in report and "T = 1 s, dt = 0.001 s, 16 runs per point, float32" in report
    # The figures show the tables (tests/figure_data.py).
    import figure_data

    assert figure_data.check_sweep_figures(out, plots) == ["rho_agent1_events", "rho_triggers",
                                                           "tradeoff_paper_G1_N6"]


# -- plotting and report helpers on hand-made tables --------------------------------------------


def synthetic_summary():
    """One block: a grid over rho where the middle point mostly diverged, a
    reference that never settles, and an open loop with no broadcasts."""
    rows = []
    base = dict(topology="g", agents=4, dt=0.001, count=10)
    for rho, median, settled, diverged in ((0.1, 500.0, 0.9, 0.0), (0.2, 40.0, 0.1, 0.7), (0.3, 200.0, 0.4, 0.2)):
        rows.append(dict(base, mechanism="ct", rho=rho, triggers_ok_median=median, settled_rate=settled,
                         diverged_rate=diverged))
    rows.append(dict(base, mechanism="adaptive", rho=np.nan, triggers_ok_median=12.0, settled_rate=0.0,
                     diverged_rate=0.0))
    rows.append(dict(base, mechanism="open", rho=np.nan, triggers_ok_median=0.0, settled_rate=0.0,
                     diverged_rate=0.0))
    frame = pd.DataFrame(rows)
    frame["triggers_ok_ci_low"] = frame["triggers_ok_median"] * 0.9
    frame["triggers_ok_ci_high"] = frame["triggers_ok_median"] * 1.1
    frame["settled_count"] = (frame["settled_rate"] * 10).round().astype(int)
    frame["diverged_count"] = (frame["diverged_rate"] * 10).round().astype(int)
    for name in ("settled", "diverged"):
        frame[f"{name}_rate_low"] = (frame[f"{name}_rate"] - 0.1).clip(0, 1)
        frame[f"{name}_rate_high"] = (frame[f"{name}_rate"] + 0.1).clip(0, 1)
    for prefix in ("triggers_settled", "settling_time"):
        frame[f"{prefix}_median"] = np.where(frame["settled_count"] > 0, 5.0, np.nan)
        frame[f"{prefix}_ci_low"] = frame[f"{prefix}_median"] - 1
        frame[f"{prefix}_ci_high"] = frame[f"{prefix}_median"] + 1
    return frame


SETTING = {"name": "synthetic", "T": 2.0, "dt": [0.001], "dtype": "float64", "method": "rk4", "tol": 0.01,
           "replicates": 10, "reference": "adaptive", "grid_columns": ["rho"],
           "mechanisms": ["adaptive", "ct", "open"]}


def test_broken_curve_leaves_a_gap_at_a_majority_diverged_point():
    x, y = plots.broken_curve([0.1, 0.2, 0.3], [500.0, 40.0, 200.0], [0.0, 0.7, 0.2])
    assert np.array_equal(x, [0.1, 0.2, 0.3])
    assert y[0] == 500.0 and np.isnan(y[1]) and y[2] == 200.0
    # exactly half diverged is still joined
    assert not np.isnan(plots.broken_curve([1, 2], [1.0, 2.0], [0.0, 0.5])[1]).any()


def test_parameter_curve_never_joins_across_a_majority_diverged_point_and_labels_the_reference():
    fig = plots.parameter_curves(synthetic_summary(), "rho", SETTING)
    top = fig.axes[0]
    curve = next(line for line in top.get_lines() if line.get_label() == "ct")
    y = np.asarray(curve.get_ydata(), float)
    assert y[0] == 500.0 and np.isnan(y[1]) and y[2] == 200.0
    # The gap is shaded, one column around rho = 0.2 only, and named in the figure's legend.
    (span,) = top.patches
    low, high = span.get_x(), span.get_x() + span.get_width()
    assert 0.1 < low < 0.2 < high < 0.3
    assert any(t.get_text().startswith("more than 50 % of a drawn curve's") for t in fig.legends[0].get_texts())
    labels = [line.get_label() for line in top.get_lines()]
    # Neither settles in any run: each line says so (issue 37, a mechanism that never settles).
    assert "adaptive (reference, never settles): median 12, settled 0 %, diverged 0 %" in labels
    assert any(label.startswith("open (never settles): median 0,") for label in labels)
    title = fig._suptitle.get_text()
    assert "T = 2 s, dt = 0.001 s, 10 runs per point, float64" in title
    # the rates panel below: settled and diverged rates of every grid point
    rates = [np.asarray(line.get_ydata(), float) for line in fig.axes[1].get_lines()]
    assert any(np.allclose(r, [0.9, 0.1, 0.4]) for r in rates if r.size == 3)
    assert any(np.allclose(r, [0.0, 0.7, 0.2]) for r in rates if r.size == 3)


def test_parameter_curves_colour_each_grid_value_apart_and_put_the_curves_legend_below():
    # Against dt, with rho a second grid column: three curves of one mechanism, each its
    # own shade, named once in the figure's legend (not in a panel's, which holds only
    # reference lines); rho = 0.2 diverges at every dt, so it is named as not drawn.
    two = dict(SETTING, dt=[0.001, 0.002])
    fig = plots.parameter_curves(pd.concat([synthetic_summary().assign(dt=d) for d in two["dt"]]), "dt", two)
    curves = {line.get_label(): line.get_color() for line in fig.axes[0].get_lines()
              if line.get_label().startswith("ct rho=")}
    assert sorted(curves) == ["ct rho=0.1", "ct rho=0.2", "ct rho=0.3"]
    assert len(set(curves.values())) == 3
    (legend,) = fig.legends
    labels = [t.get_text() for t in legend.get_texts()]
    assert labels[:3] == ["ct rho=0.1", "ct rho=0.2 (not drawn: more than 50 % diverged at every point)",
                          "ct rho=0.3"]
    # A curve not drawn shades no column: shading every dt would say nothing of the curves shown.
    assert not fig.axes[0].patches and not any(label.startswith("more than 50 %") for label in labels)
    # Every mechanism runs at every dt here, so no reference lines: no legend in the panel.
    assert fig.axes[0].get_legend() is None


def test_a_curve_with_no_point_in_one_panel_is_named_under_it_and_shades_nothing_there():
    # Block h: the ct curve diverges at every rho there, while block g draws it.
    base = synthetic_summary()
    gone = base.assign(topology="h")
    gone.loc[gone["mechanism"] == "ct", "diverged_rate"] = 0.9
    fig = plots.parameter_curves(pd.concat([base, gone]), "rho", SETTING)
    top_g, top_h, rates_g, rates_h = fig.axes  # a row of axes after another
    assert [top_g.get_title(), top_h.get_title()] == ["g, N = 4", "h, N = 4"]
    assert len(top_g.patches) == 1 and not top_h.patches
    assert rates_g.get_xlabel() == "rho"
    assert rates_h.get_xlabel() == "rho\nnot drawn here, more than 50 % diverged at every point: ct"
    # Drawn in some panel, so the legend does not call it not drawn.
    assert "ct" in [t.get_text() for t in fig.legends[0].get_texts()]


def test_channel_curves_tick_every_value_run_and_tell_a_digraph_from_a_graph_in_the_legend():
    # Two mechanisms on a graph and a digraph against delay 0, 0.004, 0.01, 0.05: the
    # settled rate is the mean of the runs' flags, per delay.
    rows = []
    for mech in ("ct", "adaptive"):
        for topology in ("er", "er_directed"):
            for delay in (0.0, 0.004, 0.01, 0.05):
                for r in range(4):
                    rows.append(dict(mechanism=mech, topology=topology, channel_delay=delay, replicate=r,
                                     settled=r < (2 if delay else 4), diverged=False, triggers_total=60,
                                     agents=6, min_inter_event=0.01, dt=0.002, T=10.0))
    fig = plots.channel_curve(pd.DataFrame(rows), "channel_delay")
    rate, per_agent, gap = fig.axes
    for ax in fig.axes:
        np.testing.assert_array_equal(ax.get_xticks(), [0.0, 0.004, 0.01, 0.05])
        assert ax.get_xticks(minor=True).size == 0
    FigureCanvasAgg(fig).draw()
    assert [t.get_text() for t in rate.get_xticklabels()] == ["0", "0.004", "0.01", "0.05"]
    line = next(line for line in rate.get_lines() if line.get_label() == "ct, er")
    np.testing.assert_array_equal(line.get_ydata(), [1.0, 0.5, 0.5, 0.5])
    (legend,) = fig.legends
    styles = {t.get_text(): h.get_linestyle() for t, h in zip(legend.get_texts(), legend.legend_handles)}
    assert styles["ct, er"] == "-" and styles["ct, er_directed"] == "--"
    # Long enough that the dash pattern shows on either side of the marker (at the
    # default 2.0 the gap lay under it).
    assert legend.handlelength >= 4
    np.testing.assert_array_equal(per_agent.get_lines()[0].get_ydata(), [10.0] * 4)


def test_many_reference_lines_are_named_in_a_row_under_their_panel_not_inside_it():
    # Three reference lines are named inside the panel; a fourth moves their legend into
    # a row of its own under the panel (inside, monte_carlo's nine covered the curves).
    base = synthetic_summary()
    extra = base[base["mechanism"] == "open"].assign(mechanism="periodic", triggers_ok_median=300.0,
                                                     diverged_rate=0.2)
    inside = plots.parameter_curves(pd.concat([base, extra]), "rho", SETTING)
    assert len(inside.axes) == 2 and len(inside.axes[0].get_legend().get_texts()) == 3
    more = pd.concat([base, extra, extra.assign(mechanism="continuous", triggers_ok_median=2000.0)])
    fig = plots.parameter_curves(more, "rho", SETTING)
    top, _, below = fig.axes
    assert top.get_legend() is None and not below.axison
    labels = [t.get_text() for t in below.get_legend().get_texts()]
    assert len(labels) == 4 and "adaptive (reference, never settles): median 12, settled 0 %, diverged 0 %" in labels
    assert "periodic (never settles): median 300, settled 0 %, diverged 20 %" in labels
    # The lines are still drawn in the panel.
    assert sum(line.get_linestyle() == "--" for line in top.get_lines()) == 4


def test_saved_png_keeps_every_colour_of_the_figure_within_a_few_levels(tmp_path):
    # Ten mechanisms' colours beside many anti-aliased shades: each pixel of the palette
    # image within 16 of 255 of the true-colour rendering in every channel (median cut
    # drew a rare olive as orange, 53 away).
    from PIL import Image

    from etc_jax.reports.figures import palette_image, save

    base = synthetic_summary()
    extra = base[base["mechanism"] == "open"]
    names = ["periodic", "continuous", "dynamic", "exponential", "adaptive_local", "floor", "tuned"]
    more = pd.concat([base] + [extra.assign(mechanism=n, triggers_ok_median=10.0 * (i + 2))
                               for i, n in enumerate(names)])
    fig = plots.parameter_curves(more, "rho", dict(SETTING, mechanisms=SETTING["mechanisms"] + names))
    fig.savefig(tmp_path / "true.png", dpi=60)
    with Image.open(tmp_path / "true.png") as image:
        true = np.asarray(image.convert("RGB")).astype(int)
        reduced = palette_image(image)
    assert reduced.mode == "P" and len(reduced.getpalette()) <= 3 * 256
    assert np.abs(np.asarray(reduced.convert("RGB")).astype(int) - true).max() <= 16
    # `save` writes such an image.
    save(fig, tmp_path / "f.png", dpi=60)
    with Image.open(tmp_path / "f.png") as image:
        assert image.mode == "P"
    # More than ten mechanisms: still a colour each.
    assert len(set(plots._colours([str(i) for i in range(20)]).values())) == 20


def test_tradeoff_draws_every_point_and_says_which_never_settled():
    fig = plots.tradeoff(synthetic_summary(), SETTING, "g, N = 4")
    left, right = fig.axes[:2]
    assert "not shown, no run settled: adaptive, open" in right.get_xlabel()
    # each settled point is labelled with its settled rate
    assert {t.get_text() for t in right.texts} == {"rho=0.1 (90 % settled)", "rho=0.2 (10 % settled)",
                                                   "rho=0.3 (40 % settled)"}
    points = [tuple(np.ravel(line.get_xydata())) for line in left.get_lines() if len(line.get_xdata()) == 1]
    assert (0.0, 0.0) in points  # the open loop: settled rate 0, no broadcasts
    assert (0.9, 500.0) in points and (0.0, 12.0) in points


def test_tradeoff_labels_stay_inside_their_panel():
    # Settling times spread over the axis: the latest point sits at its right edge,
    # where a label to its right would be cut (the Monte Carlo's N = 50 figure was).
    frame = synthetic_summary()
    settled = frame["settled_count"] > 0
    frame.loc[settled, "settling_time_median"] = [20.0, 2.0, 10.0]
    frame.loc[settled, "settling_time_ci_low"] = frame.loc[settled, "settling_time_median"] - 0.5
    frame.loc[settled, "settling_time_ci_high"] = frame.loc[settled, "settling_time_median"] + 0.5
    fig = plots.tradeoff(frame, SETTING, "g, N = 4")
    FigureCanvasAgg(fig).draw()
    renderer = fig.canvas.get_renderer()
    for ax in fig.axes[:2]:
        panel = ax.get_window_extent(renderer)
        assert ax.texts and all(text.get_visible() for text in ax.texts)  # room for every label here
        for text in ax.texts:
            box = text.get_window_extent(renderer)
            assert panel.x0 <= box.x0 and box.x1 <= panel.x1, (text.get_text(), box, panel)
    assert "left out" not in fig._suptitle.get_text()


def _crowded_tradeoff(diverged_rates=()):
    """The trade-off figure of twelve grid points of one rule at nearly one place (a
    channel grid where no run settles and every count is alike), the i-th with
    `diverged_rates[i]` of its runs diverged (0 past the end), drawn as saved."""
    rows = [dict(topology="g", agents=4, dt=0.001, count=10, mechanism="ct", rho=0.01 * (i + 1),
                 triggers_ok_median=1000.0 + i, settled_rate=0.0, diverged_rate=0.0) for i in range(12)]
    for row, rate in zip(rows, diverged_rates):
        row["diverged_rate"] = rate
    # Two unlabelled points of another rule span the axis (as the other rules do).
    rows += [dict(rows[0], mechanism="open", rho=np.nan, diverged_rate=0.0, triggers_ok_median=m, settled_rate=0.5)
             for m in (10.0, 1e5)]
    frame = pd.DataFrame(rows)
    for name in ("triggers_ok_ci_low", "triggers_ok_ci_high"):
        frame[name] = frame["triggers_ok_median"]
    frame["settled_count"], frame["diverged_count"] = 0, 0
    for name in ("settled", "diverged"):
        frame[f"{name}_rate_low"], frame[f"{name}_rate_high"] = 0.0, 0.1
    for prefix in ("triggers_settled", "settling_time"):
        for end in ("median", "ci_low", "ci_high"):
            frame[f"{prefix}_{end}"] = np.nan
    fig = plots.tradeoff(frame, dict(SETTING, mechanisms=["ct", "open"]), "g, N = 4")
    FigureCanvasAgg(fig).draw()
    return fig


def test_tradeoff_labels_that_would_overlap_are_left_out_and_the_figure_says_so():
    # The twelve labels were printed over each other. Now no two labels shown overlap,
    # none covers a labelled point's marker, each stays inside its panel, and the
    # title says labels are left out. A label moved a row from its place has a thin
    # line to its point; one in its place has none.
    fig = _crowded_tradeoff()
    renderer = fig.canvas.get_renderer()
    left = fig.axes[0]
    panel = left.get_window_extent(renderer)
    shown = [t for t in left.texts if t.get_visible()]
    assert len(left.texts) == 12 and 2 <= len(shown) < 12
    leaders = [t.arrow_patch.get_visible() for t in shown]
    assert any(leaders) and not all(leaders), leaders
    boxes = [Text.get_window_extent(t, renderer) for t in shown]  # the text, not its leader
    half = plots.MARKER_HALF_POINTS * fig.dpi / 72
    for i, box in enumerate(boxes):
        assert panel.x0 <= box.x0 and box.x1 <= panel.x1 and panel.y0 <= box.y0 and box.y1 <= panel.y1
        assert not any(box.overlaps(other) for other in boxes[:i]), shown[i].get_text()
        for t in left.texts:
            x, y = left.transData.transform(t.xy)
            assert not (box.x0 < x + half and x - half < box.x1 and box.y0 < y + half and y - half < box.y1)
    assert "point labels without room beside their point are left out" in fig._suptitle.get_text()


def test_tradeoff_labels_that_tell_of_diverged_runs_are_the_last_left_out():
    # The last two points in the rule's order lost runs to divergence (10 % and 30 %,
    # below the majority that makes the marker a cross). Placed in order, their labels
    # were among those left out; now they are placed first and both are shown.
    fig = _crowded_tradeoff([0.0] * 10 + [0.1, 0.3])
    shown = [t.get_text() for t in fig.axes[0].texts if t.get_visible()]
    assert len(shown) < 12  # crowded: some labels are left out
    assert "rho=0.11 (10 % diverged)" in shown and "rho=0.12 (30 % diverged)" in shown, shown


def test_step_sentence_blames_the_step_only_where_dt_gain_lambda_max_exceeds_the_limit():
    dt = 1e-3
    runs = pd.DataFrame({"mechanism": "ct", "diverged": True, "gain": [1000.0, 1000.0, np.nan],
                         "lambda_max_H": [3.0, 1.5, 2.0]})
    # dt a lambda: 3.0 (> 2: the step can be the cause) and 1.5 (<= 2); the NaN-gain row is skipped
    text = _step_sentence("ct", None, runs, ["rho"], dt)
    assert STEP_LIMIT == 2.0
    assert "Of the 2 diverged runs of ct, 1 have dt a lambda_max(H) <= 2 (at most 1.50)" in text
    assert "unlikely to be the cause" in text
    assert "the other 1 have dt a lambda_max(H) > 2" in text
    adaptive = pd.DataFrame({"mechanism": "a", "diverged": [True], "gain": [np.nan], "lambda_max_H": [5.0]})
    assert "no constant gain" in _step_sentence("a", None, adaptive, [], dt)


def test_summary_splits_event_modes_pairs_within_a_mode_and_counts_the_cap():
    from etc_jax.sweep.tables import summarize

    rows = []
    # Two mechanisms, two event modes, three replicates; counts chosen so that the
    # paired differences are known by hand: ct - ref = 5 on the grid, -2 located.
    for events, ref_counts, ct_counts, zeno, overflow in (
            ("grid", [10, 20, 30], [15, 25, 35], [False] * 3, [0, 0, 0]),
            ("located", [12, 22, 32], [10, 20, 30], [True, False, False], [7, 0, 0])):
        for mech, counts in (("ref", ref_counts), ("ct", ct_counts)):
            for r, c in enumerate(counts):
                rows.append(dict(mechanism=mech, topology="g", agents=6, dt=0.01, events=events, replicate=r,
                                 triggers_total=c, settling_time=1.0, settled=True, diverged=False,
                                 final_error=1e-3, zeno_suspected=zeno[r] and mech == "ct",
                                 event_overflow=overflow[r] if mech == "ct" else 0))
    summary = summarize(pd.DataFrame(rows), [], "ref", seed=0).set_index(["mechanism", "events"])
    assert len(summary) == 4
    assert summary.loc[("ct", "grid"), "paired_triggers_median"] == 5
    assert summary.loc[("ct", "located"), "paired_triggers_median"] == -2
    assert summary.loc[("ct", "located"), "zeno_suspected_rate"] == pytest.approx(1 / 3)
    assert summary.loc[("ct", "located"), "event_overflow_total"] == 7
    assert summary.loc[("ct", "grid"), "zeno_suspected_rate"] == 0
    assert summary.loc[("ref", "located"), "event_overflow_total"] == 0


def test_the_report_says_where_T_is_not_a_multiple_of_dt():
    from etc_jax.sweep.report import _setting

    # 0.3 s at dt = 0.07: round(4.29) = 4 steps, 0.28 s; at dt = 0.01: 30 steps, 0.3 s.
    config = dict(seed=0, T=0.3, dt=[0.01, 0.07], mechanisms=[], topologies=[], initial_position=[-1, 1],
                  initial_velocity=[-1, 1], dynamics_model="pendulum", dynamics_fixed={}, dynamics_drawn={})
    text = _setting(dict(config=config), dict(SETTING, T=0.3, dt=[0.01, 0.07]))
    assert "- T = 0.3 s is not a multiple of every dt: a run takes round(T / dt) steps, so at dt = 0.07 s it " \
           "ends at t = 0.28 s." in text
    config["dt"] = [0.01]
    assert "not a multiple" not in _setting(dict(config=config), SETTING)


def test_paired_broadcasts_leave_out_the_pairs_where_a_run_diverged():
    from etc_jax.sweep.tables import summarize

    # Four replicates: ct diverges in replicate 1, the reference in replicate 3.
    # Differences ct - ref: 5, 6, 20, 7 -> over every pair median 6.5; over the pairs
    # where neither diverged (replicates 0 and 2) median 12.5 of [5, 20], 2 pairs.
    ref = [10, 30, 20, 1]
    ct = [15, 36, 40, 8]
    rows = []
    for mech, counts, diverged in (("ref", ref, [False, False, False, True]), ("ct", ct, [False, True, False, False])):
        for r, (c, d) in enumerate(zip(counts, diverged)):
            rows.append(dict(mechanism=mech, topology="g", agents=6, dt=0.01, events="grid", replicate=r,
                             triggers_total=c, settling_time=np.nan, settled=False, diverged=d, final_error=1.0))
    summary = summarize(pd.DataFrame(rows), [], "ref", seed=0).set_index("mechanism")
    assert summary.loc["ct", "paired_pairs"] == 4 and summary.loc["ct", "paired_triggers_median"] == 6.5
    assert summary.loc["ct", "paired_triggers_ok_pairs"] == 2 and summary.loc["ct", "paired_triggers_ok_median"] == 12.5
    assert 5 <= summary.loc["ct", "paired_triggers_ok_ci_low"] <= summary.loc["ct", "paired_triggers_ok_ci_high"] <= 20
    # Every pair of the reference with itself where it did not diverge.
    assert summary.loc["ref", "paired_triggers_ok_pairs"] == 3
    # A point where every run diverged has no paired broadcasts; the report says n/a.
    gone = pd.DataFrame(rows).assign(diverged=lambda t: t["mechanism"] == "ct")
    row = summarize(gone, [], "ref", seed=0).set_index("mechanism").loc["ct"]
    assert row["paired_triggers_ok_pairs"] == 0 and np.isnan(row["paired_triggers_ok_median"])
    from etc_jax.sweep.report import _paired
    assert _paired(row, "paired_triggers_ok", "paired_triggers_ok_pairs") == "n/a"


def test_figures_and_titles_name_the_event_mode_only_when_there_are_several():
    both = dict(SETTING, events=["grid", "located"], max_events_per_step=32)
    assert labels.block_title("g", 4, 0.001, SETTING, "grid") == "g, N = 4"
    assert labels.block_title("g", 4, 0.001, both, "located") == "g, N = 4, located events"
    assert labels.block_stem("g", 4, 0.001, both, "located") == "tradeoff_g_N4_located"
    assert "grid and located events (at most 32 per step)" in labels.setting_line(both)
    assert "events" not in labels.setting_line(SETTING)
    # One panel per mode: a table with both modes gives two columns of panels.
    summary = pd.concat([synthetic_summary().assign(events=m) for m in ("grid", "located")])
    fig = plots.parameter_curves(summary, "rho", both)
    titles = [ax.get_title() for ax in fig.axes if ax.get_title()]
    assert titles == ["g, N = 4, grid events", "g, N = 4, located events"]
    # A curve against dt spans every dt: its panel titles name none.
    two = dict(SETTING, dt=[0.001, 0.002])
    fig = plots.parameter_curves(pd.concat([synthetic_summary().assign(dt=d) for d in two["dt"]]), "dt", two)
    assert [ax.get_title() for ax in fig.axes if ax.get_title()] == ["g, N = 4"]
    # Ticked at the steps run, labelled as written, no minor ticks (they overlapped).
    for ax in fig.axes:
        np.testing.assert_array_equal(ax.get_xticks(), [0.001, 0.002])
        assert ax.get_xticks(minor=True).size == 0
    fig.canvas.draw()
    assert [t.get_text() for t in fig.axes[1].get_xticklabels()] == ["0.001", "0.002"]


def test_events_convergence_draws_one_line_per_mode_per_mechanism_and_rings_the_cap():
    rows = []
    for events, counts, zeno in (("grid", [100.0, 200.0, 400.0], [0.0, 0.0, 0.0]),
                                 ("located", [50.0, 51.0, 51.0], [0.0, 0.0, 0.25])):
        for dt, c, z in zip((1e-2, 1e-3, 1e-4), counts, zeno):
            rows.append(dict(mechanism="ct", rho=0.1, topology="g", agents=4, dt=dt, events=events, count=8,
                             triggers_ok_median=c, triggers_ok_ci_low=c - 1, triggers_ok_ci_high=c + 1,
                             diverged_rate=0.0, zeno_suspected_rate=z))
    setting = dict(SETTING, dt=[1e-2, 1e-3, 1e-4], events=["grid", "located"], max_events_per_step=32,
                   mechanisms=["ct"])
    fig = plots.events_convergence(pd.DataFrame(rows), setting)
    (ax,) = fig.axes
    lines = {line.get_label(): line for line in ax.get_lines()}
    # Drawn in increasing dt.
    np.testing.assert_array_equal(lines["located events"].get_xdata(), [1e-4, 1e-3, 1e-2])
    np.testing.assert_array_equal(lines["located events"].get_ydata(), [51.0, 51.0, 50.0])
    np.testing.assert_array_equal(lines["grid events"].get_ydata(), [400.0, 200.0, 100.0])
    assert lines["grid events"].get_linestyle() == "--" and lines["located events"].get_linestyle() == "-"
    # The note is under the panel, not over its points.
    assert "located: cap reached in 25 % of runs at dt = 0.0001" in ax.get_xlabel()
    assert not ax.texts
    FigureCanvasAgg(fig).draw()
    renderer = fig.canvas.get_renderer()
    assert ax.xaxis.label.get_window_extent(renderer).y1 <= ax.get_window_extent(renderer).y0
    assert ax.get_title() == "ct rho=0.1, g, N = 4"
    np.testing.assert_array_equal(ax.get_xticks(), [1e-4, 1e-3, 1e-2])
    assert "T = 2 s, 8 runs per point" in fig._suptitle.get_text()
    assert "cross: most runs diverged" in fig._suptitle.get_text()
    # A point where every run diverged has no median: its panel says so, with no y scale.
    gone = pd.DataFrame(rows).assign(rho=0.5, triggers_ok_median=np.nan, triggers_ok_ci_low=np.nan,
                                     triggers_ok_ci_high=np.nan, diverged_rate=1.0)
    fig = plots.events_convergence(pd.concat([pd.DataFrame(rows), gone]), setting)
    kept, empty = fig.axes
    assert empty.get_title() == "ct rho=0.5, g, N = 4"
    assert [t.get_text() for t in empty.texts] == ["every run diverged"] and empty.get_yticks().size == 0
    assert "grid: most runs diverged at dt = 0.0001, 0.001, 0.01" in empty.get_xlabel()
    assert not kept.texts and kept.get_yticks().size > 0
    # One mode or one dt: nothing to compare.
    assert plots.events_convergence(pd.DataFrame(rows)[lambda t: t.events == "grid"], setting) is None


def test_figures_saved_in_worker_processes_are_the_files_saved_here(tmp_path):
    """`plots.save_figures` with two processes (this one and a fresh interpreter, the
    figures pickled to it) writes the same PNG and SVG bytes as saving them here."""
    from matplotlib.figure import Figure

    def figure(k):
        fig = Figure(figsize=(5, 3), layout="constrained")
        ax = fig.subplots()
        x = np.linspace(0, 1, 50)
        for j in range(3):
            ax.plot(x, np.sin((k + j + 1) * 3 * x), marker=plots.MARKERS[j], label=f"curve {j}")
        ax.set(title=f"figure {k}", xlabel="x", ylabel="y", yscale="symlog")
        ax.legend()
        return fig

    stems = [f"f{k}" for k in range(4)]
    here, there = tmp_path / "here", tmp_path / "there"
    here.mkdir(), there.mkdir()
    names = plots.save_figures({s: figure(k) for k, s in enumerate(stems)}, here, processes=1)
    assert plots.save_figures({s: figure(k) for k, s in enumerate(stems)}, there, processes=2) == names
    assert names == [f"{s}.{ext}" for s in stems for ext in ("png", "svg")]
    for name in names:
        assert (here / name).read_bytes() == (there / name).read_bytes(), name
