"""The build's one addition to pyproject.toml: the repository's sweeps/ folder
travels in the wheel as the package data etc_jax/_configs/ (one copy, mapped at
build time; `etc_jax.cli.configs` finds it there, or a checkout's sweeps/)."""

from setuptools import find_packages, setup

setup(
    packages=find_packages(include=["etc_jax", "etc_jax.*"]) + ["etc_jax._configs"],
    package_dir={"etc_jax._configs": "sweeps"},
    package_data={"etc_jax._configs": ["*.toml", "**/*.toml"]},
)
