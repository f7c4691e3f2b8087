"""Run Monte Carlo sweeps from TOML configs.

    python -m benchmarks.sweep [CONFIG.toml ...] [--out DIR] [--replicates N] [--chunk N]
                               [--x64] [--no-resume] [--quiet]
                               [--workers N | --scheduler ADDRESS]

With no config it runs sweeps/default.toml. Results go to results/<name>/ unless
--out says where (with several configs, --out DIR/<name>/ for each).
--workers N runs the chunks on a local Dask cluster of N worker processes
(127.0.0.1 only); --scheduler ADDRESS on an existing Dask cluster. Either way the
chunk files and tables are written here, and equal a one-process run's.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

DEFAULT_CONFIG = Path(__file__).resolve().parents[1] / "sweeps" / "default.toml"


def main(argv=None):
    parser = argparse.ArgumentParser(prog="python -m benchmarks.sweep", description=__doc__.split("\n\n")[0])
    parser.add_argument("configs", nargs="*", type=Path, help=f"sweep configs (default: {DEFAULT_CONFIG.name})")
    parser.add_argument("--out", type=Path, help="output folder (default: results/<name>)")
    parser.add_argument("--replicates", type=int, help="override the number of Monte Carlo draws")
    parser.add_argument("--chunk", type=int, help="override the scenarios per compiled call")
    parser.add_argument("--x64", action="store_true", help="run in float64")
    parser.add_argument("--no-resume", action="store_true", help="discard finished chunks and start over")
    parser.add_argument("--quiet", action="store_true", help="no progress bar")
    parser.add_argument("--workers", type=int, help="run the chunks on a local Dask cluster of N worker processes")
    parser.add_argument("--scheduler", metavar="ADDRESS",
                        help="run the chunks on an existing Dask cluster (e.g. tcp://host:8786)")
    args = parser.parse_args(argv)

    import etc_jax
    from etc_jax.sweep import ConfigError, load_config, run_sweep
    from etc_jax.sweep.executor import open_executor

    etc_jax.use_host_devices()  # one host device per core, before JAX's first computation

    if args.workers is not None and args.scheduler is not None:
        parser.error("give --workers (a local Dask cluster) or --scheduler (an existing one), not both")
    for name, value in (("--replicates", args.replicates), ("--chunk", args.chunk), ("--workers", args.workers)):
        if value is not None and value < 1:
            parser.error(f"{name} must be a positive integer, got {value}")
    configs = args.configs or [DEFAULT_CONFIG]
    loaded = []  # every config checked before a cluster is started
    for path in configs:
        try:
            loaded.append(load_config(path).with_overrides(
                replicates=args.replicates, chunk=args.chunk, dtype="float64" if args.x64 else None))
        except ConfigError as err:
            print(f"error: {err}", file=sys.stderr)
            return 2
    with open_executor(workers=args.workers, scheduler=args.scheduler) as executor:
        for config in loaded:
            out = args.out if args.out is None or len(configs) == 1 else args.out / config.name
            result = run_sweep(config, out, resume=not args.no_resume, progress=not args.quiet,
                               executor=executor)
            meta = result.meta
            rate = meta["scenarios_per_second"]
            print(f"{config.name}: {meta['scenarios']} runs in {meta['wall_seconds']:.1f} s "
                  f"({'%.0f scenarios/s' % rate if rate else 'all chunks reused'}) -> {result.out_dir}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
