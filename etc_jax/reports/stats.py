"""Rates with confidence intervals, for Monte Carlo claims."""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np

__all__ = ["Rate", "rate", "wilson_interval"]

Z_95 = 1.959963984540054  # two-sided 95 % standard normal quantile


def wilson_interval(successes: int, n: int, z: float = Z_95) -> tuple[float, float]:
    """Wilson score interval for a binomial proportion.

    Chosen over the normal (Wald) interval because it stays inside [0, 1] and keeps
    its coverage at rates of 0 or 1, which the claims here often reach.
    """
    if n <= 0:
        raise ValueError(f"n must be positive, got {n}")
    if not 0 <= successes <= n:
        raise ValueError(f"successes must be in [0, n], got {successes} of {n}")
    p = successes / n
    denom = 1 + z**2 / n
    centre = (p + z**2 / (2 * n)) / denom
    half = z * math.sqrt(p * (1 - p) / n + z**2 / (4 * n**2)) / denom
    # At 0 (or n) successes the end is exactly 0 (or 1); rounding would leave ~1e-17.
    low = 0.0 if successes == 0 else max(0.0, centre - half)
    high = 1.0 if successes == n else min(1.0, centre + half)
    return low, high


class Rate(NamedTuple):
    successes: int
    n: int
    low: float
    high: float

    @property
    def value(self) -> float:
        return self.successes / self.n

    def __str__(self) -> str:
        return f"{100 * self.value:.1f} % [{100 * self.low:.1f}, {100 * self.high:.1f}] ({self.successes}/{self.n})"


def rate(outcomes) -> Rate:
    """The rate of True in a boolean array, with its 95 % Wilson interval."""
    outcomes = np.asarray(outcomes, dtype=bool).ravel()
    k, n = int(outcomes.sum()), outcomes.size
    return Rate(k, n, *wilson_interval(k, n))
