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
    return Rule(("w", "c", "d"), lambda t, y, h: adaptive_rhs(L, k, p, y, h), trigger, ("x",), init)


@dataclass
class Run:
    counts: np.ndarray  # broadcasts per agent, including t = 0
    times: list  # per agent, its broadcast times
    y: dict  # state at T
    complete: bool  # False when `max_events` stopped it first


def simulate(rule: Rule, x, v, x0, v0, T, rtol=1e-12, atol=1e-12, max_events=100000) -> Run:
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

        sol = solve_ivp(f, (t, T), pack(y), method="DOP853", rtol=rtol, atol=atol,
                        events=[event(i) for i in range(n)])
        if sol.status != 1:
            y = unpack(sol.y[:, -1])
            break
        hits = [i for i in range(n) if len(sol.t_events[i])]
        t = min(sol.t_events[i][0] for i in hits)
        y = unpack(sol.y_events[hits[0]][0].copy())
        fired = np.zeros(n, bool)
        fired[[i for i in hits if sol.t_events[i][0] == t]] = True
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
            return Run(counts, times, y, False)
    return Run(counts, times, y, True)
