"""The wheel: built from the sources, installed (not editable) into a fresh virtual
environment, its `etc-jax` command run from an empty folder.

The environment sees this interpreter's packages (--system-site-packages), so that
nothing is downloaded: the wheel is installed with --no-deps --no-index. The build
runs on a copy of the sources, so that no build/ folder of the checkout (which
setuptools reuses) can put stale files into the wheel.
"""

import importlib.util
import os
import shutil
import subprocess
import sys
import zipfile
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
SOURCES = ("etc_jax", "benchmarks", "sweeps", "results/score", "pyproject.toml", "setup.py", "MANIFEST.in",
           "README.md")
TINY = ('name = "tiny"\nseed = 1\nreplicates = 4\nT = 0.2\ndt = 0.001\n'
        '[topology]\nfamily = "paper:G1"\n[[mechanism]]\nkind = "adaptive"\n')


def _can_build_wheels():
    from importlib import metadata

    try:  # not imported: setuptools replaces distutils on import
        version = tuple(int(p) for p in metadata.version("setuptools").split(".")[:2])
    except metadata.PackageNotFoundError:
        return False
    # bdist_wheel is setuptools' own from 70.1 on, the wheel package's before.
    return version >= (70, 1) or importlib.util.find_spec("wheel") is not None


pytestmark = pytest.mark.skipif(
    importlib.util.find_spec("venv") is None or importlib.util.find_spec("pip") is None
    or not _can_build_wheels(), reason="needs venv, pip and a setuptools that builds wheels")


def _run(args, cwd, env, timeout=300):
    done = subprocess.run([str(a) for a in args], cwd=cwd, env=env, capture_output=True, text=True,
                          timeout=timeout)
    assert done.returncode == 0, f"{args}: {done.stdout}\n{done.stderr}"
    return done


@pytest.fixture(scope="module")
def installed(tmp_path_factory):
    """(the built wheel, the venv's bin folder, an environment without the checkout)."""
    base = tmp_path_factory.mktemp("wheel")
    source = base / "source"
    source.mkdir()
    for name in SOURCES:
        if (ROOT / name).is_dir():
            shutil.copytree(ROOT / name, source / name,
                            ignore=shutil.ignore_patterns("__pycache__", "*.pyc", "chunks"))
        else:
            shutil.copy2(ROOT / name, source / name)
    # Neither the checkout nor the editable install of it may stand in for the wheel.
    env = {k: v for k, v in os.environ.items() if k not in ("PYTHONPATH", "VIRTUAL_ENV")}
    env.update(PIP_NO_INDEX="1", PIP_DISABLE_PIP_VERSION_CHECK="1", JAX_PLATFORMS="cpu")
    _run([sys.executable, "-m", "pip", "wheel", "--no-deps", "--no-build-isolation", "-w", base / "dist", "."],
         source, env)
    (wheel,) = (base / "dist").glob("etc_jax-*.whl")
    _run([sys.executable, "-m", "venv", "--system-site-packages", base / "venv"], base, env)
    bin_dir = base / "venv" / "bin"
    _run([bin_dir / "python", "-m", "pip", "install", "--no-deps", "--no-index", wheel], base, env)
    return wheel, bin_dir, env


def test_the_wheel_ships_the_package_and_the_configs_but_no_benchmarks(installed):
    wheel, _, _ = installed
    names = zipfile.ZipFile(wheel).namelist()
    top = {name.split("/")[0] for name in names}
    assert top == {"etc_jax", wheel.name.split("-")[0] + "-" + wheel.name.split("-")[1] + ".dist-info"}, top
    # Every config of sweeps/ (subfolders included) once, byte for byte, and nothing else.
    shipped = {p.relative_to(ROOT / "sweeps").as_posix(): p.read_bytes() for p in (ROOT / "sweeps").rglob("*.toml")}
    packed = {n[len("etc_jax/_configs/"):]: zipfile.ZipFile(wheel).read(n)
              for n in names if n.startswith("etc_jax/_configs/")}
    assert packed == shipped
    # The committed scorecards that `etc-jax score MECH` ranks against, and only their tables.
    scores = {p.relative_to(ROOT / "results" / "score").as_posix()
              for p in (ROOT / "results" / "score").glob("*/*")
              if p.name in ("scorecard.csv", "leaderboard.csv", "meta.json")}
    assert scores and {n[len("etc_jax/_scores/"):] for n in names if n.startswith("etc_jax/_scores/")} == scores
    assert "etc_jax/cli/__init__.py" in names
    entry = zipfile.ZipFile(wheel).read(next(n for n in names if n.endswith("entry_points.txt"))).decode()
    assert "etc-jax = etc_jax.cli:main" in entry


def test_the_installed_command_runs_from_an_empty_folder(installed, tmp_path):
    _, bin_dir, env = installed
    where = _run([bin_dir / "python", "-c", "import etc_jax; print(etc_jax.__file__)"], tmp_path, env).stdout
    assert Path(where.strip()).is_relative_to(bin_dir.parent), where
    helped = _run([bin_dir / "etc-jax", "--help"], tmp_path, env).stdout
    for name in ("default", "monte_carlo", "tune/constant_threshold"):
        assert name in helped, helped
    # A shipped config by name, from the package data: found (the error is the
    # missing tables of --replot, not an unknown config), nothing simulated.
    replot = subprocess.run([bin_dir / "etc-jax", "sweep", "default", "--replot"], cwd=tmp_path, env=env,
                            capture_output=True, text=True, timeout=300)
    assert replot.returncode == 2 and "results/default/summary.csv: not found" in replot.stderr, replot.stderr
    # The shipped battery, from the package data: loaded, its hash checked against
    # the released one (nothing simulated).
    from etc_jax.score.battery import RELEASED

    hashed = _run([bin_dir / "etc-jax", "score", "--battery-hash"], tmp_path, env).stdout.strip()
    assert hashed == RELEASED[1], hashed
    # A run: tables, report and figures under results/<name>/ of the working folder.
    (tmp_path / "tiny.toml").write_text(TINY)
    _run([bin_dir / "etc-jax", "sweep", "tiny.toml", "--quiet"], tmp_path, env)
    out = tmp_path / "results" / "tiny"
    for name in ("summary.csv", "meta.json", "REPORT.md", "tradeoff_paper_G1_N6.png"):
        assert (out / name).is_file(), name
    # perf needs a checkout: one line saying so (where no other install provides
    # the checkout's benchmarks package, e.g. an old editable install).
    probe = "import importlib.util; print(importlib.util.find_spec('benchmarks') is None)"
    if _run([bin_dir / "python", "-c", probe], tmp_path, env).stdout.strip() != "True":
        return
    perf = subprocess.run([bin_dir / "etc-jax", "perf", "--quick"], cwd=tmp_path, env=env, capture_output=True,
                          text=True, timeout=300)
    assert perf.returncode == 2 and "needs a source checkout" in perf.stderr
    assert len(perf.stderr.strip().splitlines()) == 1, perf.stderr
