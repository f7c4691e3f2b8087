"""A continuous-time reference for located events, independent of etc_jax.

scipy's `solve_ivp` (DOP853, tight tolerances) integrates the closed loop with the
held values constant; each agent's trigger function E_i is a terminal event
(upward crossing). At an event the crossing agent fires (held := current), and
then the cascade check: E is evaluated again for every agent at the same instant
with the new held values, and those at or above zero fire too, until none does
(an agent fires at most once per instant). Then the solve restarts from there.
A solver that only watched sign changes would miss the cascade, where E_j jumps
to >= 0 at the instant of someone else's broadcast.

The right-hand sides are `reference.py`'s (written from docs/model.md in numpy);
the trigger functions are written out again here from the same formulas. Nothing
here imports etc_jax.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from scipy.integrate import solve_ivp
from scipy.optimize import brentq

from reference import adaptive_rhs, baseline_rhs

PAPER_XI = np.array([0.5, 0.2, 0.4, 0.3, 0.5, 0.6])
ADAPTIVE = dict(alpha=1.0, beta=30.0, gamma=35.0, delta=13.67)


@dataclass
class Rule:
    """A rule: its state variables (besides x, v, x0, v0), right-hand side, trigger
    functions E(t, y, held) (agent i fires where E_i >= 0) and broadcast values."""

    names: tuple
    rhs: object  # (t, y, held) -> dict of rates
    trigger: object  # (t, y, held) -> (N,)
    sends: tuple  # held value names: ("x",) or ("x", "v")
    init: dict = field(default_factory=dict)
    # (t, y, held) -> (N,): where component i falls through zero, agent i's
    # threshold vanishes and E_i >= 0 there (see `simulate(vanishing=True)`); None: no such point.
    watch: object = None


def constant_threshold(L, k, a, rho):
    def trigger(t, y, held):
        zx = L @ held["x"] + k * (held["x"] - y["x0"])
        zv = L @ held["v"] + k * (held["v"] - y["v0"])
        return (held["x"] - y["x"]) ** 2 + (held["v"] - y["v"]) ** 2 - rho * (0.12 * zx**2 + 0.18 * zv**2)

    return Rule((), lambda t, y, h: baseline_rhs(L, k, a, y, h), trigger, ("x", "v"))


def exponential(L, k, a, c0, c1, rate):
    def trigger(t, y, held):
        return (held["x"] - y["x"]) ** 2 + (held["v"] - y["v"]) ** 2 - (c0 + c1 * np.exp(-rate * t)) ** 2

    return Rule((), lambda t, y, h: baseline_rhs(L, k, a, y, h), trigger, ("x", "v"))


def adaptive(L, k, xi=None, c0=1.0, d0=0.1):
    n = L.shape[0]
    xi = (PAPER_XI if n == 6 else np.full(n, 0.4)) if xi is None else np.asarray(xi)
    p = dict(ADAPTIVE, xi=xi)

    def trigger(t, y, held):
        q = L @ held["x"] + k * (held["x"] - y["x0"])
        return (held["x"] - y["x"]) ** 2 - np.abs(y["d"]) * q**2

    init = dict(w=np.zeros(n), c=np.full(n, c0), d=np.full(n, d0))
    # The threshold |d_i| q_i^2 vanishes where d_i (never increasing: d_i' = -xi_i q_i^2)
    # passes through zero, and E_i = (xhat_i - x_i)^2 >= 0 there.
    return Rule(("w", "c", "d"), lambda t, y, h: adaptive_rhs(L, k, p, y, h), trigger, ("x",), init,
                watch=lambda t, y, h: y["d"])


@dataclass
class Run:
    counts: np.ndarray  # broadcasts per agent, including t = 0
    times: list  # per agent, its broadcast times
    y: dict  # state at T
    complete: bool  # False when `max_events` stopped it first
    # simulate(vanishing=True): (agent, event time, time to the vanishing point) of
    # each event found at a vanishing threshold
    vanishing: list = field(default_factory=list)


# `simulate(vanishing=True)`: the upward crossing of E_i before a vanishing point is
# found on this many points of the solver's last step, then by brentq; a crossing
# closer than VANISHING_RESOLUTION (seconds) to the vanishing point is not resolved.
VANISHING_GRID = 4000
VANISHING_RESOLUTION = 1e-12


def simulate(rule: Rule, x, v, x0, v0, T, rtol=1e-12, atol=1e-12, max_events=100000, max_step=np.inf,
             vanishing=False) -> Run:
    """`max_step`: the solver's largest step. Events are found where E_i changes
    sign between two of the solver's steps, so an excursion of E_i above zero that
    starts and ends within one step is missed.

    `vanishing`: also watch the points where a threshold vanishes (`Rule.watch`
    falls through zero: the adaptive ETM's |d_i| q_i^2 as d_i passes zero). E_i
    >= 0 there, inside an excursion that can last microseconds or less, shorter
    than the solver's steps. At such a point the earliest upward crossing of E_i in
    the solver's last step is located on its dense output (VANISHING_GRID points,
    then brentq) and agent i fires there; the watch stays, so the next excursion
    toward the same point is found too, until one starts within
    VANISHING_RESOLUTION of it (events there accumulate: the gaps shrink about
    quadratically, and the rest are not resolved in float64)."""
    n = len(x)
    names = ("x", "v") + rule.names
    sizes = {"x": n, "v": n, "x0": 1, "v0": 1, **{m: n for m in rule.names}}
    order = ("x", "v", "x0", "v0") + rule.names

    def unpack(z):
        out, i = {}, 0
        for m in order:
            out[m] = z[i] if sizes[m] == 1 else z[i:i + sizes[m]]
            i += sizes[m]
        return out

    def pack(y):
        return np.concatenate([np.atleast_1d(np.asarray(y[m], float)) for m in order])

    y = dict(x=np.asarray(x, float), v=np.asarray(v, float), x0=float(x0), v0=float(v0),
             **{m: np.asarray(a, float).copy() for m, a in rule.init.items()})
    del names
    held = {m: y[m].copy() for m in rule.sends}
    counts = np.ones(n, int)
    times = [[0.0] for _ in range(n)]
    t = 0.0
    armed = np.full(n, vanishing and rule.watch is not None)
    found = []
    while t < T:
        def f(s, z):
            r = rule.rhs(s, unpack(z), held)
            return pack(r)

        def event(i):
            def e(s, z):
                return rule.trigger(s, unpack(z), held)[i]
            e.terminal = True
            e.direction = 1
            return e

        def watch(i):
            def e(s, z):
                return rule.watch(s, unpack(z), held)[i]
            e.terminal = True
            e.direction = -1
            return e

        watched = list(np.flatnonzero(armed))
        sol = solve_ivp(f, (t, T), pack(y), method="DOP853", rtol=rtol, atol=atol, max_step=max_step,
                        events=[event(i) for i in range(n)] + [watch(i) for i in watched],
                        dense_output=bool(watched))
        if sol.status != 1:
            y = unpack(sol.y[:, -1])
            break
        hits = [i for i in range(len(sol.t_events)) if len(sol.t_events[i])]
        t = min(sol.t_events[i][0] for i in hits)
        first = min(hits, key=lambda i: sol.t_events[i][0])
        fired = np.zeros(n, bool)
        if first >= n:  # a vanishing threshold
            agent = watched[first - n]
            y_w = unpack(sol.y_events[first][0].copy())

            def trigger_at(s):
                return rule.trigger(s, unpack(sol.sol(s)), held)[agent]

            grid = np.linspace(sol.t[-2], t, VANISHING_GRID)
            values = np.array([trigger_at(s) for s in grid[:-1]] + [rule.trigger(t, y_w, held)[agent]])
            up = np.flatnonzero((values[1:] >= 0) & (values[:-1] < 0))
            if not len(up):  # E_i < 0 at the vanishing point (x_i = xhat_i) or the excursion began before
                armed[agent] = False
                y = y_w
                continue
            j = up[0]
            crossing = brentq(trigger_at, grid[j], grid[j + 1], xtol=1e-16, rtol=4 * np.finfo(float).eps)
            if t - crossing < VANISHING_RESOLUTION:  # accumulating below the resolution
                armed[agent] = False
                y = y_w
                continue
            found.append((agent, crossing, t - crossing))
            t = crossing
            y = unpack(sol.sol(t).copy())
            # E_i >= 0 from here (the root as found, a crossing at zero, may come out just below).
            fired[agent] = True
        else:
            y = unpack(sol.y_events[first][0].copy())
            fired[[i for i in hits if i < n and sol.t_events[i][0] == t]] = True
        new = fired.copy()
        while new.any():  # the cascade at the same instant
            for m in rule.sends:
                held[m] = np.where(new, y[m], held[m])
            for i in np.flatnonzero(new):
                counts[i] += 1
                times[i].append(t)
            new = (rule.trigger(t, y, held) >= 0) & ~fired
            fired |= new
        if counts.sum() > max_events:
            return Run(counts, times, y, False, found)
    return Run(counts, times, y, True, found)
