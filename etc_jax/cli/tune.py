"""Tune a mechanism's parameters with optax through the smoothed simulator, then
check them in the exact simulator on fresh replicates.

    etc-jax tune [CONFIG] [--out DIR] [--quiet]
    python -m benchmarks.tune ...        (the same, from a source checkout)

A CONFIG is a path to a TOML file or a shipped config's name; with none it runs
the shipped tune/constant_threshold (sweeps/tune/constant_threshold.toml). Writes to
results/tune/<name>/: history.csv (the optimisation), runs/agents/summary.csv and
plots of the evaluation (defaults against tuned values, paired), tuned.toml (a
[[mechanism]] block to paste into a sweep), tuning.json.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from .configs import resolve_config

DEFAULT_CONFIG = "tune/constant_threshold"


def main(argv=None, prog="etc-jax tune"):
    parser = argparse.ArgumentParser(prog=prog, description=__doc__.split("\n\n")[0])
    parser.add_argument("config", nargs="?", default=DEFAULT_CONFIG,
                        help=f"tuning config, a path or a shipped name (default: {DEFAULT_CONFIG})")
    parser.add_argument("--out", type=Path, help="output folder (default: results/tune/<name>)")
    parser.add_argument("--quiet", action="store_true")
    args = parser.parse_args(argv)

    import etc_jax
    from etc_jax.sweep import ConfigError
    from etc_jax.tune import load_tune_config, run_tuning

    etc_jax.use_host_devices()  # one host device per core, before JAX's first computation
    etc_jax.use_loop_kernels()  # each simulation loop one XLA:CPU kernel (etc_jax.execution.sharding)

    try:
        config, settings = load_tune_config(resolve_config(args.config))
    except ConfigError as err:
        print(f"error: {err}", file=sys.stderr)
        return 2
    tuned, result = run_tuning(config, settings, args.out, progress=not args.quiet)
    summary = result.summary
    # Broadcasts of the runs that did not diverge, and paired over the pairs where neither
    # did (a run that blew up counts its broadcasts up to the blow-up).
    columns = ["mechanism", "count", "settled_rate", "diverged_rate", "triggers_ok_median", "triggers_ok_ci_low",
               "triggers_ok_ci_high", "settling_time_median", "paired_triggers_ok_median"]
    runs = result.runs
    by_target = (runs["settled"] & (runs["settling_time"] <= settings.target)).groupby(runs["mechanism"]).mean()
    table = summary[columns].assign(settled_by_target=summary["mechanism"].map(by_target))
    print("tuned:", ", ".join(f"{k} = {v:.4g}" for k, v in tuned.items()))
    print(table.to_string(index=False))
    print(f"-> {result.out_dir}")
    return 0

