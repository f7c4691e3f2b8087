"""Run Monte Carlo sweeps from TOML configs.

    etc-jax sweep [CONFIG ...] [--out DIR] [--replicates N] [--T SECONDS]
                  [--chunk N] [--x64] [--no-resume] [--replot] [--quiet]
                  [--workers N | --scheduler ADDRESS]
    python -m benchmarks.sweep ...        (the same, from a source checkout)

A CONFIG is a path to a TOML file, or the name of a shipped config (`monte_carlo`
for sweeps/monte_carlo.toml, `etc_jax.cli.configs`). With none it runs the
shipped `default`. Results go to results/<name>/ below the working directory
unless --out says where (with several configs, --out DIR/<name>/ for each).
--workers N runs the chunks on a local Dask cluster of N worker processes
(127.0.0.1 only); --scheduler ADDRESS on an existing Dask cluster. Either way the
chunk files and tables are written here, and equal a one-process run's.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from .configs import CONFIG_REFERENCE, config_root, load_sweep_config, shipped_configs

DEFAULT_CONFIG = "default"


def _epilog():
    names = shipped_configs()
    listed = ", ".join(names) if names else f"none (no configs in {config_root()})"
    return (f"shipped configs (by name): {listed}. Every config key and the default it takes when "
            f"left out: {CONFIG_REFERENCE} of the documentation. Ctrl-C keeps the finished chunks: "
            f"rerunning the same command resumes.")


def main(argv=None, prog="etc-jax sweep"):
    parser = argparse.ArgumentParser(prog=prog, description=__doc__.split("\n\n")[0], epilog=_epilog())
    parser.add_argument("configs", nargs="*", metavar="CONFIG",
                        help="config paths or shipped config names (default: default)")
    parser.add_argument("--out", type=Path, help="output folder (default: results/<name>)")
    parser.add_argument("--replicates", type=int, help="override the number of Monte Carlo draws")
    parser.add_argument("--T", type=float, metavar="SECONDS",
                        help="override the horizon (a short trial run; the output folder is the same)")
    parser.add_argument("--chunk", type=int, help="override the scenarios per compiled call")
    parser.add_argument("--x64", action="store_true", help="run in float64")
    parser.add_argument("--no-resume", action="store_true", help="discard finished chunks and start over")
    parser.add_argument("--replot", action="store_true",
                        help="simulate nothing: redraw the figures and REPORT.md from the tables in the output folder")
    parser.add_argument("--quiet", action="store_true", help="no progress on stderr")
    parser.add_argument("--workers", type=int, help="run the chunks on a local Dask cluster of N worker processes")
    parser.add_argument("--scheduler", metavar="ADDRESS",
                        help="run the chunks on an existing Dask cluster (e.g. tcp://host:8786)")
    args = parser.parse_args(argv)

    import etc_jax
    from etc_jax.sweep import ConfigError, SweepInterrupted, check_default_gains, replot, run_sweep
    from etc_jax.sweep.executor import open_executor

    etc_jax.use_host_devices()  # one host device per core, before JAX's first computation
    etc_jax.use_loop_kernels()  # each simulation loop one XLA:CPU kernel (etc_jax.execution.sharding)

    if args.workers is not None and args.scheduler is not None:
        parser.error("give --workers (a local Dask cluster) or --scheduler (an existing one), not both")
    for name, value in (("--replicates", args.replicates), ("--chunk", args.chunk), ("--workers", args.workers)):
        if value is not None and value < 1:
            parser.error(f"{name} must be a positive integer, got {value}")
    try:
        # Every config is checked before anything is computed or a cluster started.
        configs = [load_sweep_config(c, T=args.T).with_overrides(
            replicates=args.replicates, chunk=args.chunk, dtype="float64" if args.x64 else None)
            for c in args.configs or [DEFAULT_CONFIG]]
        if not args.replot:
            for config in configs:
                check_default_gains(config)
    except ConfigError as err:
        print(f"error: {err}", file=sys.stderr)
        return 2
    outs = [args.out if args.out is None or len(configs) == 1 else args.out / config.name for config in configs]
    outs = [out if out is not None else Path("results") / config.name for out, config in zip(outs, configs)]
    if args.replot:
        for config, out in zip(configs, outs):
            try:
                names = replot(out)
            except ValueError as err:
                print(f"error: {err}", file=sys.stderr)
                return 2
            print(f"{config.name}: redrew {len(names)} figure files and REPORT.md from the tables -> {out}")
        return 0
    with open_executor(workers=args.workers, scheduler=args.scheduler) as executor:
        for config, out in zip(configs, outs):
            try:
                result = run_sweep(config, out, resume=not args.no_resume, progress=not args.quiet,
                                   executor=executor)
            except SweepInterrupted as stop:
                print(f"interrupted: {stop.kept} of {stop.total} chunks of {config.name} are kept in "
                      f"{stop.chunk_dir}; rerun the same command to resume", file=sys.stderr)
                return 130
            meta = result.meta
            rate = meta["scenarios_per_second"]
            print(f"{config.name}: {meta['scenarios']} runs in {meta['wall_seconds']:.1f} s "
                  f"({f'{rate:.3g} scenarios/s' if rate else 'all chunks reused'}) -> {result.out_dir}")
    return 0
