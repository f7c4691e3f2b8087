"""The `etc-jax` console command: one entry point for the benchmark commands.

    etc-jax sweep [CONFIG ...] [options]   Monte Carlo sweeps (benchmarks/sweep.py)
    etc-jax paper [options]                the paper's example and claims (benchmarks/paper.py)
    etc-jax tune [CONFIG] [options]        tune a mechanism with optax (benchmarks/tune.py)
    etc-jax perf [options]                 performance measurements (benchmarks/perf.py)
    etc-jax score [MECH ...] [options]     score rules on the ETC-Bench battery (etc_jax/score/cli.py)
    etc-jax conditioning [options]         how trigger counts move under last-bit changes (benchmarks/conditioning.py)

Installed by pip (pyproject.toml, [project.scripts]); `python -m benchmarks.<command>`
does the same. Each command chooses the JAX host devices before JAX's first
computation, and a Ctrl-C ends it with one line and exit status 130.
"""

from __future__ import annotations

import importlib
import sys

COMMANDS = {
    "sweep": "Monte Carlo sweeps from TOML configs (paths, or shipped configs by name)",
    "paper": "reproduce the paper's numerical example and check its claims (results/paper/)",
    "tune": "tune a mechanism's parameters with optax, then check them on fresh replicates",
    "perf": "performance measurements against numpy and numba baselines (results/perf/)",
    "score": "score rules on the ETC-Bench battery: scorecard, leaderboard, figure, report (results/score/)",
    "conditioning": "count spread under 1-ulp changes of the initial state, grid and located (results/conditioning/)",
}


def usage() -> str:
    from benchmarks.sweep import CONFIG_REFERENCE, shipped_configs

    lines = ["usage: etc-jax {" + ",".join(COMMANDS) + "} ...", "",
             "Event-triggered consensus benchmarks (etc-jax).", "", "commands:"]
    width = max(map(len, COMMANDS))
    lines += [f"  {name:{width}s} {text}" for name, text in COMMANDS.items()]
    names = shipped_configs()
    lines += ["", "shipped sweep configs (etc-jax sweep NAME): " + (", ".join(names) if names else "none found"),
              f"config reference (every key and its default): {CONFIG_REFERENCE}",
              "etc-jax COMMAND --help documents each command's options and defaults."]
    return "\n".join(lines)


def main(argv=None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    if not argv or argv[0] in ("-h", "--help"):
        print(usage())
        return 0 if argv else 2
    command, rest = argv[0], argv[1:]
    if command not in COMMANDS:
        print(f"error: unknown command {command!r}; choose one of {', '.join(COMMANDS)}", file=sys.stderr)
        return 2
    try:
        # Each command chooses the host devices itself (etc_jax.use_host_devices),
        # before JAX's first computation.
        module = importlib.import_module(f"benchmarks.{command}")
        if command == "sweep":
            return module.run(rest, prog="etc-jax sweep")
        return module.main(rest, prog=f"etc-jax {command}") or 0
    except KeyboardInterrupt:
        print(f"interrupted: etc-jax {command} stopped"
              + ("; finished chunks are kept and rerunning the same command resumes" if command == "sweep"
                 else "; its outputs may be incomplete, rerun the same command to redo them"), file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
