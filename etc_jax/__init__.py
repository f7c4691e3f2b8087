"""etc-jax: JAX-vectorised Monte Carlo benchmarks for event-triggered consensus.

    import etc_jax as ej
    sc = ej.paper_scenario("G1", seed=0)
    res = ej.simulate(sc, ej.AdaptiveETM(), T=30.0, dt=1e-3)

Importing etc_jax changes no JAX setting. On a multi-core CPU, call
`ej.use_host_devices()` first (before JAX's first computation) to run on one host
device per core (`etc_jax.sharding`).
"""

from . import sharding  # noqa: E402
from . import mechanisms  # noqa: E402
from .channel import Channel  # noqa: E402
from .dynamics import Pendulum  # noqa: E402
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
from .options import ExecutionOptions  # noqa: E402
from .sharding import use_host_devices  # noqa: E402
from .simulator import FinalState, SimulationResult, Trajectory, simulate  # noqa: E402

__version__ = "0.1.0"

__all__ = [
    "AdaptiveETM",
    "AdaptiveLocalETM",
    "Channel",
    "ConstantThresholdETM",
    "Continuous",
    "DynamicETM",
    "ExecutionOptions",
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
    "check_graph",
    "draw_initial_state",
    "mechanisms",
    "paper_graph",
    "paper_scenario",
    "sharding",
    "simulate",
    "use_host_devices",
]
