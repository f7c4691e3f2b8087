"""ETC-Bench (etc_jax.score): the battery's version check, the protocol's disjoint
replicates, the metrics and margins against hand-built runs, the score and rank
rules against hand computation, and a plugin scored end to end on a tiny case."""

import math
import shutil
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
from scipy import stats

from etc_jax.score import battery as battery_module
from etc_jax.score import cell_scores, leaderboard, load_battery, parse_entry, score
from etc_jax.score.battery import RELEASED, unchecked_hash
from etc_jax.score.cli import main
from etc_jax.score.metrics import case_metrics, margin, margin_rows
from etc_jax.score.protocol import Entry, choose, tune_values
from etc_jax.sweep.config import ConfigError

TINY = Path(__file__).parent / "battery_tiny"
DOCS = Path(__file__).parents[1] / "docs" / "benchmark.md"


def copy_battery(tmp_path, source=TINY, name="tiny"):
    folder = tmp_path / name
    shutil.copytree(source, folder)
    return folder


def set_line(path, old, new):
    text = path.read_text()
    assert old in text
    path.write_text(text.replace(old, new, 1))


# -- the battery -----------------------------------------------------------------------

def test_shipped_battery_loads_with_its_released_hash():
    b = load_battery("v1")
    assert b.version == 1 and b.hash == RELEASED[1]
    names = {c.name for c in b.cases}
    assert {"paper_g1", "paper_g2", "random_n10", "random_n50", "stiff", "channel_delay", "channel_dropout",
            "switching", "directed", "double_integrator", "duffing", "sparse_1024"} <= names
    for case in b.cases:
        assert case.seed != case.tuning_seed
        assert case.events == ("grid" if case.name.startswith("channel") else "located")


def test_changing_a_case_without_bumping_fails(tmp_path):
    folder = copy_battery(tmp_path)
    assert load_battery(folder).hash == unchecked_hash(folder)
    set_line(folder / "paper_g1.toml", "seed = 5", "seed = 9")
    with pytest.raises(ConfigError, match="needs a new version"):
        load_battery(folder)


def test_comments_do_not_change_the_hash_but_a_metric_does(tmp_path, monkeypatch):
    folder = copy_battery(tmp_path)
    before = unchecked_hash(folder)
    with open(folder / "paper_g1.toml", "a") as f:
        f.write("\n# a comment\n")
    assert unchecked_hash(folder) == before
    monkeypatch.setattr(battery_module, "METRICS", {**battery_module.METRICS, "new_metric": "x"})
    assert unchecked_hash(folder) != before


def test_a_shipped_battery_must_keep_its_released_hash(tmp_path, monkeypatch):
    # A changed shipped case fails even where battery.toml records the new hash.
    shipped = tmp_path / "battery"
    folder = copy_battery(shipped, source=TINY, name="v1")
    monkeypatch.setattr(battery_module, "battery_root", lambda: shipped)
    monkeypatch.setattr(battery_module, "RELEASED", {1: unchecked_hash(folder)})
    load_battery("v1")
    set_line(folder / "paper_g1.toml", "T = 2.0", "T = 3.0")
    set_line(folder / "battery.toml", f'hash = "{RELEASED_TINY()}"', f'hash = "{unchecked_hash(folder)}"')
    with pytest.raises(ConfigError, match="was released with hash"):
        load_battery("v1")


def RELEASED_TINY():  # noqa: N802 - the hash the tiny battery's battery.toml records
    return load_battery(TINY).hash


def test_bad_cases_are_one_line_errors(tmp_path):
    folder = copy_battery(tmp_path)
    set_line(folder / "paper_g1.toml", "tuning_seed = 6", "tuning_seed = 5")
    with pytest.raises(ConfigError, match="tuning_seed = 5 is the case's seed"):
        load_battery(folder)
    folder = copy_battery(tmp_path, name="tiny2")
    set_line(folder / "channel_delay.toml", 'margin = "delay"', 'margin = "dropout"')
    with pytest.raises(ConfigError, match="no \\[channel\\] block varies dropout"):
        load_battery(folder)


def test_docs_table_states_every_case_with_its_replicates_and_T():
    text = DOCS.read_text()
    for case in load_battery("v1").cases:
        row = next((line for line in text.splitlines() if line.startswith(f"| `{case.name}`")), None)
        assert row is not None, case.name
        cells = [c.strip() for c in row.strip("|").split("|")]
        assert cells[2:6] == [str(case.replicates), str(case.quick_replicates), str(case.tuning_replicates),
                              f"{case.T:g}"], case.name


# -- the protocol ----------------------------------------------------------------------

def test_tuning_and_scored_replicates_are_disjoint():
    from etc_jax.sweep.plan import replicate_keys

    for case in load_battery("v1").cases:
        for quick in (False, True):
            scored = case.config([{"kind": "open_loop"}], replicates=case.scored_replicates(quick))
            tuning = case.config([{"kind": "open_loop"}], replicates=case.tuning_count(quick), tuning=True)
            assert scored.seed == case.seed and tuning.seed == case.tuning_seed != case.seed
            a = np.asarray(jax_key_data(replicate_keys(scored.seed, np.arange(scored.replicates), 1)))
            b = np.asarray(jax_key_data(replicate_keys(tuning.seed, np.arange(tuning.replicates), 1)))
            assert not ({tuple(k) for k in a.reshape(len(a), -1)} & {tuple(k) for k in b.reshape(len(b), -1)})


def jax_key_data(keys):
    import jax

    return jax.random.key_data(keys) if jax.dtypes.issubdtype(keys.dtype, jax.dtypes.prng_key) else keys


def test_choose_takes_fewest_broadcasts_among_values_that_settle():
    rows = []
    # value: (settled flags, broadcast rates); 0.1 settles 19/20 (95 %), 1.0 18/20.
    for value, settled, rate in ((0.01, 20, 5.0), (0.1, 19, 2.0), (1.0, 18, 0.5)):
        for i in range(20):
            rows.append({"rho": value, "settled": i < settled, "zeno_suspected": False, "broadcast_rate": rate})
    runs = pd.DataFrame(rows)
    chosen, table = choose(runs, "rho")
    assert chosen == 0.1
    assert table[1.0] == (0.9, 0.5)
    chosen, _ = choose(runs[runs["rho"] == 1.0], "rho")
    assert chosen is None


def test_tune_values_span_the_declared_range():
    from etc_jax.mechanisms import Tradeoff

    values = tune_values(Tradeoff("rho", 1e-2, 10.0), points=4)
    assert values == pytest.approx([0.01, 0.1, 1.0, 10.0])
    assert tune_values(Tradeoff("x", 0.0, 1.0, scale="linear"), points=3) == [0.0, 0.5, 1.0]


def test_parse_entry():
    (e,) = parse_entry("constant_threshold:rho=0.05,margin=2")
    assert (e.kind, e.parameters, e.label) == ("constant_threshold", (("rho", 0.05), ("margin", 2)),
                                               "constant_threshold(rho=0.05,margin=2)")
    (e,) = parse_entry("plugins.relative_position:RelativePosition:sigma=0.1")
    assert (e.kind, e.parameters, e.tradeoff) == ("plugins.relative_position:RelativePosition",
                                                  (("sigma", 0.1),), None)
    with pytest.raises(ValueError, match="not a built-in kind"):
        parse_entry("nonsense")
    with pytest.raises(ValueError, match="cannot import module"):
        parse_entry("no_such_module:Rule")
    with pytest.raises(ValueError, match="name=value"):
        parse_entry("periodic:0.01")


def test_parse_entry_reads_mechanism_blocks_of_a_toml(tmp_path):
    path = tmp_path / "rules.toml"
    path.write_text('[[mechanism]]\nkind = "periodic"\nperiod = 0.02\nlabel = "slow"\n'
                    '[[mechanism]]\nkind = "dynamic"\n')
    entries = parse_entry(str(path))
    assert [(e.label, e.kind, e.parameters) for e in entries] == [("slow", "periodic", (("period", 0.02),)),
                                                                  ("dynamic", "dynamic", ())]


# -- metrics and margins ---------------------------------------------------------------

def hand_runs(rng, n=40):
    diverged = rng.random(n) < 0.3
    return pd.DataFrame({
        "settled": rng.random(n) < 0.7, "diverged": diverged,
        "diverged_cause": np.where(diverged, rng.choice(["step", "state"], n), ""), "zeno_suspected": rng.random(n) < 0.2,
        "settling_time": rng.uniform(1, 5, n), "broadcast_rate": rng.uniform(0.1, 3, n),
        "min_inter_event": rng.uniform(1e-3, 1e-1, n), "control_energy": rng.uniform(1, 10, n)})


def test_case_metrics_against_numpy():
    runs = hand_runs(np.random.default_rng(3))
    got = {row["metric"]: row for row in case_metrics(runs)}
    k, n = int(runs["settled"].sum()), len(runs)
    assert got["settled_share"]["value"] == k / n
    # Wilson interval from its closed form (z from scipy).
    z = stats.norm.ppf(0.975)
    p = k / n
    centre, half = (p + z**2 / (2 * n)) / (1 + z**2 / n), z * math.sqrt(p * (1 - p) / n + z**2 / (4 * n**2)) / (1 + z**2 / n)
    assert (got["settled_share"]["ci_low"], got["settled_share"]["ci_high"]) == pytest.approx((centre - half, centre + half))
    good = runs["settled"] & ~runs["zeno_suspected"]
    assert got["broadcast_rate_median"]["value"] == np.median(runs["broadcast_rate"][good])
    assert got["broadcast_rate_median"]["runs"] == good.sum()
    assert got["settling_time_median"]["value"] == np.median(runs["settling_time"][runs["settled"]])
    gaps = runs["min_inter_event"][~runs["diverged"]]
    assert got["min_inter_event_p05"]["value"] == np.percentile(gaps, 5)
    assert got["min_inter_event_min"]["value"] == gaps.min()
    assert got["zeno_share"]["value"] == runs["zeno_suspected"].mean()
    assert got["diverged_step_share"]["value"] == (runs["diverged_cause"] == "step").mean() > 0
    lo, hi = got["control_energy_median"]["ci_low"], got["control_energy_median"]["ci_high"]
    assert lo <= got["control_energy_median"]["value"] <= hi


@pytest.mark.parametrize("shares, expected", [
    ((1.0, 0.9, 0.5), 0.02),   # the share falls below 90 % at 0.05
    ((0.8, 1.0, 1.0), 0.0),    # already the smallest value fails: below every tested value
    ((1.0, 0.5, 1.0), 0.004),  # a later recovery does not count: the share must stay above
    ((1.0, 1.0, 0.95), 0.05),
])
def test_margin_on_a_hand_built_case(shares, expected):
    delays = (0.004, 0.02, 0.05)
    rows = [{"channel_delay": d, "settled": i < round(20 * s)} for d, s in zip(delays, shares) for i in range(20)]
    runs = pd.DataFrame(rows).sample(frac=1.0, random_state=0)  # order must not matter
    (row,) = margin_rows(runs, "delay")
    assert row["metric"] == "delay_margin" and row["value"] == expected
    assert margin(delays[::-1], shares[::-1]) == expected


def test_cell_scores_and_rank_by_hand():
    def rows(mech, case, settled, zeno, rate):
        return [{"mechanism": mech, "parameters": "", "case": case, "metric": m, "value": v, "ci_low": np.nan,
                 "ci_high": np.nan, "runs": 10}
                for m, v in (("settled_share", settled), ("zeno_share", zeno), ("broadcast_rate_median", rate))]

    card = pd.DataFrame(rows("a", "c1", 1.0, 0.0, 2.0) + rows("b", "c1", 0.9, 0.1, 1.0)
                        + rows("c", "c1", 0.5, 0.0, 0.5)
                        + rows("a", "c2", 1.0, 0.0, 1.0) + rows("b", "c2", 0.0, 0.0, np.nan)
                        + rows("c", "c2", 0.8, 0.0, 4.0))
    scores = cell_scores(card)
    # c1: r_best = 1.0 (b; c broadcasts less but settles below 90 %).
    assert scores.loc["a", "c1"] == pytest.approx(1.0 * 1.0 * 0.5)
    assert scores.loc["b", "c1"] == pytest.approx(0.9 * 0.9 * 1.0)
    assert scores.loc["c", "c1"] == pytest.approx(0.5 * 1.0 * 1.0)
    # c2: r_best = 1.0 (a); b has no settled run.
    assert scores.loc["b", "c2"] == 0.0 and scores.loc["c", "c2"] == pytest.approx(0.8 * 0.25)
    board = leaderboard(card).set_index("mechanism")
    assert board.loc["a", "mean_score"] == pytest.approx(0.75)
    assert board.loc["b", "mean_score"] == pytest.approx(0.405)
    assert list(board["rank"]) == [1, 2, 3] and board.index[0] == "a"
    assert board.loc["b", "cases_settled_90"] == 1


# -- end to end ------------------------------------------------------------------------

def compiled_code_maps():
    """Anonymous executable memory maps of this process (XLA:CPU's compiled code),
    or None where /proc is not there."""
    try:
        with open("/proc/self/maps") as f:
            return sum(1 for line in f if len(line.split()) == 5 and line.split()[1] == "r-xp")
    except OSError:
        return None


@pytest.fixture(scope="module")
def one_case(tmp_path_factory):
    folder = tmp_path_factory.mktemp("battery") / "one"
    folder.mkdir()
    (folder / "g1.toml").write_text((TINY / "paper_g1.toml").read_text().replace('name = "paper_g1"', 'name = "g1"')
                                    .replace("T = 2.0", "T = 1.0").replace("replicates = 4", "replicates = 2"))
    (folder / "battery.toml").write_text("version = 1\nhash = \"x\"\n")
    (folder / "battery.toml").write_text(f'version = 1\nhash = "{unchecked_hash(folder)}"\n')
    return load_battery(folder)


def test_a_plugin_and_a_tuned_rule_are_scored_and_ranked(one_case, tmp_path):
    import json

    case = one_case.cases[0]
    before = compiled_code_maps()
    result = score(parse_entry("plugins.relative_position:RelativePosition") + parse_entry("periodic"),
                   one_case, tmp_path, quick=True, tune=True, progress=False)
    # The programs a case compiled are released after it (each holds memory maps of
    # its machine code; a whole battery in one process reached the kernel's limit).
    if before is not None:
        assert compiled_code_maps() <= before + 30, (before, compiled_code_maps())
    for name in ("scorecard.csv", "leaderboard.csv", "scorecard.png", "scorecard.svg", "REPORT.md", "meta.json"):
        assert (tmp_path / name).is_file()
    # The tuned rule: tuning runs on the tuning seed, then fresh replicates on the case's seed.
    (t,) = [item["tuning"] for item in result.meta["tuning"] if item["mechanism"] == "periodic"]
    assert t["parameter"] == "period" and (t["seed"], t["scored_seed"]) == (case.tuning_seed, case.seed)
    work = tmp_path / "chunks" / "periodic" / case.name
    tuned = json.loads((work / "tuning" / "meta.json").read_text())["config"]
    scored = json.loads((work / "scored" / "meta.json").read_text())["config"]
    assert (tuned["seed"], tuned["replicates"]) == (case.tuning_seed, case.quick_replicates)
    assert (scored["seed"], scored["replicates"]) == (case.seed, case.quick_replicates)
    assert sorted(t["values"]) == sorted(tune_values(Entry("periodic", "periodic").tradeoff))
    card = pd.read_csv(tmp_path / "scorecard.csv")
    periodic = card[card["mechanism"] == "periodic"]["parameters"].iloc[0]
    assert periodic == (f"period={t['chosen']:g} (tuned)" if t["chosen"] is not None
                        else "defaults (tuning: none qualified)")
    # The plugin, which declares no trade-off: scored at its parameters.
    assert set(card["mechanism"]) == {"RelativePosition", "periodic"}
    assert (card[card["mechanism"] == "RelativePosition"]["parameters"] == "defaults (no trade-off declared)").all()
    settled = card[(card["mechanism"] == "RelativePosition") & (card["metric"] == "settled_share")]
    assert settled["runs"].iloc[0] == case.quick_replicates
    board = pd.read_csv(tmp_path / "leaderboard.csv")
    assert sorted(board["mechanism"]) == sorted(card["mechanism"].unique())
    report = (tmp_path / "REPORT.md").read_text()
    assert one_case.hash in report and "**g1**" in report


def test_command_line_errors_and_battery_hash(capsys):
    assert main(["--battery", str(TINY), "--battery-hash"]) == 0
    assert capsys.readouterr().out.strip() == load_battery(TINY).hash
    assert main(["nonsense", "--battery", str(TINY)]) == 2
    assert "error: 'nonsense'" in capsys.readouterr().err
    assert main(["--battery", "v9"]) == 2
