"""Small Markdown helpers for the reports: numbers, percentages, tables."""

from __future__ import annotations

import math

import numpy as np

__all__ = ["fmt", "percent", "table"]


def fmt(x, digits=3):
    """A number for a table: inf, n/a for NaN, integers as such, else `digits` significant."""
    if x is None:
        return "n/a"
    if isinstance(x, str):
        return x
    if isinstance(x, (bool, np.bool_)):
        return "yes" if x else "no"
    x = float(x)
    if math.isnan(x):
        return "n/a"
    if math.isinf(x):
        return "inf" if x > 0 else "-inf"
    if x == int(x) and abs(x) < 1e7:
        return str(int(x))
    return f"{x:.{digits}g}"


def table(header, rows):
    """A Markdown table; a "|" inside a cell (as in |d_i|) is escaped."""

    def cell(c):
        return str(c).replace("|", "\\|")

    lines = ["| " + " | ".join(cell(h) for h in header) + " |", "|" + "---|" * len(header)]
    lines += ["| " + " | ".join(cell(c) for c in row) + " |" for row in rows]
    return "\n".join(lines)


def percent(r):
    return f"{100 * r.value:.1f} % [{100 * r.low:.1f}, {100 * r.high:.1f}]"
