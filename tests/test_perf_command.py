"""`python -m benchmarks.perf --only`: which tables a run writes and which it keeps.

The measurements themselves are not tested (no timing assertions); each case's worker
is replaced by a stub that returns a row at once."""

import pytest

from benchmarks import perf


@pytest.fixture
def stub_workers(monkeypatch):
    # In this process JAX has started already: the command must leave XLA_FLAGS alone.
    monkeypatch.setenv("ETC_JAX_HOST_DEVICES", "off")
    monkeypatch.setenv("ETC_JAX_LOOP_KERNELS", "off")
    calls = []

    def spawn(case, timeout=300, retry=True):
        calls.append(case)
        return dict(case, rate=1e6, run_s=0.1, run_min_s=0.1, compile_s=1.0, load_start=0.5, load_end=0.5,
                    peak_rss_mb=300.0, triggers_total=10, events_per_s=1.0, zeno_suspected=0, device="stub")

    monkeypatch.setattr(perf.workers, "spawn", spawn)
    return calls


def test_an_unknown_part_is_refused_before_anything_runs(tmp_path, stub_workers, capsys):
    with pytest.raises(SystemExit) as stop:
        perf.main(["--only", "main,bogus", "--out", str(tmp_path / "perf")])
    assert stop.value.code == 2 and "--only: unknown part 'bogus'" in capsys.readouterr().err
    assert not stub_workers and not (tmp_path / "perf").exists()


def test_a_part_rerun_keeps_the_rows_of_the_parts_not_rerun(tmp_path, stub_workers, monkeypatch):
    # A commit hash that reads as a number (81598e5 = 8.1598e9) stays text.
    machine = perf.io.machine
    monkeypatch.setattr(perf.io, "machine", lambda: dict(machine(), commit="81598e5"))
    perf.main(["--quick", "--only", "main", "--out", str(tmp_path)])
    tables = {r["table"] for r in perf.read_csv(tmp_path / "perf.csv")}
    assert tables == {"meta", "main"} and not (tmp_path / "scaling.csv").exists()
    main_rows = [r for r in perf.read_csv(tmp_path / "perf.csv") if r["table"] == "main"]
    # Rerunning the ablation alone keeps the main table (it rewrote perf.csv with the ablation only).
    perf.main(["--quick", "--only", "ablation", "--out", str(tmp_path)])
    rows = perf.read_csv(tmp_path / "perf.csv")
    assert [r for r in rows if r["table"] == "main"] == main_rows and main_rows[0]["commit"] == "81598e5"
    assert any(r["table"] == "ablation" for r in rows)
    # A separate table writes its own file only.
    before = (tmp_path / "perf.csv").read_bytes()
    perf.main(["--quick", "--only", "located", "--out", str(tmp_path)])
    assert (tmp_path / "located.csv").exists() and (tmp_path / "perf.csv").read_bytes() == before
    assert not (tmp_path / "scaling.csv").exists()
