"""etc-jax: JAX-vectorised Monte Carlo benchmarks for event-triggered consensus.

    import etc_jax as ej
    sc = ej.paper_scenario("G1", seed=0)
    res = ej.simulate(sc, ej.AdaptiveETM(), T=30.0, dt=1e-3)

Importing etc_jax changes no JAX setting. On a multi-core CPU, call
`ej.use_host_devices()` first (before JAX's first computation) to run on one host
device per core, and `ej.use_loop_kernels()` to compile each simulation loop as
one kernel (`etc_jax.execution.sharding`; the command lines call both).

The package is layered (docs/architecture.md): core, execution, problem, theory,
mechanisms and simulation are subpackages, each importing only those before it;
this module may import every layer up to the sweep job.
"""

from .execution import sharding
from . import mechanisms
# Plots of the event log; matplotlib is imported by the functions themselves, on first use.
from . import plots
from .problem.channel import Channel
from .simulation.event_modes import Grid, Located
from .problem.dynamics import DoubleIntegrator, Duffing, Pendulum, VanDerPol
from .problem.graphs import G1, G2, G2_PRINTED, PAPER_PINNING, draw_initial_state, paper_graph, paper_scenario
from .mechanisms import (
    AdaptiveETM,
    AdaptiveLocalETM,
    ConstantThresholdETM,
    Continuous,
    DynamicETM,
    DynamicRegularisedETM,
    ExponentialETM,
    Mechanism,
    OpenLoop,
    PETC,
    Periodic,
    TimeRegularisedETM,
)
from .problem.scenario import EdgeLaplacian, Scenario, check_graph
from .execution.options import ExecutionOptions
from .execution.sharding import use_host_devices, use_loop_kernels
from .simulation.simulator import (FinalState, SimulationResult, Trajectory, bind_batch, execution_plan, simulate,
                                   step_function)
from .core.version import __version__  # noqa: F401 (etc_jax.__version__)


def load_sweep(path):
    """The run, agent and summary tables (pandas) and the meta of the sweep in folder
    `path`; see `etc_jax.sweep.outputs.load_sweep`.

        sweep = ej.load_sweep("results/default")
        sweep.summary[["mechanism", "rho", "topology", "settled_rate", "triggers_ok_median"]]
    """
    # Imported here so that `import etc_jax` does not load pandas and matplotlib.
    from .sweep.outputs import load_sweep as load

    return load(path)


__all__ = [
    "AdaptiveETM",
    "AdaptiveLocalETM",
    "Channel",
    "ConstantThresholdETM",
    "Continuous",
    "DoubleIntegrator",
    "Duffing",
    "DynamicETM",
    "DynamicRegularisedETM",
    "EdgeLaplacian",
    "ExecutionOptions",
    "ExponentialETM",
    "FinalState",
    "G1",
    "G2",
    "G2_PRINTED",
    "Grid",
    "Located",
    "Mechanism",
    "OpenLoop",
    "PAPER_PINNING",
    "PETC",
    "Pendulum",
    "Periodic",
    "Scenario",
    "SimulationResult",
    "TimeRegularisedETM",
    "Trajectory",
    "VanDerPol",
    "bind_batch",
    "check_graph",
    "draw_initial_state",
    "execution_plan",
    "load_sweep",
    "mechanisms",
    "paper_graph",
    "paper_scenario",
    "plots",
    "sharding",
    "simulate",
    "step_function",
    "use_host_devices",
    "use_loop_kernels",
]
