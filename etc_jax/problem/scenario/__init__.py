"""The Scenario pytree and every check on its inputs. Nothing is simulated here.

A Scenario holds one problem instance (or a batch of them along a leading axis):
the followers' weighted Laplacian L, the leader's pinning weights k, the initial
positions and velocities of followers and leader, and the self-dynamics.

`Scenario.from_arrays` is the checked way in: every problem raises a ValueError
that names it (which input, which scenario of a batch, which row), before anything
is compiled. Agents are numbered from 1 in messages, as in the paper; arrays are
indexed from 0.

`Scenario.from_edges` is the way in for large sparse graphs: the Laplacian is then
an `EdgeLaplacian` (a padded neighbour list) instead of an N x N matrix, checked
and built without ever forming one. `Scenario.apply_laplacian` works on both.

A switching scenario (`from_arrays(..., dwell=...)`) holds K graphs and changes
the active one every `dwell` seconds (`Switching`); the step core asks for the
scenario of the active graph (`Scenario.at_step`), so mechanisms only ever see one
ordinary graph and apply it through `apply_laplacian` as always.

The files: `scenario` (the pytree), `constructors` (the checked ways in, over the
one state helper of `states`), `edges` (the edge-list Laplacian), `switching`
(switching topologies), `checks` (the checks of a dense graph).
"""

from .checks import check_graph
from .edges import EdgeLaplacian, check_edges
from .scenario import Scenario
from .states import default_float
from .switching import SWITCHING_ORDERS, Switching

# Helpers that other modules use, importable from the package too (not in __all__).
from .checks import first_unreached, reachable  # noqa: F401
from .edges import edge_list_of  # noqa: F401
from .switching import SWITCHING_STREAM, cycle_words  # noqa: F401

__all__ = ["Scenario", "EdgeLaplacian", "Switching", "check_graph", "check_edges", "default_float",
           "SWITCHING_ORDERS"]
