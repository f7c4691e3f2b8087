"""The code blocks of the documentation, and the output they show.

Convention (README.md and docs/*.md): a ```python block that prints is followed
directly (blank lines between allowed) by a ```text block holding what it prints.
The test runs the python block as a user would (float32, JAX's defaults) and
compares what it printed with the text block:

- text outside numbers must match exactly, up to whitespace: runs of spaces and
  line breaks count as one space, and none is needed next to a bracket (numpy pads
  its arrays' columns to the widest entry);
- a number shown without a decimal point or exponent (a count, a shape) must be
  the printed value exactly;
- any other number is compared to its shown digits: the printed value must lie
  within half a unit of the last digit shown (0.0123 stands for [0.01225,
  0.01235]). So a block may show fewer digits than it prints, and does where the
  printed digits depend on rounding (float32 arithmetic, the order of operations
  on another CPU or device count): the page then says how many digits are shown
  and why, next to the block.

Where only some digits of a number are reproducible, the text block shows what
was printed and an HTML comment between the two blocks (invisible on the page)
says how to compare, number by number, counted from 1 through the whole output:

    <!-- output: numbers 9-11: 2 digits; numbers 13: not compared -->

("2 digits": significant digits). The page says why, in words, next to the block.

A ```python block without a text block after it is run and its output ignored.
A recipe that needs what a test cannot have (a batch cluster) is fenced ```py and
is not run.
"""

from __future__ import annotations

import contextlib
import io
import math
import re
import textwrap
from dataclasses import dataclass
from pathlib import Path

FENCE = re.compile(r"^(?P<indent>[ \t]*)```(?P<lang>[\w-]*)[ \t]*\n(?P<body>.*?)^(?P=indent)```[ \t]*$",
                   re.M | re.S)
DIRECTIVE = re.compile(r"<!--\s*output:(?P<rules>.*?)-->", re.S)
NUMBER = re.compile(r"[-+]?(?:\d+\.\d*|\.\d+|\d+)(?:[eE][-+]?\d+)?")
PAGES = ("README.md", "docs/*.md")


@dataclass(frozen=True)
class Block:
    path: Path
    line: int  # where the python block starts (1-based)
    code: str
    shown: str | None  # the text block right after it, or None
    rules: dict | None = None  # number (1-based) -> significant digits compared, or None: not compared

    def __str__(self):
        return f"{self.path.name}:{self.line}"


def blocks(path: Path) -> list[Block]:
    """Every ```python block of `path`, each with the ```text block that follows it."""
    text = Path(path).read_text()
    fences = list(FENCE.finditer(text))
    out = []
    for i, fence in enumerate(fences):
        if fence.group("lang") != "python":
            continue
        shown, rules = None, None
        between = text[fence.end():fences[i + 1].start()] if i + 1 < len(fences) else "x"
        directive = DIRECTIVE.search(between)
        if i + 1 < len(fences) and fences[i + 1].group("lang") == "text" and not DIRECTIVE.sub("", between).strip():
            shown = textwrap.dedent(fences[i + 1].group("body"))
            rules = parse_rules(directive.group("rules")) if directive else {}
        out.append(Block(Path(path), text.count("\n", 0, fence.start()) + 1,
                         textwrap.dedent(fence.group("body")), shown, rules))
    return out


def parse_rules(text):
    """'numbers 9-11: 2 digits; numbers 13: not compared' -> {9: 2, 10: 2, 11: 2, 13: None}."""
    rules = {}
    for part in filter(None, (p.strip() for p in text.split(";"))):
        match = re.fullmatch(r"numbers? ([\d,\s-]+):\s*(?:(\d+) digits?|(not compared))", part)
        if not match:
            raise ValueError(f"cannot read the output rule {part!r}")
        for item in match.group(1).split(","):
            first, _, last = item.strip().partition("-")
            for k in range(int(first), int(last or first) + 1):
                rules[k] = int(match.group(2)) if match.group(2) else None
    return rules


def pages(root: Path) -> list[Path]:
    return [p for pattern in PAGES for p in sorted(Path(root).glob(pattern))]


def check(block: Block):
    """Run `block` as a user runs it (float32, JAX's default); fail where it prints
    without showing its output, or prints other than what its ```text block shows."""
    import jax

    assert block.shown is not None or "print(" not in block.code, f"{block}: prints but shows no output"
    with jax.enable_x64(False):
        printed = run(block)
    if block.shown is not None:
        problem = mismatch(printed, block.shown, block.rules)
        assert problem is None, f"{block}: {problem}\nprinted:\n{printed}"


def run(block: Block) -> str:
    """Run the block in a fresh namespace; what it printed."""
    printed = io.StringIO()
    with contextlib.redirect_stdout(printed):
        exec(compile(block.code, str(block.path), "exec"), {"__name__": "__main__"})
    return printed.getvalue()


def _words(text):
    """The text between numbers, whitespace normalised."""
    text = re.sub(r"\s+", " ", text)
    text = re.sub(r"([\[(]) ", r"\1", text)
    return re.sub(r" ([\])])", r"\1", text).strip()


def _split(text):
    """(the text with each number replaced by #, the numbers as written)."""
    numbers = NUMBER.findall(text)
    return _words(NUMBER.sub("#", text)), numbers


def half_unit(shown: str) -> float:
    """Half a unit of the last digit of a number as written ("0.0123" -> 5e-5)."""
    mantissa, _, exponent = shown.lower().partition("e")
    decimals = len(mantissa.partition(".")[2])
    return 0.5 * 10.0 ** (int(exponent or 0) - decimals)


def agrees(printed: str, shown: str, digits: int | None = None) -> bool:
    """Whether the printed number is the shown one (module docstring), compared to at
    most `digits` significant digits where given."""
    tolerance = 0.0 if re.fullmatch(r"[-+]?\d+", shown) else half_unit(shown)
    if digits is not None and float(shown) != 0:
        tolerance = max(tolerance, 0.5 * 10.0 ** (math.floor(math.log10(abs(float(shown)))) - digits + 1))
    return abs(float(printed) - float(shown)) <= tolerance * (1 + 1e-9)


def mismatch(printed: str, shown: str, rules: dict | None = None) -> str | None:
    """None where `printed` is what `shown` says (under `rules`, `Block.rules`),
    else what differs."""
    rules = rules or {}
    words_p, numbers_p = _split(printed)
    words_s, numbers_s = _split(shown)
    if words_p != words_s:
        return f"the text differs:\n  printed: {words_p}\n  shown:   {words_s}"
    if len(numbers_p) != len(numbers_s):
        return f"{len(numbers_p)} numbers printed, {len(numbers_s)} shown"
    bad = [(k, p, s) for k, (p, s) in enumerate(zip(numbers_p, numbers_s), 1)
           if not (k in rules and rules[k] is None) and not agrees(p, s, rules.get(k))]
    if bad:
        return "numbers differ (number: printed, shown): " + ", ".join(f"({k}: {p}, {s})" for k, p, s in bad)
    return None
