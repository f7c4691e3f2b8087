"""`etc-jax score`: score event-triggering rules on the standard battery (ETC-Bench).

    etc-jax score [MECH ...] [--battery v1] [--quick] [--tune] [--out DIR] [--workers N]

Each MECH is a built-in kind with parameters (``constant_threshold:rho=0.05``), a
plugin (``my_rules:MyRule``, parameters after a second colon) or a TOML file of
[[mechanism]] blocks; with none, every built-in rule is scored. Given rules are
ranked against the built-in ones of a scorecard folder (--against, by default the
shipped one of the same mode) when it was made on the same battery.
"""

from __future__ import annotations

import argparse
import os
import shlex
import sys
from pathlib import Path

from etc_jax.sweep.shipped import score_root

__all__ = ["main"]

# Written below the working folder, as `etc-jax sweep` writes results/<name>/.
RESULTS = Path("results") / "score"


def mode_name(quick: bool, tune: bool) -> str:
    return ("quick-" if quick else "") + ("tuned" if tune else "given")


def reference_folder(quick: bool, tune: bool) -> Path:
    """The shipped scorecard of every built-in rule for a mode: the one the package
    carries (a wheel), or the source checkout's results/score/<mode>."""
    return score_root() / mode_name(quick, tune)


def parser(prog):
    p = argparse.ArgumentParser(prog=prog, description="Score event-triggering rules on the ETC-Bench battery: "
                                "scorecard.csv, leaderboard.csv, scorecard.png/.svg and REPORT.md "
                                "(docs/benchmark.md).")
    p.add_argument("mechanisms", nargs="*", metavar="MECH",
                   help="kind[:name=value,...], module:Class[:name=value,...] or a .toml of [[mechanism]] blocks "
                        "(default: every built-in rule)")
    p.add_argument("--battery", default="v1", help="a shipped battery (v1) or a battery folder (default: v1)")
    p.add_argument("--quick", action="store_true", help="fewer replicates, same cases (each case's quick_replicates)")
    p.add_argument("--tune", action="store_true",
                   help="choose each rule's trade-off value per case on tuning replicates, then score afresh")
    p.add_argument("--out", default=None,
                   help="output folder (default: results/score/<mode> of the working folder, or results/score/custom "
                        "with MECHs)")
    p.add_argument("--workers", type=int, default=None, help="run the sweeps on N local Dask worker processes")
    p.add_argument("--against", default=None,
                   help="a score folder whose other rules join the ranking (default: the shipped one of this mode "
                        "when MECHs are given; 'none': rank the given rules alone)")
    p.add_argument("--cases", default=None,
                   help="score these cases of the battery only (comma-separated names); the report says so")
    p.add_argument("--reuse", action="store_true",
                   help="rebuild from the runs an earlier score left in --out for the same configs, even where "
                        "the package has changed since (tables, figure and report only)")
    p.add_argument("--battery-hash", action="store_true",
                   help="print the hash of the battery's cases as they are (what battery.toml records) and exit")
    return p


def main(argv=None, prog="etc-jax score") -> int:
    args = parser(prog).parse_args(argv)
    if args.workers is not None and args.workers < 1:
        print(f"error: --workers must be at least 1, got {args.workers}", file=sys.stderr)
        return 2
    import etc_jax
    from etc_jax.sweep.executor import open_executor

    from .battery import load_battery, unchecked_hash
    from .protocol import builtin_entries, parse_entry
    from .run import read_scorecard, score

    # Plugins in the working directory import as they do under `python -m` (whose
    # sys.path starts with it), also from the installed `etc-jax` script.
    if os.getcwd() not in sys.path and "" not in sys.path:
        sys.path.insert(0, os.getcwd())
    try:
        if args.battery_hash:
            print(unchecked_hash(args.battery))
            return 0
        battery = load_battery(args.battery)
        if args.cases:
            battery = battery.subset(args.cases.split(","))
        entries = [e for text in args.mechanisms for e in parse_entry(text)] or builtin_entries()
    except ValueError as err:
        print(f"error: {err}", file=sys.stderr)
        return 2
    against = None
    if args.mechanisms and args.against != "none":
        folder = Path(args.against) if args.against else reference_folder(args.quick, args.tune)
        found = read_scorecard(folder)
        if found is not None and found[1].get("battery_hash") == battery.hash \
                and not found[1].get("battery_partial") \
                and found[1].get("quick") == args.quick and found[1].get("tune") == args.tune:
            against = found
        else:
            print(f"note: no scorecard of battery {battery.name} ({battery.hash}) in this mode in {folder}; "
                  "ranking the given rules alone (run `etc-jax score` with no MECH into that folder first)",
                  file=sys.stderr)
    out = args.out or RESULTS / ("custom" if args.mechanisms else mode_name(args.quick, args.tune))
    etc_jax.use_host_devices()  # before JAX's first computation
    etc_jax.use_loop_kernels()
    command = " ".join([prog, *map(shlex.quote, argv if argv is not None else sys.argv[1:])])
    with open_executor(workers=args.workers) as executor:
        result = score(entries, battery, out, quick=args.quick, tune=args.tune, executor=executor,
                       workers=args.workers, against=against, command=command, reuse=args.reuse)
    print(f"wrote {result.out}/: scorecard.csv, leaderboard.csv, scorecard.png/.svg, REPORT.md")
    print(result.leaderboard[["rank", "mechanism", "mean_score", "cases_settled_90"]].to_string(index=False))
    return 0


if __name__ == "__main__":
    sys.exit(main())
