"""Reports: figures and text from measured arrays and tables (nothing is simulated here).

- `stats`: rates with 95 % Wilson intervals;
- `figures`: one function per figure, arrays in, matplotlib Figures out;
- `paper_report`: the claim verdicts and REPORT.md of `python -m benchmarks.paper`.
"""

from . import figures, paper_report, stats

__all__ = ["figures", "paper_report", "stats"]
