"""The shipped configs: the repository's `sweeps/` folder, wherever it is.

A wheel carries `sweeps/` as package data, at `etc_jax/_configs/`; a source
checkout's configs are its own `sweeps/` (`etc_jax.sweep.shipped.config_root`).
Battery cases (`battery/`) are not sweep configs: `etc-jax score --battery NAME`
runs them, and the listings here leave them out.

A shipped config is named by its path below that folder without `.toml`:
`default`, `monte_carlo`, `tune/constant_threshold`.
"""

from __future__ import annotations

from pathlib import Path

from etc_jax.sweep.shipped import BATTERIES, config_root

CONFIG_REFERENCE = "docs/config.md"


def shipped_configs(folder: str = "") -> list[str]:
    """The names of the shipped sweep and tuning configs below `folder` (every one by
    default; battery cases never), sorted: those of the top folder first, then each
    subfolder's."""
    root = config_root()
    base = root / folder
    if not base.is_dir():
        return []
    names = [p.relative_to(root).with_suffix("").as_posix() for p in base.rglob("*.toml")]
    names = [name for name in names if name.split("/")[0] != BATTERIES]
    return sorted(names, key=lambda name: (name.count("/"), name))


def shipped_config(name: str) -> Path:
    """The file of the shipped config `name`, or a ValueError listing those there are."""
    path = config_root() / f"{name}.toml"
    if path.is_file():
        return path
    raise ValueError(f"{name}: not a shipped config ({_shipped_text()})")


def _shipped_text() -> str:
    return "shipped: " + (", ".join(shipped_configs()) or f"none found in {config_root()}")


def resolve_config(text: str) -> Path:
    """A config as given on the command line: an existing file, a shipped config's
    name, or else (a name ending in .toml) the path, for the loader to report."""
    path = Path(text)
    if path.is_file() or path.suffix == ".toml":
        return path
    if (config_root() / f"{text}.toml").is_file():
        return shipped_config(text)
    from etc_jax.sweep import ConfigError

    raise ConfigError(f"{text}: no such config file, and not a shipped config ({_shipped_text()})")


def load_sweep_config(text: str, T: float | None = None):
    """The checked `SweepConfig` of a command-line CONFIG, with the horizon `T` in
    place of the file's if given (checked as the file's would be). A shipped config
    is named `sweeps/NAME.toml` in messages and meta.json, wherever it is installed."""
    from etc_jax.sweep.config import parse_config, read_toml

    path = resolve_config(text)
    data, shown = read_toml(path)
    if T is not None:
        data["T"] = T
    if not Path(text).is_file():  # a shipped config, by name
        shown = f"sweeps/{text}.toml"
    return parse_config(data, source=shown)


def listing() -> str:
    """One line per folder of shipped configs, for `etc-jax --help`."""
    names = shipped_configs()
    if not names:
        return f"shipped configs: none found in {config_root()}"
    folders: dict[str, list[str]] = {}
    for name in names:
        folders.setdefault(name.rpartition("/")[0], []).append(name)
    from etc_jax.score.battery import shipped_batteries

    batteries = shipped_batteries()
    return "\n".join(["shipped configs (etc-jax sweep NAME, etc-jax tune tune/NAME):"]
                     + [f"  {', '.join(group)}" for group in folders.values()]
                     + ([f"shipped batteries (etc-jax score --battery NAME): {', '.join(batteries)}"]
                        if batteries else []))
