"""ETC-Bench: score event-triggering rules on a versioned battery of cases.

    from etc_jax.score import load_battery, parse_entry, score
    battery = load_battery("v1")
    result = score(parse_entry("constant_threshold:rho=0.05"), battery, "results/score/custom")

The battery (`battery`), the protocol (`protocol`), the metrics (`metrics`), the
scorecard and leaderboard (`scorecard`), the figure and the report; the command
line is `etc-jax score` (`cli.main`). Documented in docs/benchmark.md.

Layer rule (jobs, with etc_jax.tune): may import everything but the command lines.
"""

from .battery import Battery, Case, battery_hash, load_battery
from .protocol import Entry, builtin_entries, parse_entry, score_case
from .run import ScoreResult, read_scorecard, score
from .scorecard import cell_scores, leaderboard, scorecard_rows

__all__ = ["Battery", "Case", "Entry", "ScoreResult", "battery_hash", "builtin_entries", "cell_scores",
           "leaderboard", "load_battery", "parse_entry", "read_scorecard", "score", "score_case", "scorecard_rows"]
