"""Integration methods: one step, its error estimate, its dense output; the step-size controller.

Three small pieces, each testable alone (docs/integration.md):

- A *method* (`RK4`, `Euler`, `Dopri5`) takes one step of an ODE y' = f(t, y)
  whose state y is any pytree of arrays: `step(f, t, y, h)` returns (y at t + h,
  an error estimate or None, the step's dense data), and `dense(y0, h, data,
  theta)` the state at t + theta h inside that step. `order` is the order of the
  solution the step returns; `adaptive` says whether it has an error estimate
  (and is then integrated in sub-steps under a controller).
- A `Controller` turns an error estimate into a decision: the RMS norm of
  err / (atol + rtol max(|y0|, |y1|)) over every component of the state, accept
  where it is <= 1, and the next step h (safety * norm^(-1/(q+1)), clipped).
- `solve` integrates over a span in sub-steps under the controller, at most a
  given number of attempts, the last of them forced to the span's end without
  error control (counted as unresolved).

Every method is a frozen dataclass: hashable, so that it can be a static
argument of a compiled program (two equal methods share one program). The
simulator passes the held values of a mechanism inside `f`: none of this knows
of agents, triggers or grids.

RK4's arithmetic here is the simulator's from before these classes (the
straight-line stages and `rk4_loop`, moved unchanged from `etc_jax.simulation.step`), so
method="rk4" results did not move by a bit.
"""

from __future__ import annotations

import dataclasses
import math
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
from jax import lax

__all__ = ["RK4", "Euler", "Dopri5", "DopriDense", "Controller", "Solve", "solve", "attempt", "get", "NAMES",
           "DEFAULT_RTOL", "DEFAULT_ATOL", "DEFAULT_MAX_SUBSTEPS", "rk4_loop", "rms_norm"]

NAMES = ("rk4", "euler", "dopri5")
# Defaults of the error-controlled method (docs/integration.md, "Choosing a method").
DEFAULT_RTOL = 1e-6
DEFAULT_ATOL = 1e-8
# Sub-step attempts (accepted and rejected) per grid step: the stiff adaptive ETM
# case of docs/integration.md takes 16 on average and 30 at most at the default
# tolerances and dt = 1e-3, the paper's G1 1.3 and 5.
DEFAULT_MAX_SUBSTEPS = 256


def _axpy(y, a, k):
    return jax.tree_util.tree_map(lambda yi, ki: yi + a * ki, y, k)


def _combine(y, h, coefficients, ks):
    """y + h sum_j a_j k_j over the nonzero a_j, summed left to right."""
    pairs = [(a, k) for a, k in zip(coefficients, ks) if a != 0]

    def one(yi, *kk):
        total = pairs[0][0] * kk[0]
        for (a, _), ki in zip(pairs[1:], kk[1:]):
            total = total + a * ki
        return yi + h * total

    return jax.tree_util.tree_map(one, y, *[k for _, k in pairs])


def _select(mask, new, old):
    return jax.tree_util.tree_map(lambda a, b: jnp.where(mask, a, b), new, old)


def rms_norm(err, y0, y1, rtol, atol):
    """sqrt(mean over every component of every leaf of (err / (atol + rtol max(|y0|, |y1|)))^2).

    The RMS norm of Hairer, Norsett and Wanner (Solving ODEs I, II.4) and of
    scipy's and diffrax's controllers. Every continuous state counts: the agents'
    positions and velocities, the leader's, the mechanism's own and the
    control-energy integral."""
    leaves = zip(jax.tree_util.tree_leaves(err), jax.tree_util.tree_leaves(y0), jax.tree_util.tree_leaves(y1))
    total, count = 0.0, 0
    for e, a, b in leaves:
        scale = atol + rtol * jnp.maximum(jnp.abs(a), jnp.abs(b))
        total = total + jnp.sum((e / scale) ** 2)
        count += math.prod(jnp.shape(e))
    return jnp.sqrt(total / count)


@dataclasses.dataclass(frozen=True)
class Controller:
    """The integral (I) step-size controller of an embedded pair.

    `norm(err, y0, y1)`: `rms_norm` with this controller's rtol and atol.
    `propose(norm, h, order)`: (accept, next h). A step is accepted where the norm
    is <= 1; the next h is h * safety * norm^(-1/order), `order` being the error
    estimate's order + 1, the factor clipped to [min_factor, max_factor]; a
    non-finite norm (an estimate that overflowed) is a rejection with the
    smallest factor. Defaults as Hairer's DOPRI5 code (safety 0.9, factors 0.2
    and 10); after a rejection the factor is at most 1 (no growth from a
    rejected step).
    """

    rtol: float = DEFAULT_RTOL
    atol: float = DEFAULT_ATOL
    safety: float = 0.9
    min_factor: float = 0.2
    max_factor: float = 10.0

    def norm(self, err, y0, y1):
        return rms_norm(err, y0, y1, self.rtol, self.atol)

    def propose(self, norm, h, order):
        accept = norm <= 1
        finite = jnp.isfinite(norm)
        safe = jnp.where(finite & (norm > 0), norm, 1.0)
        factor = self.safety * safe ** (-1.0 / order)
        factor = jnp.where(norm == 0, self.max_factor, factor)
        factor = jnp.clip(factor, self.min_factor, self.max_factor)
        factor = jnp.where(finite, factor, self.min_factor)
        factor = jnp.where(accept, factor, jnp.minimum(factor, 1.0))
        return accept, h * factor


@dataclasses.dataclass(frozen=True)
class RK4:
    """The classic fourth-order Runge-Kutta method, fixed step.

    `dense`: its continuous extension of order 3 (weights b_j(theta), the RK4
    weights at theta = 1; Hairer, Norsett, Wanner, Solving ODEs I, II.6), from the
    four stages alone."""

    name = "rk4"
    order = 4
    adaptive = False

    def step(self, f, t, y, h):
        """(y at t + h, None, the stages k1..k4): the straight-line form."""
        k1 = f(t, y)
        half = h / 2
        k2 = f(t + half, _axpy(y, half, k1))
        k3 = f(t + half, _axpy(y, half, k2))
        k4 = f(t + h, _axpy(y, h, k3))
        y1 = jax.tree_util.tree_map(lambda yi, a, b, c, d: yi + h / 6 * (a + 2 * b + 2 * c + d), y, k1, k2, k3, k4)
        return y1, None, (k1, k2, k3, k4)

    def dense(self, y0, h, ks, theta):
        t2 = theta * theta
        t3 = t2 * theta
        b1 = theta - 1.5 * t2 + (2.0 / 3.0) * t3
        b2 = t2 - (2.0 / 3.0) * t3
        b4 = -0.5 * t2 + (2.0 / 3.0) * t3
        weights = (b1, b2, b2, b4)
        return jax.tree_util.tree_map(lambda yi, *k: yi + h * sum(w * kj for w, kj in zip(weights, k)), y0, *ks)


@dataclasses.dataclass(frozen=True)
class Euler:
    """The explicit Euler method, fixed step; `dense`: the Euler step of length theta h."""

    name = "euler"
    order = 1
    adaptive = False

    def step(self, f, t, y, h):
        k1 = f(t, y)
        return _axpy(y, h, k1), None, (k1,)

    def dense(self, y0, h, ks, theta):
        return jax.tree_util.tree_map(lambda yi, k: yi + h * (theta * k), y0, ks[0])


# Dormand-Prince 5(4) (Dormand and Prince 1980; Hairer, Norsett, Wanner, Solving
# ODEs I, II.5, Table 5.2): nodes, the stage matrix (row i: stage i + 1), the
# fifth-order weights (the last row: first same as last) and b - b_hat, where
# b_hat are the embedded fourth-order weights.
_DP_C = (0.0, 1 / 5, 3 / 10, 4 / 5, 8 / 9, 1.0, 1.0)
_DP_A = (
    (),
    (1 / 5,),
    (3 / 40, 9 / 40),
    (44 / 45, -56 / 15, 32 / 9),
    (19372 / 6561, -25360 / 2187, 64448 / 6561, -212 / 729),
    (9017 / 3168, -355 / 33, 46732 / 5247, 49 / 176, -5103 / 18656),
    (35 / 384, 0.0, 500 / 1113, 125 / 192, -2187 / 6784, 11 / 84),
)
_DP_E = (71 / 57600, 0.0, -71 / 16695, 71 / 1920, -17253 / 339200, 22 / 525, -1 / 40)
# The dense output of order 4 (Hairer's DOPRI5 code, CONTD5; Shampine 1986):
# y(t0 + theta h) = y0 + theta (r1 + (1 - theta) (r2 + theta (r3 + (1 - theta) r4)))
# with r1 = y1 - y0, r2 = h k1 - r1, r3 = r1 - h k7 - r2, r4 = h sum_j d_j k_j.
_DP_D = (-12715105075 / 11282082432, 0.0, 87487479700 / 32700410799, -10690763975 / 1880347072,
         701980252875 / 199316789632, -1453857185 / 822651844, 69997945 / 29380423)


class DopriDense(NamedTuple):
    """What `Dopri5.dense` needs of a step besides its start: y at its end and the
    stages (k7 = f(t + h, y1), which is also the next step's k1)."""

    y1: Any
    ks: tuple  # k1..k7


@dataclasses.dataclass(frozen=True)
class Dopri5:
    """Dormand-Prince 5(4) with error control: the fifth-order solution (local
    extrapolation), the embedded fourth-order estimate, FSAL (the last stage is
    the next step's first), and a dense output of order 4.

    `controller`: rtol, atol and the step-size rule (`Controller`).
    `max_substeps`: sub-step attempts per grid step (accepted and rejected), the
    last forced to the end of the grid step without error control and counted as
    unresolved (docs/integration.md)."""

    controller: Controller = Controller()
    max_substeps: int = DEFAULT_MAX_SUBSTEPS

    name = "dopri5"
    order = 5
    adaptive = True
    error_order = 4

    def step(self, f, t, y, h, k1=None):
        """(y at t + h, the error estimate y5 - y4, `DopriDense`); `k1` = f(t, y) if known (FSAL)."""
        ks = [f(t, y) if k1 is None else k1]
        for i in range(1, 7):
            ks.append(f(t + _DP_C[i] * h, _combine(y, h, _DP_A[i], ks)))
        y1 = _combine(y, h, _DP_A[6], ks)
        err = jax.tree_util.tree_map(lambda *k: h * sum(e * kj for e, kj in zip(_DP_E, k) if e != 0), *ks)
        return y1, err, DopriDense(y1, tuple(ks))

    def dense(self, y0, h, data: DopriDense, theta):
        def one(a, b, *k):
            r1 = b - a
            r2 = h * k[0] - r1
            r3 = r1 - h * k[6] - r2
            r4 = h * sum(d * kj for d, kj in zip(_DP_D, k) if d != 0)
            return a + theta * (r1 + (1 - theta) * (r2 + theta * (r3 + (1 - theta) * r4)))

        return jax.tree_util.tree_map(one, y0, data.y1, *data.ks)

    def first_stage(self, data: DopriDense):
        """f at the step's end (k7), the first stage of a step from there (FSAL)."""
        return data.ks[6]


def get(method, rtol=None, atol=None, max_substeps=None):
    """A method object from its name ("rk4", "euler", "dopri5") or a method object
    (returned as given); rtol, atol, max_substeps for "dopri5" (defaults
    `DEFAULT_RTOL`, `DEFAULT_ATOL`, `DEFAULT_MAX_SUBSTEPS`). Checked by the caller
    (`simulate`); here only the names."""
    if isinstance(method, (RK4, Euler, Dopri5)):
        return method
    if method == "rk4":
        return RK4()
    if method == "euler":
        return Euler()
    if method == "dopri5":
        controller = Controller(rtol=DEFAULT_RTOL if rtol is None else float(rtol),
                                atol=DEFAULT_ATOL if atol is None else float(atol))
        return Dopri5(controller, DEFAULT_MAX_SUBSTEPS if max_substeps is None else int(max_substeps))
    raise ValueError(f"method={method!r} is not an option; choose one of {NAMES}")


def rk4_loop(rhs_, t, y, h, held, keep_stages=False):
    """Classic RK4 with its four stages as a loop of four iterations: y at t + h,
    or with `keep_stages` (the stages k_1..k_4, y at t + h) as `etc_jax.simulation.step.stages`
    returns.

    The same operations as the straight-line form: stage inputs y + (c h) k with
    c h in {h/2, h/2, h} exactly, and the weighted sum accumulated left to
    right, ((k1 + 2 k2) + 2 k3) + k4. XLA:CPU compiles the two forms differently
    and the last bits can differ (measured: the constant-threshold rule's located
    float32 states by up to 4.8e-7; the adaptive ETM's and the exponential rule's
    the same bit for bit). Why a loop: in straight-line code XLA:CPU fuses each
    consumer of a stage with the whole chain of stages before it and recomputes
    that chain in each (README, "What limits it"); the loop's boundary stores
    each stage once.
    """
    dtype = jnp.result_type(h)
    c = jnp.asarray([0.0, 0.5, 0.5, 1.0], dtype)
    w = jnp.asarray([1.0, 2.0, 2.0, 1.0], dtype)

    def stage(state, cw):
        k_prev, acc = state
        ci, wi = cw
        hi = ci * h
        # Stage 1: y + 0 * 0 = y and 0 + 1 * k1 = k1 exactly.
        k = rhs_(t + hi, _axpy(y, hi, k_prev), held)
        acc = jax.tree_util.tree_map(lambda s_, kk: s_ + wi * kk, acc, k)
        return (k, acc), (k if keep_stages else None)

    zeros = jax.tree_util.tree_map(jnp.zeros_like, y)
    (_, acc), ks = lax.scan(stage, (zeros, zeros), (c, w))
    y_next = jax.tree_util.tree_map(lambda yi, a: yi + h / 6 * a, y, acc)
    if keep_stages:
        return tuple(jax.tree_util.tree_map(lambda a, j=j: a[j], ks) for j in range(4)), y_next
    return y_next


class Solve(NamedTuple):
    """What `solve` returns."""

    y: Any  # the state at the span's end
    h_next: Any  # the controller's proposal for the next sub-step
    attempts: Any  # int32 sub-step attempts taken (accepted and rejected)
    unresolved: Any  # bool: the forced last attempt did not meet the tolerance


class _SolveState(NamedTuple):
    tau: Any
    y: Any
    k1: Any
    h: Any
    attempts: Any
    unresolved: Any


def attempt(method: Dopri5, f, t, y, k1, h, rest, forced):
    """One controlled sub-step of at most `rest` from (t, y) with proposal `h`:
    (length taken, whether it ends at `rest`, y1, accepted, next proposal,
    forced-and-unresolved, dense data). `forced`: take the whole `rest`, accept
    whatever the estimate says (flagged unresolved if it fails)."""
    last = forced | (h >= rest)
    length = jnp.where(last, rest, h)
    y1, err, data = method.step(f, t, y, length, k1)
    ok, h_new = method.controller.propose(method.controller.norm(err, y, y1), length, method.error_order + 1)
    accept = ok | forced
    # A step that the span's end cut short keeps the longer proposal it had.
    h_new = jnp.where(ok & last & ~forced, jnp.maximum(h_new, h), h_new)
    return length, last, y1, accept, h_new, forced & ~ok, data


def solve(method: Dopri5, f, t0, y0, span, h0, budget, active) -> Solve:
    """y at t0 + span from y0 at t0 in controlled sub-steps of `method`, the first
    of proposed length `h0` (the whole span where h0 is not a positive number), at
    most `budget` attempts (at least one): the last is forced to the span's end
    without error control (`Solve.unresolved` where it failed the tolerance).
    Where `active` is False (or span <= 0) nothing is integrated: (y0, h0, 0, False).
    A `lax.while_loop`: under a batch it runs while some scenario has work, the
    others masked."""
    dtype = jnp.result_type(span)
    h0 = jnp.where(jnp.isfinite(h0) & (h0 > 0), h0, span).astype(dtype)
    start = _SolveState(tau=jnp.where(active & (span > 0), jnp.zeros((), dtype), span), y=y0, k1=f(t0, y0),
                        h=h0, attempts=jnp.zeros((), jnp.int32), unresolved=jnp.zeros((), bool))

    def work(s):
        return s.tau < span

    def body(s):
        rest = span - s.tau
        forced = s.attempts >= budget - 1
        length, last, y1, accept, h_new, failed, data = attempt(method, f, t0 + s.tau, s.y, s.k1, s.h, rest, forced)
        tau = jnp.where(accept, jnp.where(last, span, s.tau + length), s.tau)
        return _SolveState(tau=tau, y=_select(accept, y1, s.y), k1=_select(accept, method.first_stage(data), s.k1),
                           h=h_new, attempts=s.attempts + 1, unresolved=s.unresolved | failed)

    end = lax.while_loop(work, body, start)
    return Solve(end.y, end.h, end.attempts, end.unresolved)
