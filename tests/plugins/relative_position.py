"""A user's own mechanism, written as the README's "Your own mechanism" shows it.

Named in a sweep config as ``kind = "plugins.relative_position:RelativePosition"``
(the tests folder is on sys.path).
"""

from typing import Any

from etc_jax.mechanisms import BaselineControlled, measurement_error, sampled_errors


class RelativePosition(BaselineControlled):
    kind = "relative_position"
    sigma: Any = 0.05
    def trigger_function(self, sc, s, since):
        zx, _ = sampled_errors(sc, s)
        return measurement_error(s) - self.sigma * zx**2
