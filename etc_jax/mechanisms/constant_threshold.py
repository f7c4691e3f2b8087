"""Constant-threshold ETM: our reconstruction of the "Zhao 2017" baseline.

The text of that reference's triggering rule (its Eq. (7)) is not available to
us; this is a reconstruction from the paper (docs/model.md), and its
form is an option. With zx_i, zv_i the sampled relative errors, agent i
broadcasts (position and velocity) when

    (xhat_i - x_i)^2 + (vhat_i - v_i)^2 >= rho_1 zx_i^2 + rho_2 zv_i^2   (form "relative")

with rho_1 = 0.12 rho, rho_2 = 0.18 rho. Form "degree_normalised" divides the right
side by (L_ii + k_i)^2. rho = 0 broadcasts at every step. The controller is the
baseline controller of `_baseline.py`. The option absolute_floor (mu, nu) adds
mu exp(-nu t) to the right side (ours, off by default; see `_absolute_floor`).
"""

from __future__ import annotations

from typing import Any


from ..core._pytree import static_field
from . import _baseline
from ._absolute_floor import AbsoluteFloor
from .base import Tradeoff

FORMS = ("relative", "degree_normalised")
# The paper's split of one rho into the position and velocity thresholds.
POSITION_WEIGHT = 0.12
VELOCITY_WEIGHT = 0.18


class ConstantThresholdETM(AbsoluteFloor, _baseline.BaselineControlled):
    """Constant relative threshold rho (reconstructed "Zhao 2017" rule)."""

    kind = "constant_threshold"
    # rho scales the whole threshold (rho = 0, a broadcast at every step, lies below
    # the log range).
    tradeoff = Tradeoff("rho", 1e-2, 10.0)

    rho: Any = 0.5
    position_weight: Any = POSITION_WEIGHT
    velocity_weight: Any = VELOCITY_WEIGHT
    form: str = static_field("relative")

    def check(self):
        self._require_choice("form", FORMS)
        self._require("rho", lambda r: r >= 0, "nonnegative")
        self._require("position_weight", lambda w: w >= 0, "nonnegative")
        self._require("velocity_weight", lambda w: w >= 0, "nonnegative")
        super().check()

    def threshold(self, sc, s):
        zx, zv = _baseline.sampled_errors(sc, s)
        rhs = self.rho * (self.position_weight * zx**2 + self.velocity_weight * zv**2)
        if self.form == "degree_normalised":
            rhs = rhs / (sc.laplacian_diagonal + sc.pinning) ** 2
        return rhs

    def trigger_function(self, sc, s, since):
        relative = _baseline.measurement_error(s) - self.threshold(sc, s)
        return self.subtract_floor(relative, s.t)

