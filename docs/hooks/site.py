"""MkDocs hooks of the documentation site (registered in mkdocs.yml under `hooks:`).

Two jobs, both so that no measured number is typed by hand into a page:

- `on_files`: the committed reports under results/ that the navigation names
  (e.g. `results/paper/REPORT.md`) become pages of the site, with the PNG figures
  of their folders, so the site shows the findings as the commands wrote them.
- `on_page_markdown`: a marker

      <!-- perf-table: perf.csv | where: table=main | rows: label, graph
           | columns: mechanism, dtype | value: rate | command: python -m benchmarks.perf -->

  is replaced by a markdown table computed from `results/perf/perf.csv` when the
  site is built: one row per distinct value of the `rows` columns, one column per
  distinct value of the `columns` columns (or, without `columns`, one per `value`
  column), each cell the `value` of the one CSV row that matches (three significant
  digits). Under the table: the command that makes the file and the machine, read
  from the CSV's own columns (`cpu`, `cores`, `versions`, `load_start`, `load_end`).
  A marker that names a missing file or column, selects no row, or puts two rows in
  one cell fails the build.
"""

from __future__ import annotations

import csv
import math
import re
from pathlib import Path

from mkdocs.exceptions import PluginError
from mkdocs.structure.files import File

ROOT = Path(__file__).resolve().parents[2]
PERF = ROOT / "results" / "perf"
MARKER = re.compile(r"<!--\s*perf-table:(?P<spec>.*?)-->", re.S)


# ---------------------------------------------------------------------------
# results/ reports as pages


def _nav_paths(nav):
    """Every page path named in the navigation (nested lists and dicts)."""
    if isinstance(nav, str):
        yield nav
    elif isinstance(nav, dict):
        for value in nav.values():
            yield from _nav_paths(value)
    elif isinstance(nav, list):
        for item in nav:
            yield from _nav_paths(item)


def on_files(files, config):
    for path in _nav_paths(config["nav"] or []):
        if not path.startswith("results/"):
            continue
        source = ROOT / path
        if not source.is_file():
            raise PluginError(f"the navigation names {path}, which does not exist")
        for item in [source, *sorted(source.parent.glob("*.png"))]:
            uri = item.relative_to(ROOT).as_posix()
            if files.get_file_from_path(uri) is None:
                files.append(File.generated(config, uri, abs_src_path=str(item)))
    return files


# ---------------------------------------------------------------------------
# tables from results/perf/*.csv


def parse_spec(spec: str) -> dict:
    """'perf.csv | where: table=main | rows: label | value: rate' -> a dict of lists."""
    parts = [p.strip() for p in spec.split("|")]
    out = {"file": parts[0], "where": {}, "rows": [], "columns": [], "value": [], "command": ""}
    for part in parts[1:]:
        key, sep, text = part.partition(":")
        key = key.strip()
        if not sep or key not in out or key == "file":
            raise PluginError(f"perf-table: cannot read {part!r}")
        if key == "where":
            for cond in filter(None, (c.strip() for c in text.split(","))):
                name, eq, value = cond.partition("=")
                if not eq:
                    raise PluginError(f"perf-table: cannot read the condition {cond!r}")
                out["where"][name.strip()] = value.strip()
        elif key == "command":
            out["command"] = text.strip()
        else:
            out[key] = [c.strip() for c in text.split(",") if c.strip()]
    if not out["rows"] or not out["value"]:
        raise PluginError(f"perf-table: {parts[0]} needs rows: and value:")
    return out


def number(text: str) -> str:
    """A CSV number in three significant digits: 14430000.0 -> 1.44e7, 0.1591 -> 0.159."""
    if text in ("", None):
        return ""
    try:
        x = float(text)
    except ValueError:
        return text
    if not math.isfinite(x) or x == 0:
        return f"{x:g}"
    if 1e-2 <= abs(x) < 1e4:
        return f"{x:.3g}"
    mantissa, exponent = f"{x:.2e}".split("e")
    return f"{mantissa}e{int(exponent)}"


def _span(values) -> str:
    values = sorted({float(v) for v in values if v not in ("", None)})
    if not values:
        return ""
    return f"{values[0]:.1f}" if values[0] == values[-1] else f"{values[0]:.1f}-{values[-1]:.1f}"


def _distinct(rows, column):
    return ", ".join(dict.fromkeys(r[column] for r in rows if r.get(column)))


def table(spec: dict, folder: Path = PERF) -> str:
    """The markdown table (and its command and machine lines) that `spec` asks for."""
    path = folder / spec["file"]
    if not path.is_file():
        raise PluginError(f"perf-table: {path} does not exist")
    with path.open(newline="") as f:
        rows = list(csv.DictReader(f))
    header = rows[0].keys() if rows else []
    for column in [*spec["where"], *spec["rows"], *spec["columns"], *spec["value"]]:
        if column not in header:
            raise PluginError(f"perf-table: {spec['file']} has no column {column!r}")
    rows = [r for r in rows if all(r[k] == v for k, v in spec["where"].items())]
    if not rows:
        raise PluginError(f"perf-table: no row of {spec['file']} has {spec['where']}")

    def key(row, columns):
        return tuple(row[c] for c in columns)

    row_keys = list(dict.fromkeys(key(r, spec["rows"]) for r in rows))
    if spec["columns"]:
        col_keys = [(c, v) for c in dict.fromkeys(key(r, spec["columns"]) for r in rows) for v in spec["value"]]
    else:
        col_keys = [((), v) for v in spec["value"]]
    cells = {}
    for r in rows:
        for col, value in col_keys:
            if spec["columns"] and key(r, spec["columns"]) != col:
                continue
            at = (key(r, spec["rows"]), col, value)
            if at in cells:
                raise PluginError(f"perf-table: two rows of {spec['file']} fall in the cell {at}; "
                                  "add a column to rows:, columns: or where:")
            cells[at] = r[value]

    def col_title(col, value):
        words = " ".join(c for c in col if c)
        if len(spec["value"]) > 1 or not words:
            words = f"{words} `{value}`".strip()
        return words

    lines = ["| " + ", ".join(spec["rows"]) + " | " + " | ".join(col_title(c, v) for c, v in col_keys) + " |",
             "|" + "---|" * (len(col_keys) + 1)]
    for rk in row_keys:
        lines.append("| " + ", ".join(x for x in rk if x) + " | "
                     + " | ".join(number(cells.get((rk, c, v), "")) for c, v in col_keys) + " |")
    cells_are = ", ".join(f"`{v}`" for v in spec["value"])
    machine = [f"{_distinct(rows, 'cpu')}, {_distinct(rows, 'cores')} cores" if "cpu" in header else "",
               _distinct(rows, "versions") if "versions" in header else "",
               f"load average {_span([r[c] for r in rows for c in ('load_start', 'load_end')])} over these rows"
               if "load_start" in header else ""]
    notes = [f"Cells: {cells_are} of `results/perf/{spec['file']}`, read when this site was built."]
    if spec["command"]:
        notes.append(f"Made by `{spec['command']}`.")
    notes.append("Machine: " + "; ".join(m for m in machine if m) + ".")
    return "\n".join(lines) + "\n\n" + " ".join(notes) + "\n"


def on_page_markdown(markdown, page, config, files):
    return MARKER.sub(lambda m: table(parse_spec(m.group("spec"))), markdown)
