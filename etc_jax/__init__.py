"""etc-jax: JAX-vectorised Monte Carlo benchmarks for event-triggered consensus.

    import etc_jax as ej
    sc = ej.paper_scenario("G1", seed=0)
    res = ej.simulate(sc, ej.AdaptiveETM(), T=30.0, dt=1e-3)
"""

from . import sharding

# One host device per core (before JAX's first computation; see etc_jax.sharding).
sharding.use_default_host_devices()

from . import mechanisms  # noqa: E402
from .dynamics import DoubleIntegrator, Duffing, Pendulum, VanDerPol  # noqa: E402
from .graphs import G1, G2, G2_PRINTED, PAPER_PINNING, draw_initial_state, paper_graph, paper_scenario  # noqa: E402
from .mechanisms import (  # noqa: E402
    AdaptiveETM,
    AdaptiveLocalETM,
    ConstantThresholdETM,
    Continuous,
    DynamicETM,
    ExponentialETM,
    Mechanism,
    OpenLoop,
    Periodic,
)
from .scenario import Scenario, check_graph  # noqa: E402
from .simulator import FinalState, SimulationResult, Trajectory, simulate  # noqa: E402

__version__ = "0.1.0"

__all__ = [
    "AdaptiveETM",
    "AdaptiveLocalETM",
    "ConstantThresholdETM",
    "Continuous",
    "DoubleIntegrator",
    "Duffing",
    "DynamicETM",
    "ExponentialETM",
    "FinalState",
    "G1",
    "G2",
    "G2_PRINTED",
    "Mechanism",
    "OpenLoop",
    "PAPER_PINNING",
    "Pendulum",
    "Periodic",
    "Scenario",
    "SimulationResult",
    "Trajectory",
    "VanDerPol",
    "check_graph",
    "draw_initial_state",
    "mechanisms",
    "paper_graph",
    "paper_scenario",
    "sharding",
    "simulate",
]
