"""Which deliberate bugs does the test suite catch? For maintainers; pytest does not run it.

Each mutant below is one small change to the code, of the kind a real bug would be
(a loop cut short, a comparison off by its boundary, a wrong constant). The script
copies the checkout (the files git tracks, and untracked files git does not ignore)
into a temporary folder, applies one mutant there, runs the tests named for it
against that copy, and reports whether they failed: a mutant whose tests all pass
is a bug that would ship. The checkout itself is never changed.

    python tests/mutations.py                      # every mutant against its tests
    python tests/mutations.py --list               # the mutants, without running anything
    python tests/mutations.py --only dropout_loose cascade_one_round
    python tests/mutations.py --full               # each mutant against the whole suite (slow)

A mutant's `old` text must occur exactly once in its file (the script stops
otherwise: the code moved on and the mutant needs updating). Before the mutants, the
union of their tests runs once on the unchanged copy (`--no-baseline` skips it): a
test that fails there says nothing about a mutant. tests/README.md explains the
list and how to add to it.
"""

from __future__ import annotations

import argparse
import os
import re
import shutil
import subprocess
import sys
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


@dataclass(frozen=True)
class Mutant:
    name: str
    path: str  # relative to the repository root
    old: str
    new: str
    tests: tuple  # pytest arguments (files or node ids) expected to catch it
    what: str


MUTANTS = (
    # The located cascade cut to one round: a neighbour whose trigger crosses zero at
    # someone's broadcast then fires at a located instant just after, which uses up
    # the cap of located events per step.
    Mutant("cascade_one_round", "etc_jax/simulation/events.py",
           "& (c[1] <= n)", "& (c[1] < 1)",
           ("tests/test_trigger_semantics.py", "tests/test_located.py"),
           "the located cascade runs one round only"),
    # The hard gate fires where the trigger function is > 0, not >= 0.
    Mutant("gate_strict", "etc_jax/simulation/step.py",
           "return value >= 0", "return value > 0",
           ("tests/test_trigger_semantics.py", "tests/test_triggers.py", "tests/test_hand_steps.py"),
           "the grid's hard gate fires where E > 0 instead of E >= 0"),
    # Dropout loses a broadcast where u < 1.1 p.
    Mutant("dropout_loose", "etc_jax/problem/channel.py",
           "(u < link.dropout)", "(u < 1.1 * link.dropout)",
           ("tests/test_channel.py",),
           "dropout loses a broadcast where u < 1.1 p"),
    # The bootstrap interval of a median from its quartiles instead of 2.5 % and 97.5 %.
    Mutant("bootstrap_quartiles", "etc_jax/sweep/tables.py",
           "np.percentile(medians, [2.5, 97.5])", "np.percentile(medians, [25, 75])",
           ("tests/test_sweep_statistics.py",),
           "summary.csv's bootstrap intervals at the 25th and 75th percentiles"),
    # The settled rate as the share of runs that did not diverge.
    Mutant("settled_is_not_diverged", "etc_jax/sweep/tables.py",
           'row["settled_rate"] = group["settled"].mean()', 'row["settled_rate"] = 1 - group["diverged"].mean()',
           ("tests/test_sweep_statistics.py",),
           "summary.csv's settled_rate computed as 1 - diverged_rate"),
    # More of the same kinds, beside the table of the issue that started this list.
    Mutant("dropout_stream", "etc_jax/problem/channel.py",
           "jax.random.uniform(jax.random.fold_in(step_key, 0)", "jax.random.uniform(jax.random.fold_in(step_key, 2)",
           ("tests/test_channel.py",),
           "dropout uniforms drawn from another stream than the documented fold_in(., 0)"),
    Mutant("wilson_z", "etc_jax/reports/stats.py",
           "Z_95 = 1.959963984540054", "Z_95 = 1.644853626951472",
           ("tests/test_sweep_statistics.py",
            "tests/test_paper_report.py::test_wilson_interval_matches_the_closed_form"),
           "Wilson intervals at 90 % instead of 95 %"),
    Mutant("paired_sign", "etc_jax/sweep/tables.py",
           'd_trig = (joined["triggers_total"] - joined["triggers_total_ref"])',
           'd_trig = (joined["triggers_total_ref"] - joined["triggers_total"])',
           ("tests/test_sweep_statistics.py",
            "tests/test_sweep_outputs.py::test_paired_broadcasts_leave_out_the_pairs_where_a_run_diverged"),
           "paired differences taken reference minus mechanism"),
    Mutant("triggers_ok_keeps_diverged", "etc_jax/sweep/tables.py",
           'for name, pick in (("ok", ~diverged), ("settled", settled)):',
           'for name, pick in (("ok", ~diverged | diverged), ("settled", settled)):',
           ("tests/test_sweep_statistics.py",),
           "triggers_ok_* over every run, the diverged ones included"),
    Mutant("curve_joins_diverged", "etc_jax/sweep/plots.py",
           "y[np.asarray(diverged_rate, float) > majority] = np.nan",
           "y[np.asarray(diverged_rate, float) > 1.0] = np.nan",
           ("tests/test_sweep.py::test_figures_draw_the_tables",
            "tests/test_sweep_outputs.py::test_broken_curve_leaves_a_gap_at_a_majority_diverged_point",
            "tests/test_sweep_outputs.py::test_parameter_curve_never_joins_across_a_majority_diverged_point_and"
            "_labels_the_reference"),
           "parameter curves joined through points where most runs diverged"),
    Mutant("agent_curve_wrong_agent", "etc_jax/sweep/plots.py",
           'one = agents[agents["agent"] == agent]', 'one = agents[agents["agent"] == agent + 1]',
           ("tests/test_sweep.py::test_figures_draw_the_tables",),
           "the agent-1 curves drawn from agent 2's broadcasts"),
    Mutant("rho_figure_graph", "etc_jax/reports/figures.py",
           'runs = m["rho_grid"][f"{g}/{form}/{dt:g}"]["runs"]', 'runs = m["rho_grid"][f"G1/{form}/{dt:g}"]["runs"]',
           ("tests/test_paper_report.py::test_figures_draw_the_measurements",),
           "the paper's rho figure draws G1's counts in both panels"),
    Mutant("lmi_kappa", "etc_jax/theory/lmi.py",
           "jnp.maximum(rho * (varpi + eta / 2 + alpha / (2 * beta)), eta / 2), alpha / (2 * beta)",
           "jnp.maximum(rho * (varpi + eta / 2 + alpha / (2 * beta)), eta / 4), alpha / (2 * beta)",
           ("tests/test_paper_report.py::test_theorem_1_numbers_are_those_of_the_hand_built_matrix",),
           "kappa with eta / 4 for eta / 2 (the report's Theorem 1 numbers)"),
)


def tracked_files(root: Path):
    """The checkout's files as git sees them: tracked, and untracked but not ignored."""
    out = subprocess.run(["git", "ls-files", "-z", "--cached", "--others", "--exclude-standard"], cwd=root,
                         capture_output=True, check=True).stdout.decode()
    return [f for f in out.split("\0") if f and (root / f).is_file()]


def copy_checkout(root: Path, dest: Path):
    for name in tracked_files(root):
        target = dest / name
        target.parent.mkdir(parents=True, exist_ok=True)
        shutil.copy2(root / name, target)


def apply(mutant: Mutant, copy: Path):
    path = copy / mutant.path
    text = path.read_text()
    found = text.count(mutant.old)
    if found != 1:
        raise SystemExit(f"mutant {mutant.name}: {mutant.old!r} occurs {found} times in {mutant.path}, "
                         "not once; update the mutant")
    path.write_text(text.replace(mutant.old, mutant.new))


def run_tests(copy: Path, tests, workers: int, timeout: float):
    """(pytest's exit code, the failing tests, seconds) for `tests` run in `copy`."""
    # COLUMNS: pytest cuts its summary lines (and so the reasons) to the terminal's width.
    env = {**os.environ, "PYTHONPATH": str(copy), "COLUMNS": "400"}
    env.pop("PYTEST_ADDOPTS", None)
    command = [sys.executable, "-m", "pytest", "-q", "-p", "no:cacheprovider", "-n", str(workers),
               "-o", "addopts=", *(["--dist", "loadfile"] if workers else []), "-rfE", *tests]
    start = time.perf_counter()
    try:
        done = subprocess.run(command, cwd=copy, env=env, capture_output=True, text=True, timeout=timeout)
    except subprocess.TimeoutExpired:
        return None, ["(timed out)"], time.perf_counter() - start
    # pytest's short summary (-rfE): "FAILED node - the assertion's first line" (ERROR: a fixture failed).
    failed = {}
    for kind, node, why in re.findall(r"^(FAILED|ERROR) (\S+)(?: - (.*))?$", done.stdout, flags=re.M):
        failed.setdefault(node, f"{'error: ' if kind == 'ERROR' else ''}{why.strip()[:160]}")
    if done.returncode not in (0, 1) and not failed:
        failed = {"(no test ran)": done.stdout.strip().splitlines()[-1] if done.stdout.strip()
                  else done.stderr.strip()[-200:]}
    return done.returncode, dict(sorted(failed.items())), time.perf_counter() - start


def main(argv=None):
    p = argparse.ArgumentParser(prog="python tests/mutations.py", description=__doc__.split("\n")[0])
    p.add_argument("--only", nargs="+", metavar="NAME", help="run these mutants only")
    p.add_argument("--list", action="store_true", help="list the mutants and stop")
    p.add_argument("--full", action="store_true", help="run the whole suite against each mutant")
    p.add_argument("--workers", type=int, default=2, help="pytest-xdist workers (0: one process)")
    p.add_argument("--timeout", type=float, default=1800, help="seconds per pytest run")
    p.add_argument("--no-baseline", action="store_true", help="skip the run on the unchanged copy")
    a = p.parse_args(argv)
    mutants = MUTANTS
    if a.only:
        unknown = sorted(set(a.only) - {m.name for m in MUTANTS})
        if unknown:
            p.error(f"unknown mutant {unknown[0]!r}; --list names them")
        mutants = tuple(m for m in MUTANTS if m.name in a.only)
    if a.list:
        for m in mutants:
            print(f"{m.name}: {m.what} ({m.path}; tests {', '.join(m.tests)})")
        return 0
    rows = []
    with tempfile.TemporaryDirectory(prefix="etc-jax-mutants-") as tmp:
        pristine = Path(tmp) / "pristine"
        copy_checkout(ROOT, pristine)
        if not a.no_baseline:
            tests = ["tests"] if a.full else sorted({t for m in mutants for t in m.tests})
            code, failed, seconds = run_tests(pristine, tests, a.workers, a.timeout)
            failing = f"; failing: {', '.join(failed)}" if failed else ""
            print(f"unchanged copy: exit {code} in {seconds:.0f} s{failing}", flush=True)
            if code != 0:
                print("the tests fail without any mutant: fix that first", file=sys.stderr)
                return 1
        for m in mutants:
            copy = Path(tmp) / m.name
            shutil.copytree(pristine, copy)
            apply(m, copy)
            code, failed, seconds = run_tests(copy, ["tests"] if a.full else list(m.tests), a.workers, a.timeout)
            caught = code != 0
            rows.append((m, caught, failed, seconds))
            print(f"{m.name}: {'caught' if caught else 'MISSED'} in {seconds:.0f} s"
                  + (f" by {len(failed)}: {', '.join(failed)}" if failed else ""), flush=True)
            for node, why in failed.items():
                print(f"    {node}: {why}", flush=True)
            shutil.rmtree(copy)
    print()
    print("| mutant | change | caught | failing tests |")
    print("|---|---|---|---|")
    for m, caught, failed, _ in rows:
        print(f"| `{m.name}` | {m.what} | {'yes' if caught else '**no**'} | {len(failed)}: "
              + (", ".join(f"`{f}`" for f in failed) if failed else "none") + " |")
    return 0 if all(caught for _, caught, _, _ in rows) else 1


if __name__ == "__main__":
    sys.exit(main())
