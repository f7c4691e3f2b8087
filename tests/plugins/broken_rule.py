"""A rule that forgets its trigger: importing this module fails at class definition."""

from etc_jax.mechanisms import BaselineControlled


class Broken(BaselineControlled):
    kind = "broken_rule"
