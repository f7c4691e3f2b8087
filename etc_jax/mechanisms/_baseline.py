"""The baseline controller shared by the constant-threshold rule and its relatives.

docs/model.md (the paper prints the neighbour sum with the wrong
sign; this is the stable one):

    u_i = -a sum_j L_ij (xhat_j + vhat_j) - a k_i ((x_i - x_0) + (v_i - v_0))

Agents broadcast position and velocity. The coupling gain a needs centralized
knowledge; its default is the sufficient condition of "Zhao 2017" with a margin:

    a = margin * 2 rho_f / lambda_min(H + H^T),   rho_f = Lipschitz constant of f

`BaselineControlled` is the base class of every rule with this controller: it
declares the fields `gain` and `margin`, so such a rule writes only its trigger.
"""

from __future__ import annotations

import dataclasses
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from ..theory import _spectrum
from ..problem.scenario import EdgeLaplacian, first_unreached, reachable
from .base import Mechanism

# The default margin over the reference's sufficient gain condition (docs/model.md).
GAIN_MARGIN = 1.5
"""The default `margin` of the spectral gain: margin * 2 rho_f / lambda_min(H + H^T)."""


class PositionVelocity(NamedTuple):
    """Held values of a rule that broadcasts both position and velocity."""

    x: Any
    v: Any


def spectral_gain(sc, margin):
    """margin * 2 rho_f / lambda_min(H + H^T): centralized, needs the spectrum of H.

    On a directed graph (`sc.directed`) H + H^T need not be positive definite;
    the condition weighs H by P = diag(p), H^T p = 1 (p > 0: H is a nonsingular
    M-matrix when every follower is reachable from the leader), for which
    P H + H^T P is positive definite:

        a = margin * 2 rho_f max_i p_i / lambda_min(P H + H^T P),

    the same bound for the Lyapunov function e^T P e (P = I: the undirected one).

    Switching scenarios (undirected): the largest of the K graphs' gains, valid
    under any switching when each graph alone reaches every follower.

    Edge-list scenarios (`Scenario.from_edges`): the same quantities without an
    N x N matrix, lambda_min by an iterative lower-bound estimate and p by a sparse
    solve (`etc_jax.theory._spectrum`); NaN (a NaN gain) where the estimate does not
    converge: pass `gain` then.
    """
    if sc.switching is not None:
        # Switching graphs: V = e^T e is common to every graph, so the gain must meet
        # each graph's bound: the largest of them (undirected only; the scenario says
        # why there is none otherwise, see `gain_problem`).
        if sc.directed:
            raise ValueError("spectral_gain: a directed switching scenario has no common spectral gain; "
                             "pass gain=")
        return jnp.max(jnp.stack([spectral_gain(sc.graph(j), margin) for j in range(sc.switching.n_graphs)]))
    if sc.is_edge_list:
        lam_min, p_max = _spectrum.lambda_min_sym_of(sc)
        return margin * 2.0 * sc.dynamics.lipschitz * p_max / lam_min
    h = sc.H
    if sc.directed:
        p = jnp.linalg.solve(h.T, jnp.ones_like(h[:, 0]))
        weighted = p[:, None] * h + h.T * p[None, :]
        return margin * 2.0 * sc.dynamics.lipschitz * jnp.max(p) / jnp.linalg.eigvalsh(weighted)[0]
    lam_min = jnp.linalg.eigvalsh(h + h.T)[0]
    return margin * 2.0 * sc.dynamics.lipschitz / lam_min


def bind_gain(mechanism, sc):
    """The mechanism with gain=None replaced by the spectral default for `sc` (defined
    where `gain_problem(sc)` is "", which `BaselineControlled.check_scenario` checks
    on the host before anything is traced)."""
    if mechanism.gain is not None:
        return mechanism
    return dataclasses.replace(mechanism, gain=spectral_gain(sc, mechanism.margin))


def dynamics_gain_problem(dynamics, batch=None) -> str:
    """Why margin * 2 rho_f / lambda_min(...) cannot serve as a default gain for
    these dynamics: rho_f = 0 (an open loop) or no global Lipschitz constant;
    "" when it can. Evaluated once on concrete values, per scenario (`batch`: the
    number of scenarios along the dynamics' leading axis, None for one)."""
    if batch is not None and jax.tree_util.tree_leaves(dynamics):
        rho = jax.vmap(lambda d: d.lipschitz)(dynamics)
    else:
        rho = dynamics.lipschitz
    rho = np.broadcast_to(np.asarray(rho, dtype=np.float64), (1,) if batch is None else (batch,))
    model = type(dynamics).__name__

    def where(b):
        return f" in scenario {b}" if batch is not None else ""

    if not np.all(np.isfinite(rho)):
        b = int(np.argwhere(~np.isfinite(rho))[0, 0])
        return (f"{model}'s f has no global Lipschitz constant{where(b)}, so the spectral default "
                "gain margin * 2 rho_f / lambda_min(...) is not defined")
    if np.any(rho <= 0):
        b = int(np.argwhere(rho <= 0)[0, 0])
        return (f"the Lipschitz constant rho_f of {model}'s f is {rho[b]:g}{where(b)}, so the "
                "spectral default gain margin * 2 rho_f / lambda_min(...) would be 0 (an open loop)")
    return ""


# Why switching digraphs have no spectral default gain (`switching_gain_problem`); a
# sweep config says so before anything runs (`BaselineControlled.default_gain_problem`).
DIRECTED_SWITCHING_GAIN_PROBLEM = ("a directed switching scenario has no common spectral default gain (each "
                                   "digraph's condition uses its own weights P_j, which give no common Lyapunov "
                                   "function)")


def switching_gain_problem(sc) -> str:
    """Why the spectral default gain is not defined for the switching graphs of `sc`
    ("" when it is). The default is the largest over the graphs of each one's spectral
    gain, margin * 2 rho_f / lambda_min(H_j + H_j^T): with V = e^T e common to every
    graph, each graph alone must then have H_j + H_j^T positive definite, i.e. reach
    every follower from the leader. A digraph's condition weighs each graph by its own
    P_j, which gives no common Lyapunov function, so there is no default for digraphs."""
    if sc.directed:
        return DIRECTED_SWITCHING_GAIN_PROBLEM
    n, batched = sc.n_agents, sc.batch_size is not None
    size = sc.batch_size or 1
    dense = [lap.dense() if isinstance(lap, EdgeLaplacian) else lap for lap in sc.switching.laplacians]
    lap4 = np.stack([np.broadcast_to(np.asarray(lap, np.float64), (size, n, n)) for lap in dense], axis=1)
    pin3 = np.stack([np.broadcast_to(np.asarray(pin, np.float64), (size, n))
                     for pin in sc.switching.pinnings], axis=1)
    k_graphs = lap4.shape[1]
    eps = float(np.finfo(sc.dtype).eps)
    scale = np.maximum(1.0, np.abs(lap4).max(axis=(2, 3)))[:, :, None, None]
    links = (lap4 < -16 * n * eps * scale).reshape(-1, n, n).astype(np.float32)
    reached = reachable((pin3 > 0).reshape(-1, n), links)
    if reached.all():
        return ""
    flat, missing = first_unreached(reached)
    b, j = divmod(flat, k_graphs)
    where = f"scenario {b}, " if batched else ""
    return (f"{where}graph {j} alone does not reach agents {(missing + 1).tolist()} from the leader, so "
            "no spectral gain holds for every graph (the default is the largest over graphs of margin * "
            "2 rho_f / lambda_min(H_j + H_j^T), defined when each graph alone reaches every follower)")


def gain_problem(sc) -> str:
    """Why the spectral default gain is not defined for scenario (or batch) `sc`, ""
    when it is: its dynamics (`dynamics_gain_problem`) or its switching graphs
    (`switching_gain_problem`). Host-side, on concrete values."""
    problem = dynamics_gain_problem(sc.dynamics, sc.batch_size)
    if not problem and sc.switching is not None:
        problem = switching_gain_problem(sc)
    return problem



def neighbour_sums(sc, s):
    """(L hx, L hv, L (hx + hv)) of the held (and received) values, as one (N, 3)
    product, so that a dense Laplacian is read once for the controller and the
    sampled errors alike: 1.7x faster than three products on the Monte Carlo's
    50-agent chunks (README, "Larger dense networks"). L (hx + hv) is a column of
    its own, not L hx + L hv, so that the controller's arithmetic is what it was."""
    held = s.held
    own = jnp.stack([held.x, held.v, held.x + held.v], axis=-1)
    heard = None if s.received is None else jnp.stack(
        [s.received.x, s.received.v, s.received.x + s.received.v], axis=-1)
    q = sc.apply_laplacian(own, heard)
    return q[:, 0], q[:, 1], q[:, 2]


def control(sc, s, gain):
    """u_i: the neighbour term from own and received held values, the leader term
    from the agent's own (measured) state and the leader's exact state."""
    neighbours = neighbour_sums(sc, s)[2]
    leader = sc.pinning * ((s.x - s.leader_x) + (s.v - s.leader_v))
    return -gain * (neighbours + leader)


def sampled_errors(sc, s):
    """(zx, zv): the relative sampled position and velocity errors of each agent."""
    qx, qv, _ = neighbour_sums(sc, s)
    return qx + sc.pinning * (s.held.x - s.leader_x), qv + sc.pinning * (s.held.v - s.leader_v)


def measurement_error(s):
    """(xhat_i - x_i)^2 + (vhat_i - v_i)^2."""
    return (s.held.x - s.x) ** 2 + (s.held.v - s.v) ** 2


def relative_slack(sc, s, sigma):
    """sigma z_i^2 - e_i^2, z_i^2 = zx_i^2 + zv_i^2, e_i^2 the measurement error:
    positive while the static relative rule e_i^2 >= sigma z_i^2 stays silent
    (the dynamic rules' slack; the time-regularised rules' trigger is its negative)."""
    zx, zv = sampled_errors(sc, s)
    return sigma * (zx**2 + zv**2) - measurement_error(s)


class BaselineControlled(Mechanism):
    """A rule with the baseline controller (no `kind`: not a rule by itself).

    A subclass inherits the fields `gain` and `margin` and implements
    `trigger_function` (and may add fields of its own).
    """

    gain: Any = None  # None: margin * 2 rho_f / lambda_min(H + H^T)
    margin: Any = GAIN_MARGIN

    def check(self):
        super().check()
        self._require("margin", lambda m: m > 0, "positive")
        if self.gain is not None:
            self._require("gain", lambda a: a > 0, "positive")

    def broadcast(self, x, v):
        return PositionVelocity(x, v)

    def check_scenario(self, sc):
        """A ValueError asking for `gain` where `gain=None` and the spectral default is
        not defined for `sc` (`gain_problem`)."""
        if self.gain is None:
            # A host check: evaluated now even where `simulate` is traced (under
            # `jax.eval_shape`, or inside a tuner's loss) with a concrete scenario.
            # A scenario that is itself traced cannot be checked here.
            try:
                with jax.ensure_compile_time_eval():
                    problem = gain_problem(sc)
            except (jax.errors.TracerArrayConversionError, jax.errors.ConcretizationTypeError):
                return
            if problem:
                raise ValueError(f"{type(self).__name__}(gain=None): {problem}; pass an explicit positive gain=")

    @staticmethod
    def default_gain_problem(dynamics=None, *, directed_switching=False) -> str:
        """Why a rule with this controller and no `gain` has no spectral default for one
        `dynamics` model, or for switching digraphs; "" when it may have one (the graphs
        decide the rest, `check_scenario`). For checks that have no scenario yet (a
        sweep config)."""
        problem = "" if dynamics is None else dynamics_gain_problem(dynamics)
        return problem or (DIRECTED_SWITCHING_GAIN_PROBLEM if directed_switching else "")

    def bind(self, sc):
        return bind_gain(self, sc)

    def derivatives(self, sc, s):
        return control(sc, s, self.gain), ()

    def coupling_gain(self, sc):
        return self.gain
