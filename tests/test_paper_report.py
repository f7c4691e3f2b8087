"""Smoke test of `etc-jax paper` on a tiny setting, and of the report's pieces."""

import json
import re

import numpy as np
import pytest

from etc_jax.cli import paper
from etc_jax.reports import claims, stats

FIGURES = (
    "fig1_positions.png",
    "fig2_velocities.png",
    "fig3_tracking_errors_G1.png",
    "fig4_coupling_gains_G1.png",
    "fig5_events_G1.png",
    "fig6_rho_vs_events.png",
    "fig7_threshold_d1.png",
    "fig8_error_vs_open_loop.png",
    "fig9_event_accumulation_G2.png",
    "fig10_monte_carlo_final_error.png",
)
PNG_MAGIC = b"\x89PNG\r\n\x1a\n"


@pytest.mark.parametrize(
    "argv,message",
    [
        (["--T", "-1"], "--T must be at least the step dt = 0.001 s, got -1.0"),
        (["--T", "nan"], "--T must be at least the step dt = 0.001 s, got nan"),
        (["--T", "1e9"], "--T: T / dt = 1000000000.0 / 0.00025 is 4000000000000 steps, more than the 2147483647"),
        (["--seed", "-3"], "--seed must be a nonnegative integer, got -3"),
        (["--rho-grid", "0.1", "-0.2"], "--rho-grid values must be nonnegative, got -0.2"),
        (["--lmi-steps", "0"], "--lmi-steps and --lmi-starts must be positive"),
        (["--located-replicates", "0"], "--located-replicates must be positive"),
    ],
)
def test_bad_options_are_one_line_before_anything_runs(argv, message, capsys):
    # Before: a traceback from simulate (--T), or the Theorem 1 search failing after
    # the Monte Carlo (--lmi-steps), or a value taken silently (--seed, --located-replicates).
    with pytest.raises(SystemExit) as stop:
        paper.parse(argv)
    assert stop.value.code == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert message in err[-1] and err[-1].startswith("etc-jax paper: error: ")


def test_the_conditioning_command_checks_its_horizon_first(capsys):
    from etc_jax.cli import conditioning

    for T, message in (("0.5", "--T must be at least 1 s"), ("1e9", "--T: T / dt = 1000000000.0 / 0.001 is")):
        with pytest.raises(SystemExit):
            conditioning.main(["--T", T, "--out", "unused"])
        assert message in capsys.readouterr().err


@pytest.fixture(scope="module")
def paper_run(tmp_path_factory):
    """The command on a tiny setting: its output folder, and what it drew the figures
    from (the measurements and traces `paper.write` was given)."""
    out = tmp_path_factory.mktemp("paper")
    given = []
    write = paper.write

    def recording(measurements, traces, folder):
        given.append((measurements, traces))
        return write(measurements, traces, folder)

    with pytest.MonkeyPatch.context() as patch:
        patch.setattr(paper, "write", recording)
        paper.main(["--out", str(out), "--T", "0.2", "--replicates", "6", "--halving-replicates", "3",
                    "--rho-grid", "0", "0.5", "--halvings", "1", "--lmi-steps", "10", "--lmi-starts", "2",
                    "--no-located"])
    (written,) = given
    return out, written


@pytest.fixture(scope="module")
def tiny_run(paper_run):
    return paper_run[0]


@pytest.fixture(scope="module")
def written(paper_run):
    return paper_run[1]


def test_command_writes_every_figure(tiny_run):
    for name in FIGURES:
        data = (tiny_run / name).read_bytes()
        assert data.startswith(PNG_MAGIC), name
        assert 5_000 < len(data) < 400_000, (name, len(data))


def _lines(ax):
    return {line.get_label(): line for line in ax.get_lines()}


def _same(a, b):
    np.testing.assert_allclose(np.asarray(a, float), np.asarray(b, float), rtol=1e-12, atol=0)


def test_figures_draw_the_measurements(tiny_run, written):
    """Each figure's drawn data are the traces and the measurements.json they come from."""
    from etc_jax.reports import figures

    m, traces = written
    on_disk = json.loads((tiny_run / "measurements.json").read_text())
    figs = figures.paper_figures(m, traces)
    assert sorted(figs) == sorted(FIGURES)
    held = {g: traces[g, "adaptive_held"] for g in ("G1", "G2")}
    for name, field, leader in (("fig1_positions.png", "x", "leader_x"), ("fig2_velocities.png", "v", "leader_v")):
        for ax, g in zip(figs[name].axes, ("G1", "G2")):
            lines = _lines(ax)
            for i in range(6):
                _same(lines[f"agent {i + 1}"].get_xdata(), held[g]["time"])
                _same(lines[f"agent {i + 1}"].get_ydata(), held[g][field][:, i])
            _same(lines["leader"].get_ydata(), held[g][leader])
    tr = held["G1"]
    for ax, field, leader in zip(figs["fig3_tracking_errors_G1.png"].axes, ("x", "v"), ("leader_x", "leader_v")):
        for i in range(6):
            _same(_lines(ax)[f"agent {i + 1}"].get_ydata(), tr[field][:, i] - tr[leader])
    axes = figs["fig4_coupling_gains_G1.png"].axes
    for row, reading in enumerate(("held", "current")):
        c = traces["G1", f"adaptive_{reading}"]["c"]
        early, whole = axes[2 * row], axes[2 * row + 1]
        assert early.get_title().startswith(f"reading '{reading}'")
        for i in range(6):
            _same(_lines(whole)[f"agent {i + 1}"].get_ydata(), c[:, i])
            _same(_lines(early)[f"agent {i + 1}"].get_ydata(), c[tr["time"] <= min(2.0, m["setting"]["T"]), i])
    # Event raster: a broadcast counted in sample j (record_every = 1) happened at
    # time[j - 1]; the label gives each agent's count, that of the run's summary.
    form, rho = m["setting"]["mc_baselines"][0]
    for ax, key in zip(figs["fig5_events_G1.png"].axes, ("adaptive_held", f"baseline_{form}_{rho:g}")):
        run = traces["G1", key]
        times = [run["time"][np.flatnonzero(run["broadcasts"][:, i] > 0) - 1] for i in range(6)]
        drawn = [c.get_positions() for c in ax.collections]
        for i in range(6):
            _same(sorted(drawn[i]), times[i])
        counts = [len(t) for t in times]
        assert counts == list(m["seed_runs"][f"G1/{key}"]["triggers"])
        assert [t.get_text() for t in ax.get_yticklabels()] == [f"{i + 1} ({c})" for i, c in enumerate(counts)]
    # rho against agent 1's broadcasts, from measurements.json: a line through the runs
    # that did not diverge, a cross at each that did.
    dt = on_disk["setting"]["dt"]
    for ax, g in zip(figs["fig6_rho_vs_events.png"].axes, ("G1", "G2")):
        lines = _lines(ax)
        for form_ in ("relative", "degree_normalised"):
            grid = on_disk["rho_grid"][f"{g}/{form_}/{dt:g}"]
            counts = np.array([r["triggers"][0] for r in grid["runs"]], float)
            diverged = np.array([r["diverged"] for r in grid["runs"]])
            line = lines[f"baseline, {form_.replace('_', '-')} form"]
            _same(line.get_xdata(), grid["rho"])
            _same(line.get_ydata(), np.where(diverged, np.nan, counts))
        crosses = [line for line in ax.get_lines() if line.get_marker() == "x"]
        expected = sorted((r, run["triggers"][0]) for f in ("relative", "degree_normalised")
                          for r, run in zip(on_disk["rho_grid"][f"{g}/{f}/{dt:g}"]["rho"],
                                            on_disk["rho_grid"][f"{g}/{f}/{dt:g}"]["runs"]) if run["diverged"])
        assert sorted((x, y) for c in crosses for x, y in zip(c.get_xdata(), c.get_ydata())) == expected
        for reading in ("held", "current"):
            r1 = on_disk["seed_runs"][f"{g}/adaptive_{reading}"]["triggers"][0]
            _same(lines[f"adaptive ETM ({reading}): {r1}"].get_ydata(), [max(r1, 0.8)] * 2)
    for ax, g in zip(figs["fig7_threshold_d1.png"].axes, ("G1", "G2")):
        for reading in ("held", "current"):
            _same(_lines(ax)[f"reading '{reading}'"].get_ydata(), traces[g, f"adaptive_{reading}"]["d"][:, 0])
    for ax, g in zip(figs["fig8_error_vs_open_loop.png"].axes, ("G1", "G2")):
        lines = _lines(ax)
        _same(lines["open loop (no control)"].get_ydata(), np.maximum(traces[g, "open_loop"]["error"], 1e-16))
        _same(lines["adaptive (held)"].get_ydata(), np.maximum(traces[g, "adaptive_held"]["error"], 1e-16))
    burst = on_disk["burst"]
    lines = _lines(figs["fig9_event_accumulation_G2.png"].axes[0])
    for run in burst["runs"].values():
        gaps = np.diff(run["times"][burst["agent"]]) * 1e3
        _same(lines[f"dt = {run['dt']:g} s"].get_ydata(), gaps)
    # Monte Carlo boxes: the median of e(T) / e_open(T) per mechanism, clipped as drawn.
    for ax, g in zip(figs["fig10_monte_carlo_final_error.png"].axes, ("G1", "G2")):
        labels = [t.get_text() for t in ax.get_xticklabels()]
        open_e = np.asarray(m["monte_carlo"][f"{g}/open_loop"]["final_error"], float)
        medians = {tuple(np.round(line.get_xdata(), 9)): line.get_ydata()[0] for line in ax.get_lines()
                   if len(line.get_ydata()) == 2 and line.get_ydata()[0] == line.get_ydata()[1]}
        for k, label in enumerate(labels):
            key = next(key for key in m["monte_carlo"] if key.startswith(f"{g}/")
                       and figures.mechanism_label(key.split("/", 1)[1]) == label)
            ratio = np.clip(np.asarray(m["monte_carlo"][key]["final_error"], float) / open_e, 1e-16, 1e16)
            ratio = ratio[np.isfinite(ratio)] if np.isfinite(ratio).any() else np.array([1e16])
            assert any(abs(np.mean(x) - (k + 1)) < 1e-9 and np.isclose(y, np.median(ratio), rtol=1e-12)
                       for x, y in medians.items()), (g, label)


def test_report_has_the_verdict_table(tiny_run):
    text = (tiny_run / "REPORT.md").read_text()
    assert "| # | claim of the paper | what we measured | verdict | why |" in text
    verdicts = re.findall(r"^\| \d+ \|.*\| \*\*(.+?)\*\* \|", text, flags=re.M)
    assert len(verdicts) >= 10
    for v in verdicts:
        for part in v.split("; "):
            assert part.split(": ")[-1] in claims.VERDICTS, v
    for name in FIGURES:
        assert f"]({name})" in text
    # The setting is printed: seed, T, dt and the dtype.
    assert "T = 0.2 s, dt = 0.001 s" in text and "float64" in text


def test_measurements_are_written_and_follow_the_setting(tiny_run):
    m = json.loads((tiny_run / "measurements.json").read_text())
    assert m["setting"]["T"] == 0.2 and m["setting"]["replicates"] == 6
    summary = m["monte_carlo_summary"]["G1/adaptive_held"]
    assert summary["replicates"] == 6
    k, n, low, high = summary["consensus"]
    assert n == 6 and 0 <= low <= k / n <= high <= 1


def test_theorem_1_numbers_are_those_of_the_hand_built_matrix(tiny_run):
    # Pi entry by entry from the printed eq. (5-a) (tests/lmi_reference.py) at the
    # paper's point, and with the pendulum's own constants varsigma = -k/m = -0.1,
    # rho = g/l = 9.8/4 (Assumption 1): the numbers measurements.json holds, and the
    # ones the report's table shows, to its digits.
    import doc_blocks
    import etc_jax as ej
    from lmi_reference import kappa, paper_point

    m = json.loads((tiny_run / "measurements.json").read_text())
    theorem = m["lmi"]
    assert theorem["pendulum_constants"] == pytest.approx({"varsigma": -0.1, "rho": 9.8 / 4}, rel=1e-15)
    lines = (tiny_run / "REPORT.md").read_text().splitlines()
    header = next(i for i, line in enumerate(lines) if line.startswith("| graph | lambda_min(H) | kappa |"))
    for graph in ("G1", "G2"):
        laplacian, pinning = ej.paper_graph(graph)
        H = laplacian + np.diag(pinning)
        n = len(H)
        pi = paper_point(H)
        hand = {
            "lambda_min_H": np.linalg.eigvalsh(H)[0],
            "kappa": kappa(1.5, 20.5, -2.0, 1.0, 30.0),
            "A11_max_eig": np.linalg.eigvalsh(pi[:n, :n])[-1],
            "A22": pi[n, n],
            "A33": pi[2 * n, 2 * n],
            "lambda_max": np.linalg.eigvalsh(pi)[-1],
            "lambda_max_pendulum_constants": np.linalg.eigvalsh(paper_point(H, varsigma=-0.1, rho=9.8 / 4))[-1],
        }
        for name, value in hand.items():
            assert theorem["graphs"][graph][name] == pytest.approx(value, rel=1e-10, abs=1e-10), (graph, name)
        row = next(line for line in lines[header + 2:] if line.startswith(f"| {graph} |"))
        cells = [c.strip() for c in row.strip("|").split("|")][1:]
        assert len(cells) == len(hand)
        for cell, (name, value) in zip(cells, hand.items()):
            assert doc_blocks.agrees(repr(float(value)), cell), (graph, name, cell, value)
    # The paper's claimed point is not feasible on either graph.
    assert min(theorem["graphs"][g]["lambda_max"] for g in ("G1", "G2")) > 0


def test_wilson_interval_matches_the_closed_form():
    # 0 of n: the upper end is z^2 / (n + z^2); 5 of 10 is symmetric about 1/2.
    z = stats.Z_95
    lo, hi = stats.wilson_interval(0, 20)
    assert lo == 0 and hi == pytest.approx(z**2 / (20 + z**2))
    assert stats.wilson_interval(20, 20) == (pytest.approx(20 / (20 + z**2)), 1.0)
    lo, hi = stats.wilson_interval(5, 10)
    assert lo + hi == pytest.approx(1.0)
    assert (lo, hi) == pytest.approx((0.2366, 0.7634), abs=1e-4)
    with pytest.raises(ValueError, match="successes"):
        stats.wilson_interval(11, 10)


def test_burst_analysis_recognises_geometric_accumulation():
    # Events approaching t* = 1 with gaps shrinking by 1 - 2 sqrt(0.1) (L_ii = 2, |d| = 0.1),
    # cut off at the grid step dt as on a grid: the analysis must call it an accumulation.
    factor = 1 - 2 * np.sqrt(0.1)

    def run(dt):
        times, t, gap = [0.0], 0.0, 0.5
        while gap > dt:
            t += gap
            times.append(round(t / dt) * dt)
            gap *= factor
        times += [times[-1] + dt * k for k in (1, 2)]
        return {"dt": dt, "times": [times], "d_at_events": [[0.1] * len(times)]}

    m = {"burst": {"agent": 0, "degree_plus_pinning": 2.0,
                   "runs": {f"{dt:g}": run(dt) for dt in (1e-3, 2.5e-4, 6.25e-5)}}}
    result = claims.burst_analysis(m)
    assert result["accumulates"]
    assert result["predicted_in"] == pytest.approx(factor)
    # Gaps that shrink too slowly are not the predicted accumulation.
    for r in m["burst"]["runs"].values():
        r["d_at_events"] = [[0.01] * len(r["times"][0])]
    assert not claims.burst_analysis(m)["accumulates"]


def test_monte_carlo_replicate_r_is_drawn_from_fold_in_of_the_seed():
    import jax

    import etc_jax as ej

    sc = paper.mc_scenarios("G2", seed=3, replicates=4)
    for r in (0, 3):
        x, v, x0, v0 = ej.draw_initial_state(jax.random.fold_in(jax.random.key(3), r), 6)
        np.testing.assert_array_equal(np.asarray(sc.x[r]), np.asarray(x, dtype=np.float64))
        np.testing.assert_array_equal(np.asarray(sc.leader_v[r]), np.float64(v0))
    laplacian, _ = ej.paper_graph("G2")
    np.testing.assert_array_equal(np.asarray(sc.laplacian[1]), laplacian)


def test_located_section_sets_grid_beside_located_and_rests_zeno_on_located_gaps():
    from etc_jax.reports import paper_report

    def run(triggers, gap, limited, overflow, settled=True):
        return dict(triggers=triggers, min_inter_event=gap, resolution_limited=limited, settled=settled,
                    diverged=False, zeno_suspected=overflow > 0, event_overflow=overflow)

    seed_grid, seed_loc = {}, {}
    for graph in claims.GRAPHS:
        for key in ("adaptive_held", "adaptive_current", "baseline_relative_0.1"):
            seed_grid[f"{graph}/{key}"] = run([10, 10, 10, 10, 10, 10], 0.001, [3] * 6, 0)
            # G2 held: the cap was reached in 4 steps; its smallest gap is a true time below dt.
            overflow = 4 if (graph, key) == ("G2", "adaptive_held") else 0
            seed_loc[f"{graph}/{key}"] = run([7] * 6, "2.5e-06" if overflow else 0.004, [0] * 6, overflow)
    rho = {f"{g}/{f}/0.001": {"rho": [0.5], "runs": [run([40] + [0] * 5, 0.001, [0] * 6, 0)]}
           for g in claims.GRAPHS for f in claims.FORMS}
    loc_rho = {f"{g}/{f}": {"rho": [0.5], "runs": [run([25] + [0] * 5, 0.01, [0] * 6, 0)]}
               for g in claims.GRAPHS for f in claims.FORMS}
    mc = {f"{g}/{mode}": dict(triggers_total=[100, 120] if mode == "grid" else [90, 100],
                              min_inter_event=[0.001, 0.002] if mode == "grid" else [0.0005, "inf"],
                              resolution_limited_total=[1, 0], settled=[True, True], diverged=[False, False],
                              zeno_suspected=[False, False], event_overflow=[0, 0])
          for g in claims.GRAPHS for mode in ("grid", "located")}
    m = {"setting": {"T": 30.0, "dt": 0.001, "seed": 0, "max_events_per_step": 32,
                     "mc_baselines": [["relative", 0.1]]},
         "located": {"T": 1.0, "seed_runs": seed_loc, "seed_runs_grid": seed_grid, "rho_grid": loc_rho,
                     "rho_grid_grid": {k.rsplit("/", 1)[0]: v for k, v in rho.items()}, "monte_carlo": mc}}
    text = paper_report._located_section(m)
    # The example's row: 60 broadcasts on the grid, 42 located; the cap's steps flagged.
    assert "| G2 | adaptive held | 60 | 42 | 0.001 | 2.5e-06 | 18 | 0 | 4 (zeno_suspected) | settled / settled |" in text
    assert "| 0.5 | 40 / 25 | 40 / 25 |" in text
    # Paired: located - grid = -10 and -20, median -15.
    assert "| G1 | located - grid (paired) | 2 | -15 |" in text
    assert "does not hold" in text and "G2 held" in text and "cap of 32" in text
    assert "both over T = 1 s" in text
    assert paper_report._located_section({"setting": {}, "located": None}).startswith("Not run")
