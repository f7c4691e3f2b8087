"""Summary rows made by hand, for the figure and report rules (no simulation).

`point` writes one row of summary.csv with every column the figures and REPORT.md
read, from a few numbers: the run count, how many settled, diverged and were
flagged at the event cap, and the medians. The intervals are the median +- 10 %
(rates +- 0.1, clipped): the rules under test read the medians and the rates, not
how the intervals were drawn.
"""

from __future__ import annotations

import numpy as np
import pandas as pd

SETTING = {"name": "synthetic", "T": 20.0, "dt": [0.001], "dtype": "float32", "method": "rk4", "tol": 0.01,
           "replicates": 64, "reference": "adaptive", "grid_columns": ["rho"],
           "mechanisms": ["adaptive", "ct", "open_loop"], "events": ["grid"], "max_events_per_step": None}


def point(mechanism, rho=np.nan, *, count=64, settled=0, diverged=0, flagged=0, triggers=100.0,
          settled_triggers=None, unflagged=None, settling=5.0, final_error=0.5, topology="small_world",
          agents=20, dt=0.001, events="grid", step=0, paired_with="", paired=np.nan):
    """One summary row; `settled_triggers` defaults to `triggers`, `unflagged` (the
    broadcasts of the unflagged runs) to `triggers`."""
    settled_triggers = triggers if settled_triggers is None else settled_triggers
    unflagged = triggers if unflagged is None else unflagged
    row = dict(mechanism=mechanism, rho=rho, topology=topology, agents=agents, dt=dt, events=events, count=count,
               settled_rate=settled / count, diverged_rate=diverged / count, settled_count=settled,
               diverged_count=diverged, flagged_count=flagged, flagged_rate=flagged / count,
               final_error_median=np.inf if diverged > count / 2 else final_error,
               diverged_step_count=float(step), diverged_state_count=float(diverged - step),
               diverged_step_rate=step / count, diverged_state_rate=(diverged - step) / count,
               zeno_suspected_rate=flagged / count, event_overflow_total=flagged, reference="adaptive",
               paired_with=paired_with)
    for name in ("settled", "diverged"):
        rate = row[f"{name}_rate"]
        row[f"{name}_rate_low"], row[f"{name}_rate_high"] = max(0.0, rate - 0.1), min(1.0, rate + 0.1)
    medians = {"triggers_ok": triggers if diverged < count else np.nan,
               "triggers_settled": settled_triggers if settled else np.nan,
               "settling_time": settling if settled else np.nan,
               "triggers_ok_unflagged": unflagged if diverged + flagged < count else np.nan,
               "triggers_settled_unflagged": unflagged if settled > flagged else np.nan,
               "paired_triggers": paired, "paired_triggers_ok": paired, "paired_settling": np.nan}
    for prefix, value in medians.items():
        row[f"{prefix}_median"] = value
        row[f"{prefix}_ci_low"], row[f"{prefix}_ci_high"] = 0.9 * value, 1.1 * value
    row["paired_triggers_ok_pairs"] = row["paired_pairs"] = 0 if np.isnan(paired) else count
    row["paired_settling_pairs"] = 0
    return row


def table(rows):
    return pd.DataFrame(rows)


def issue_block(**block):
    """The block of the issue's figure: a constant threshold over rho in {0.01, ...,
    1} that settles at small rho, diverges at rho = 1 and chatters into the event cap
    at rho = 0.05; an adaptive ETM with about 12 broadcasts that never settles; an open
    loop that never broadcasts."""
    rows = [point("ct", 0.01, settled=60, triggers=90000.0, **block),
            point("ct", 0.02, settled=58, triggers=40000.0, **block),
            point("ct", 0.05, settled=40, flagged=10, triggers=6000.0, unflagged=7000.0, **block),
            point("ct", 0.1, settled=20, diverged=4, triggers=2000.0, **block),
            point("ct", 1.0, diverged=64, triggers=np.nan, **block),
            point("adaptive", settled=0, triggers=12.0, final_error=1.1, **block),
            point("open_loop", settled=0, triggers=0.0, final_error=1.2, **block)]
    return table(rows)
