"""Where the data that ship with the package are: the configs and the reference scorecards.

A wheel carries the repository's `sweeps/` folder as the package data
`etc_jax/_configs/` and the committed scorecards of `results/score/` as
`etc_jax/_scores/` (setup.py maps both at build time; the repository holds the one
copy). A source checkout, imported from the tree or installed editable, has
neither folder inside the package: there the data are the checkout's own
`sweeps/` and `results/score/`, so that an edit there is what the next command
reads.
"""

from __future__ import annotations

from pathlib import Path

__all__ = ["BATTERIES", "battery_root", "config_root", "score_root"]

# The subfolder of the shipped configs that holds the batteries: its files are cases
# of `etc-jax score`, not configs to sweep or tune.
BATTERIES = "battery"

_PACKAGE = Path(__file__).resolve().parents[1]


def _data_root(packaged: str, *checkout: str) -> Path:
    inside = _PACKAGE / packaged
    return inside if inside.is_dir() else _PACKAGE.parent.joinpath(*checkout)


def config_root() -> Path:
    """The folder of the shipped configs (sweeps, tuning, batteries): the installed
    package's `_configs/`, or the source checkout's `sweeps/`."""
    return _data_root("_configs", "sweeps")


def battery_root() -> Path:
    """The folder of the shipped batteries, one subfolder per version (`v1/`)."""
    return config_root() / BATTERIES


def score_root() -> Path:
    """The folder of the shipped scorecards of every built-in rule, one subfolder per
    mode (`given`, `tuned`, `quick-given`, `quick-tuned`): the installed package's
    `_scores/`, or the source checkout's `results/score/`."""
    return _data_root("_scores", "results", "score")
