"""Monte Carlo sweeps: TOML config -> plan -> chunks of scenarios -> tables and plots.

    from etc_jax.sweep import load_config, run_sweep
    result = run_sweep(load_config("sweeps/default.toml"))

Layer rule: may import the library's layers and the analysis layer (reports, plots), never
the public names' module (etc_jax/__init__.py), score, tune or the command lines.
"""

from .config import ConfigError, SweepConfig, check_default_gains, load_config, parse_config
from .outputs import SweepTables, load_sweep, replot
from .runner import SweepInterrupted, SweepResult, config_hash, run_sweep

__all__ = ["ConfigError", "SweepConfig", "SweepInterrupted", "SweepResult", "SweepTables", "check_default_gains",
           "config_hash", "load_config", "load_sweep", "parse_config", "replot", "run_sweep"]
