"""The documentation site (mkdocs.yml, docs/): it builds, it refuses what it should,
every public name has a docstring, and the pages' examples print what they show.

What runs where: tests/test_api.py runs the ```python blocks of README.md and of the
top-level docs/*.md pages (`doc_blocks.PAGES`); this file runs those of the pages in
docs/'s subfolders (tutorials, semantics, guides, reference), so that no block runs twice.
"""

import importlib.util
import os
import shutil
import subprocess
import sys
import textwrap
from pathlib import Path

import pytest

import doc_blocks

ROOT = Path(__file__).resolve().parents[1]
HAS_MKDOCS = all(importlib.util.find_spec(m) is not None
                 for m in ("mkdocs", "material", "mkdocstrings", "mkdocstrings_handlers.python"))
needs_mkdocs = pytest.mark.skipif(
    not HAS_MKDOCS, reason="mkdocs, mkdocs-material or mkdocstrings[python] is not installed "
                           "(they are in the test extra: pip install -e '.[test]')")


def build(config: Path, site: Path):
    env = {**os.environ, "NO_MKDOCS_2_WARNING": "1"}
    return subprocess.run([sys.executable, "-m", "mkdocs", "build", "--strict", "-f", str(config), "-d", str(site)],
                          cwd=config.parent, env=env, capture_output=True, text=True, timeout=300)


@needs_mkdocs
def test_site_builds_strict(tmp_path):
    """`mkdocs build --strict`: any warning (a broken link or anchor, a page missing from
    the navigation, a perf table the hook cannot compute) fails it."""
    done = build(ROOT / "mkdocs.yml", tmp_path / "site")
    assert done.returncode == 0, done.stdout + done.stderr
    site = tmp_path / "site"
    # The hook's tables and the results/ reports are on the site.
    performance = (site / "performance" / "index.html").read_text()
    assert "<table>" in performance and "perf-table:" not in performance
    assert (site / "results" / "paper" / "REPORT" / "index.html").is_file()
    assert (site / "results" / "paper" / "fig1_positions.png").is_file()
    # The API pages are generated from the docstrings.
    api = (site / "reference" / "api" / "etc_jax" / "index.html").read_text()
    assert "Simulate <code>mechanism</code> on <code>scenario</code>" in api


@needs_mkdocs
def test_strict_build_fails_on_a_broken_link_and_a_page_not_in_the_navigation(tmp_path):
    """The site's own settings catch the mistakes a strict build is there for."""
    shutil.copy(ROOT / "mkdocs.yml", tmp_path / "mkdocs.yml")
    shutil.copytree(ROOT / "docs", tmp_path / "docs")
    for name in ("results", "etc_jax"):
        (tmp_path / name).symlink_to(ROOT / name)
    (tmp_path / "docs" / "orphan.md").write_text("# Orphan\n\nSee [nowhere](nowhere.md).\n")
    done = build(tmp_path / "mkdocs.yml", tmp_path / "site")
    out = done.stdout + done.stderr
    assert done.returncode != 0
    assert "orphan.md" in out and "not included in the \"nav\"" in out
    assert "nowhere.md" in out


def test_public_names_have_docstrings():
    """Every name of `etc_jax.__all__`, `etc_jax.mechanisms.__all__` and
    `etc_jax.sweep.__all__` has a docstring in its source, as the API pages read it
    (griffe, the library mkdocstrings uses): a module's, class's or function's own
    docstring, or, for a constant, the string literal right after its assignment.
    The docstrings that NamedTuple and dataclass make up from the fields
    ("SimulationResult(triggers, ...)") do not count: they are not in the source."""
    griffe = pytest.importorskip("griffe")
    package = griffe.load("etc_jax", search_paths=[str(ROOT)], resolve_aliases=True, resolve_external=False)
    missing, count = [], 0
    for module in (package, package["mechanisms"], package["sweep"]):
        names = [n if isinstance(n, str) else n.name for n in module.exports]
        assert names, f"{module.path} has no __all__"
        for name in names:
            count += 1
            member = module[name]
            if not (member.docstring and member.docstring.value.strip()):
                missing.append(f"{module.path}.{name}")
    assert count >= 70
    assert not missing, f"public names without a docstring: {missing}"


def site_hook():
    spec = importlib.util.spec_from_file_location("docs_site_hook", ROOT / "docs" / "hooks" / "site.py")
    hook = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(hook)
    return hook


@needs_mkdocs
def test_perf_table_hook_pivots_a_csv(tmp_path):
    hook = site_hook()
    (tmp_path / "t.csv").write_text(textwrap.dedent("""\
        table,label,mechanism,dtype,rate,cpu,cores,versions,load_start,load_end
        main,fast,a,float32,14430000.0,X,2,jax=1,0.5,0.6
        main,fast,b,float32,0.1591,X,2,jax=1,0.6,1.4
        main,slow,a,float32,212.6,X,2,jax=1,1.0,1.1
        other,fast,a,float32,1.0,Y,2,jax=1,9.0,9.0
        """))
    spec = hook.parse_spec("t.csv | where: table=main | rows: label | columns: mechanism | value: rate "
                           "| command: python -m benchmarks.perf")
    table = hook.table(spec, folder=tmp_path)
    assert table.splitlines()[:5] == ["| label | a | b |", "|---|---|---|",
                                      "| fast | 1.44e7 | 0.159 |", "| slow | 213 |  |", ""]
    assert "Made by `python -m benchmarks.perf`." in table
    assert "Machine: X, 2 cores; jax=1; load average 0.5-1.4 over these rows." in table
    # Two rows in one cell, a missing column, an empty selection: the build fails.
    errors = hook.PluginError
    with pytest.raises(errors, match="two rows"):
        hook.table(hook.parse_spec("t.csv | rows: label | columns: mechanism | value: rate"), folder=tmp_path)
    with pytest.raises(errors, match="no column"):
        hook.table(hook.parse_spec("t.csv | rows: speed | value: rate"), folder=tmp_path)
    with pytest.raises(errors, match="no row"):
        hook.table(hook.parse_spec("t.csv | where: table=none | rows: label | value: rate"), folder=tmp_path)


def subfolder_pages():
    """The docs pages whose blocks tests/test_api.py does not run (module docstring)."""
    covered = {p.resolve() for p in doc_blocks.pages(ROOT)}
    return [p for p in sorted((ROOT / "docs").glob("*/**/*.md")) if p.resolve() not in covered]


@pytest.mark.parametrize("page", subfolder_pages(), ids=lambda p: str(p.relative_to(ROOT / "docs")))
def test_pages_print_what_they_show(page, tmp_path, monkeypatch):
    """Every ```python block of the page runs as written, as a user runs it (float32,
    JAX's default), and prints what its ```text block shows (tests/doc_blocks.py). The
    blocks run in a folder holding what a clean clone has of results/default."""
    shutil.copytree(ROOT / "results" / "default", tmp_path / "results" / "default",
                    ignore=shutil.ignore_patterns("runs.csv", "agents.csv", "chunks"))
    monkeypatch.chdir(tmp_path)
    for block in doc_blocks.blocks(page):
        doc_blocks.check(block)


def test_every_subfolder_page_is_checked():
    pages = subfolder_pages()
    assert any(p.parent.name == "tutorials" for p in pages) and len(pages) >= 10
    assert sum(len(doc_blocks.blocks(p)) for p in pages) >= 15


def test_the_readme_performance_table_is_the_committed_csv():
    """The README cannot build itself as the site does: its table sits between a
    perf-table marker and `<!-- /perf-table -->`, and must be what the hook renders
    from the committed results/perf CSV (regenerate it from the marker after a perf
    run)."""
    import re

    text = (ROOT / "README.md").read_text()
    found = re.findall(r"<!--\s*perf-table:(.*?)-->\n(.*?)\n<!-- /perf-table -->", text, re.S)
    assert found, "README.md has no perf-table block"
    hook = site_hook()
    for spec, shown in found:
        assert shown.strip() == hook.table(hook.parse_spec(spec)).strip()
