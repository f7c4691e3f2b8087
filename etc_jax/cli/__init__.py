"""The `etc-jax` console command: one entry point for the benchmark commands.

    etc-jax sweep [CONFIG ...] [options]   Monte Carlo sweeps (etc_jax.cli.sweep)
    etc-jax paper [options]                the paper's example and claims (etc_jax.cli.paper)
    etc-jax tune [CONFIG] [options]        tune a mechanism with optax (etc_jax.cli.tune)
    etc-jax score [MECH ...] [options]     score rules on the ETC-Bench battery (etc_jax.score.cli)
    etc-jax conditioning [options]         how trigger counts move under last-bit changes (etc_jax.cli.conditioning)
    etc-jax perf [options]                 performance measurements, from a source checkout (benchmarks/perf.py)

Installed by pip (pyproject.toml, [project.scripts]). In a source checkout
`python -m benchmarks.<command>` does the same. Each command chooses the JAX host
devices before JAX's first computation, and a Ctrl-C ends it with one line and
exit status 130.

A command is a module with `main(argv, prog) -> int | None` (None: 0); one entry
of `COMMANDS` adds one.

Layer rule: may import everything; nothing in the package imports it.
"""

from __future__ import annotations

import importlib
import sys
from pathlib import Path
from typing import NamedTuple


class Command(NamedTuple):
    """A subcommand: the module whose `main(argv, prog)` runs it, and its help line."""

    module: str
    help: str
    # What a Ctrl-C leaves behind, said after "interrupted: etc-jax NAME stopped".
    interrupted: str = "its outputs may be incomplete, rerun the same command to redo them"
    # Only in a source checkout: the module is in its benchmarks/ folder, which the
    # wheel does not install (the numpy and numba peers of the performance tables).
    checkout_only: bool = False


COMMANDS = {
    "sweep": Command("etc_jax.cli.sweep", "Monte Carlo sweeps from TOML configs (paths, or shipped configs by name)",
                     interrupted="finished chunks are kept and rerunning the same command resumes"),
    "paper": Command("etc_jax.cli.paper", "reproduce the paper's numerical example and check its claims (results/paper/)"),
    "tune": Command("etc_jax.cli.tune", "tune a mechanism's parameters with optax, then check them on fresh replicates"),
    "score": Command("etc_jax.score.cli", "score rules on the ETC-Bench battery: scorecard, leaderboard, figure, "
                     "report (results/score/)"),
    "conditioning": Command("etc_jax.cli.conditioning",
                            "count spread under 1-ulp changes of the initial state, grid and located (results/conditioning/)"),
    "perf": Command("benchmarks.perf", "performance measurements against numpy and numba baselines (results/perf/; "
                    "from a source checkout)", checkout_only=True),
}


def usage() -> str:
    from .configs import CONFIG_REFERENCE, listing

    lines = ["usage: etc-jax {" + ",".join(COMMANDS) + "} ...", "",
             "Event-triggered consensus benchmarks (etc-jax).", "", "commands:"]
    width = max(map(len, COMMANDS))
    lines += [f"  {name:{width}s} {command.help}" for name, command in COMMANDS.items()]
    lines += ["", listing(),
              f"config reference (every key and its default): {CONFIG_REFERENCE} of the documentation",
              "etc-jax COMMAND --help documents each command's options and defaults."]
    return "\n".join(lines)


def _checkout_module(name: str):
    """`benchmarks.<x>` from a source checkout: importable as it is (run from the
    checkout's root), or found beside the package that is running (an editable
    install, which maps only the package). None from a wheel."""
    try:
        return importlib.import_module(name)
    except ModuleNotFoundError as err:
        if err.name not in ("benchmarks", name):
            raise
    root = Path(__file__).resolve().parents[2]
    if not (root / Path(*name.split("."))).with_suffix(".py").is_file():
        return None
    sys.path.insert(0, str(root))
    return importlib.import_module(name)


def run(name: str, argv=None, prog: str | None = None) -> int:
    """Run command `name` on `argv`; its exit status. A Ctrl-C is one line and 130."""
    command = COMMANDS[name]
    prog = prog or f"etc-jax {name}"
    try:
        if command.checkout_only:
            module = _checkout_module(command.module)
            if module is None:
                print(f"error: {prog} needs a source checkout of etc-jax (its benchmarks/ folder holds the numpy "
                      f"and numba peers it measures against); there run python -m {command.module}", file=sys.stderr)
                return 2
        else:
            module = importlib.import_module(command.module)
        # Each command chooses the host devices itself (etc_jax.use_host_devices),
        # before JAX's first computation.
        return module.main(argv, prog=prog) or 0
    except KeyboardInterrupt:
        print(f"interrupted: {prog} stopped; {command.interrupted}", file=sys.stderr)
        return 130


def main(argv=None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    if not argv or argv[0] in ("-h", "--help"):
        print(usage())
        return 0 if argv else 2
    name, rest = argv[0], argv[1:]
    if name not in COMMANDS:
        print(f"error: unknown command {name!r}; choose one of {', '.join(COMMANDS)}", file=sys.stderr)
        return 2
    return run(name, rest)


if __name__ == "__main__":
    sys.exit(main())
