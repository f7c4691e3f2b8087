"""The build's one addition to pyproject.toml: two folders of the repository travel
in the wheel as package data, mapped at build time (one copy each, in the
repository): sweeps/ as etc_jax/_configs/ (the shipped configs and batteries) and
the committed scorecards of results/score/ as etc_jax/_scores/ (what `etc-jax score
MECH` ranks a rule against). `etc_jax.sweep.shipped` finds them there, or in a
checkout's own folders."""

from setuptools import find_packages, setup

setup(
    packages=find_packages(include=["etc_jax", "etc_jax.*"]) + ["etc_jax._configs", "etc_jax._scores"],
    package_dir={"etc_jax._configs": "sweeps", "etc_jax._scores": "results/score"},
    package_data={"etc_jax._configs": ["*.toml", "**/*.toml"],
                  "etc_jax._scores": ["*/scorecard.csv", "*/leaderboard.csv", "*/meta.json"]},
)
