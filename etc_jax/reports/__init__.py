"""Reports: figures and text from measured arrays and tables (nothing is simulated here).

- `stats`: rates with 95 % Wilson intervals;
- `figures`: one function per figure, arrays in, matplotlib Figures out;
- `claims`: the paper's claims and their verdicts, from measured numbers;
- `paper_report`: the text of REPORT.md of `python -m benchmarks.paper`;
- `markdown`: number formatting and tables for both.

Layer rule (analysis, with etc_jax.plots): may import the library's layers, never a job.
"""

from . import claims, figures, markdown, paper_report, stats

__all__ = ["claims", "figures", "markdown", "paper_report", "stats"]
