"""Located events in numba: the continuous-time rules as a user would write them.

An optional extra of the benchmark (`pip install -e '.[bench]'`), the located
peer of `benchmarks/numba_sim.py`: scalar code per scenario, `numba.prange` over
scenarios, straight loops, no JAX, nothing imported from etc_jax. It is written
from the semantics of located events (docs/performance-located.md, the README's
"Located events"), for three rules on the paper's pendulum agents with one dense
Laplacian per scenario (shape (B, N, N)):

- "adaptive": the paper's adaptive ETM, (xhat_i - x_i)^2 >= |d_i| q_i^2;
- "exponential": (xhat_i - x_i)^2 + (vhat_i - v_i)^2 >= (c0 + c1 exp(-rate t))^2
  with the baseline controller;
- "constant_threshold": the relative rule (xhat_i - x_i)^2 + (vhat_i - v_i)^2 >=
  rho (0.12 zx_i^2 + 0.18 zv_i^2), the baseline controller.

Per scenario and grid step t_k -> t_{k+1}, from the current instant tau (t_k at
first):

1. the cascade: every agent with E_i >= 0 fires (all at k = 0), E is evaluated
   again at tau with the new held values, until nobody new fires (an agent fires
   at most once per instant, at most N + 1 rounds);
2. one RK4 step from tau to t_{k+1} with the held values constant; E along its
   continuous extension (RK4's cubic dense output from the same four stages) at
   3 samples inside the remaining step and from the end state at t_{k+1}; the
   first sample with some E_i >= 0 closes the bracket, the sample before it opens
   it. None: the step ends at t_{k+1} (E there is the next step's E at t_k);
3. Illinois on max_i E_i along the extension to a bracket width of 1e-10 dt
   (float64; 4 epsilons of dt in float32), at most 64 iterations; the root is the
   bracket's upper end;
4. the state there by one RK4 step of that length from tau, the root moved by
   one Newton step of the crossing agents' triggers along the flow (the slope
   written out per rule) when that step is at most 1e-3 of the remaining step,
   the state moved along the flow by the same step; the crossing agents' E is at
   least 0 there, so they fire in the cascade of 1, from which the search goes on;
5. at most `max_events_per_step` located instants per step: one more root and
   the rest of the step is the grid's (the search's RK4 step to t_{k+1}), the
   step counted in `event_overflow`;
6. at t_{k+1} a non-finite state or a tracking error above the bound freezes
   the scenario at its state at t_k for the rest of the run (`diverged`).

    from benchmarks import numba_located
    out = numba_located.simulate(L, k, x, v, x0, v0, "exponential", T=1.0, dt=1e-3,
                                 params=dict(c0=0.01, c1=0.1, rate=0.5))
    out["triggers"]           # (B, N) broadcasts per agent, the t = 0 one included

Constants are passed in an array of the state's dtype, so that float32 runs do
their arithmetic in float32 (a Python float literal would promote it to float64).
Times t_k = k dt are computed once, in the state's dtype.
"""

from __future__ import annotations

import numpy as np

try:
    import numba
except ImportError:  # pragma: no cover - optional
    numba = None

__all__ = ["available", "simulate", "RULES", "ADAPTIVE", "EXPONENTIAL", "CONSTANT_THRESHOLD"]

RULES = ("adaptive", "exponential", "constant_threshold")
G, LENGTH, DAMPING, MASS = 9.8, 4.0, 0.1, 1.0
ADAPTIVE = dict(alpha=1.0, beta=30.0, gamma=35.0, delta=13.67, c0=1.0, d0=0.1, w0=0.0,
                xi=(0.5, 0.2, 0.4, 0.3, 0.5, 0.6), xi_default=0.4)
EXPONENTIAL = dict(c0=3e-3, c1=0.1, rate=0.5, margin=1.5)
CONSTANT_THRESHOLD = dict(rho=0.5, position_weight=0.12, velocity_weight=0.18, margin=1.5)
MAX_EVENTS_PER_STEP = 32
LOCATE_SAMPLES = 4
MAX_ROOT_ITERATIONS = 64
TIME_TOLERANCE = 1e-10
POLISH_LIMIT = 1e-3
BOUND = 1e6

# Slots of the constants array `c` (the state's dtype).
_GL, _KM, _HALF, _TWO, _SIX, _B1, _B3, _TOL, _POLISH, _BOUND, _ZERO, _ONE, _INF = range(13)
_P = 13  # the rule's parameters (at most _N_PARAMS) start here
_N_PARAMS = 8
_SAMPLE = _P + _N_PARAMS  # j / LOCATE_SAMPLES, j = 1..LOCATE_SAMPLES - 1


def available() -> bool:
    return numba is not None


def time_tolerance(dtype) -> float:
    """The root finder's bracket width relative to dt: 1e-10 in float64, 4
    machine epsilons (the resolution of an offset into a step) in float32."""
    return max(TIME_TOLERANCE, 4 * float(np.finfo(dtype).eps))


def simulate(laplacian, pinning, x, v, leader_x, leader_v, rule, *, T, dt=1e-3, params=None,
             dtype=np.float64, max_events_per_step=MAX_EVENTS_PER_STEP, bound=BOUND, parallel=True):
    """Simulate a batch with located events; returns a dict of numpy arrays:
    triggers (B, N), event_overflow (B,) steps at the cap, zeno_suspected (B,),
    diverged (B,), x, v (B, N), leader_x, leader_v (B,), mechanism_state (w, c, d)
    of the adaptive ETM (else ()), control_energy, final_error (B,), and what
    the work was per scenario: instants (located instants), searches (RK4 steps
    searched), root_iterations, cascade_rounds.

    `rule` is one of RULES; `params` overrides entries of ADAPTIVE, EXPONENTIAL or
    CONSTANT_THRESHOLD. The baseline controller's gain is margin * 2 (g / l) /
    lambda_min(H + H^T), H = L + diag(k), per scenario. `parallel=False` runs the
    scenarios one after the other in one thread (the same numbers, bit for bit;
    it compiles in about a third of the time of the parallel kernel)."""
    if numba is None:
        raise ImportError("numba is not installed (pip install numba, or the bench extra)")
    if rule not in RULES:
        raise ValueError(f"unknown rule {rule!r}; choose one of {RULES}")
    if not (np.isfinite(T) and T > 0 and np.isfinite(dt) and dt > 0):
        raise ValueError(f"T and dt must be positive and finite, got T={T!r}, dt={dt!r}")
    if int(max_events_per_step) != max_events_per_step or max_events_per_step < 1:
        raise ValueError(f"max_events_per_step must be a positive integer, got {max_events_per_step!r}")
    defaults = dict(adaptive=ADAPTIVE, exponential=EXPONENTIAL, constant_threshold=CONSTANT_THRESHOLD)[rule]
    unknown = sorted(set(params or {}) - set(defaults))
    if unknown:
        raise ValueError(f"unknown parameter {unknown[0]!r} of rule {rule!r}; its parameters are {sorted(defaults)}")
    dtype = np.dtype(dtype)
    x = np.ascontiguousarray(np.array(x, dtype, ndmin=2))
    batch, n = x.shape
    for name, a, shape in (("laplacian", laplacian, (n, n)), ("pinning", pinning, (n,))):
        got = np.shape(a)
        if got not in (shape, (batch,) + shape):
            raise ValueError(f"{name} must have shape {shape} or {(batch,) + shape} for x of shape {x.shape}, "
                             f"got {got}")
    v = np.ascontiguousarray(np.broadcast_to(np.asarray(v, dtype), (batch, n)))
    lap = np.ascontiguousarray(np.broadcast_to(np.asarray(laplacian, dtype), (batch, n, n)))
    pin = np.ascontiguousarray(np.broadcast_to(np.asarray(pinning, dtype), (batch, n)))
    x0 = np.ascontiguousarray(np.broadcast_to(np.asarray(leader_x, dtype), (batch,)))
    v0 = np.ascontiguousarray(np.broadcast_to(np.asarray(leader_v, dtype), (batch,)))
    n_steps = max(1, int(round(T / dt)))
    dt_ = dtype.type(dt)
    grid_t = np.arange(n_steps + 1).astype(dtype) * dt_  # t_k = k dt in the state's dtype

    c = np.zeros(_SAMPLE + LOCATE_SAMPLES, np.float64)
    c[:_P] = (G / LENGTH, DAMPING / MASS, 0.5, 2.0, 6.0, 1.5, 2.0 / 3.0, 0.0, POLISH_LIMIT, bound, 0.0, 1.0,
              np.inf)
    c[_SAMPLE:_SAMPLE + LOCATE_SAMPLES - 1] = [j / LOCATE_SAMPLES for j in range(1, LOCATE_SAMPLES)]
    c = c.astype(dtype)
    c[_TOL] = dtype.type(time_tolerance(dtype)) * dt_
    xi = np.zeros(n, dtype)
    gain = np.zeros(batch, dtype)
    p = {**defaults, **(params or {})}
    if rule == "adaptive":
        xi = np.asarray(p["xi"] if n == len(p["xi"]) else (p["xi_default"],) * n, dtype)
        a, b, g, dl = (p[name] for name in ("alpha", "beta", "gamma", "delta"))
        c[_P:_P + 8] = (a, b, g, dl * (b * b - a * a) / b, b - a, p["c0"], p["d0"], p["w0"])
        m = 3
    else:
        h = lap.astype(np.float64) + pin.astype(np.float64)[:, :, None] * np.eye(n)
        lam = np.linalg.eigvalsh(h + np.swapaxes(h, 1, 2))[:, 0]
        gain = np.asarray(p["margin"] * 2 * (G / LENGTH) / lam, dtype)
        if rule == "exponential":
            c[_P:_P + 3] = (p["c0"], p["c1"], p["rate"])
        else:
            c[_P:_P + 3] = (p["rho"], p["position_weight"], p["velocity_weight"])
        m = 0
    size = (2 + m) * n + 3
    y = np.zeros((batch, size), dtype)
    y[:, :n], y[:, n:2 * n] = x, v
    if m:
        y[:, 2 * n:3 * n], y[:, 3 * n:4 * n], y[:, 4 * n:5 * n] = c[_P + 7], c[_P + 5], c[_P + 6]
    y[:, size - 3], y[:, size - 2] = x0, v0
    triggers = np.zeros((batch, n), np.int64)
    work = np.zeros((batch, 5), np.int64)  # overflow steps, instants, searches, root iterations, cascade rounds
    diverged = np.zeros(batch, np.bool_)
    kernel = _kernel(rule, parallel)
    kernel(lap, pin, xi, gain, c, grid_t, n_steps, int(max_events_per_step), y, triggers, work, diverged)
    lx, lv = y[:, size - 3], y[:, size - 2]
    err = np.sqrt(np.sum((y[:, :n] - lx[:, None]) ** 2 + (y[:, n:2 * n] - lv[:, None]) ** 2, axis=1))
    return dict(triggers=triggers, event_overflow=work[:, 0], zeno_suspected=work[:, 0] > 0, diverged=diverged,
                x=y[:, :n], v=y[:, n:2 * n], leader_x=lx, leader_v=lv,
                mechanism_state=tuple(y[:, (2 + j) * n:(3 + j) * n] for j in range(m)),
                control_energy=y[:, size - 1], final_error=np.where(diverged, np.inf, err),
                instants=work[:, 1], searches=work[:, 2], root_iterations=work[:, 3], cascade_rounds=work[:, 4])


_CACHE = {}


def _kernel(rule, parallel=True):
    """The kernel of `rule` over scenarios, in parallel (`numba.prange`) or one
    after the other; numba compiles each at its first call, per dtype."""
    if rule not in _CACHE:
        _CACHE[rule] = _make_kernel(RULES.index(rule))
    return _CACHE[rule][0 if parallel else 1]


def _make_kernel(kind):
    # error_model="numpy": a division by zero gives inf or NaN, as in the
    # formulas' floating point, not Python's ZeroDivisionError.
    inner = numba.njit(fastmath=False, error_model="numpy")
    adaptive, exponential = kind == 0, kind == 1
    m = 3 if adaptive else 0

    @inner
    def larger(top, a):  # max(top, a) where a NaN wins and stays
        return a if (a > top or a != a) else top

    @inner
    def smaller(low, a):  # min(low, a) where a NaN wins and stays
        return a if (a < low or a != a) else low

    @inner
    def f(c, x, v):  # the pendulum: -(g/l) sin x - (k/m) v
        return -c[_GL] * np.sin(x) - c[_KM] * v

    @inner
    def product(L, h, i):  # sum_j L_ij h_j, in index order
        s = L[i, 0] * h[0]
        for j in range(1, h.shape[0]):
            s += L[i, j] * h[j]
        return s

    @inner
    def rhs(L, kp, c, xi, gain, y, hx, hv, hs, dy):
        """dy = the time derivative of y (x, v, [w, c, d], x0, v0, energy); hs = hx + hv."""
        n = kp.shape[0]
        lx = y[(2 + m) * n]
        lv = y[(2 + m) * n + 1]
        energy = c[_ZERO]
        for i in range(n):
            if adaptive:
                q = product(L, hx, i) + kp[i] * (hx[i] - lx)
                w = y[2 * n + i]
                cc = y[3 * n + i]
                a = c[_P]
                u = -a * cc * q - a * w
                dy[2 * n + i] = -c[_P + 2] * w - c[_P + 1] * cc * q
                dy[3 * n + i] = c[_P + 4] * (hx[i] - lx) * q + c[_P + 3] * w * q
                dy[4 * n + i] = -xi[i] * (q * q)
            else:
                u = -gain * (product(L, hs, i) + kp[i] * ((y[i] - lx) + (y[n + i] - lv)))
            dy[i] = y[n + i]
            dy[n + i] = f(c, y[i], y[n + i]) + u
            energy += u * u
        dy[(2 + m) * n] = lv
        dy[(2 + m) * n + 1] = f(c, lx, lv)
        dy[(2 + m) * n + 2] = energy

    @inner
    def trigger(L, kp, c, xi, t, y, hx, hv, e):
        """e = E_i at time t from y; returns max_i E_i (NaN if any is NaN)."""
        n = kp.shape[0]
        lx = y[(2 + m) * n]
        lv = y[(2 + m) * n + 1]
        if exponential:
            thr = c[_P] + c[_P + 1] * np.exp(-c[_P + 2] * t)
            thr2 = thr * thr
        top = -c[_INF]
        for i in range(n):
            ex = hx[i] - y[i]
            if adaptive:
                q = product(L, hx, i) + kp[i] * (hx[i] - lx)
                e[i] = ex * ex - abs(y[4 * n + i]) * (q * q)
            else:
                ev = hv[i] - y[n + i]
                if exponential:
                    e[i] = ex * ex + ev * ev - thr2
                else:
                    zx = product(L, hx, i) + kp[i] * (hx[i] - lx)
                    zv = product(L, hv, i) + kp[i] * (hv[i] - lv)
                    e[i] = ex * ex + ev * ev - c[_P] * (c[_P + 1] * (zx * zx) + c[_P + 2] * (zv * zv))
            top = larger(top, e[i])
        return top

    @inner
    def slope(L, kp, c, t, y, fy, hx, hv, s):
        """s = d E_i / d delta of E_i(t + delta, y + delta fy) at delta = 0."""
        n = kp.shape[0]
        lx = y[(2 + m) * n]
        lv = y[(2 + m) * n + 1]
        dlx = fy[(2 + m) * n]
        dlv = fy[(2 + m) * n + 1]
        if exponential:
            decay = c[_P + 1] * np.exp(-c[_P + 2] * t)
            thr = c[_P] + decay
            dthr2 = c[_TWO] * thr * (-c[_P + 2] * decay)
        for i in range(n):
            ex = hx[i] - y[i]
            if adaptive:
                q = product(L, hx, i) + kp[i] * (hx[i] - lx)
                d = y[4 * n + i]
                sign = c[_ONE] if d > 0 else (-c[_ONE] if d < 0 else c[_ZERO])
                s[i] = -c[_TWO] * ex * fy[i] - (sign * fy[4 * n + i] * (q * q)
                                                + abs(d) * c[_TWO] * q * (-kp[i] * dlx))
            else:
                ev = hv[i] - y[n + i]
                s[i] = -c[_TWO] * (ex * fy[i] + ev * fy[n + i])
                if exponential:
                    s[i] -= dthr2
                else:
                    zx = product(L, hx, i) + kp[i] * (hx[i] - lx)
                    zv = product(L, hv, i) + kp[i] * (hv[i] - lv)
                    s[i] -= c[_P] * c[_TWO] * (c[_P + 1] * zx * (-kp[i] * dlx) + c[_P + 2] * zv * (-kp[i] * dlv))

    @inner
    def rk4(L, kp, c, xi, gain, y, h, hx, hv, hs, k1, k2, k3, k4, tmp, out):
        """out = y at +h by classic RK4 (held values constant); the stages in k1..k4."""
        size = y.shape[0]
        half = c[_HALF] * h
        rhs(L, kp, c, xi, gain, y, hx, hv, hs, k1)
        for j in range(size):
            tmp[j] = y[j] + half * k1[j]
        rhs(L, kp, c, xi, gain, tmp, hx, hv, hs, k2)
        for j in range(size):
            tmp[j] = y[j] + half * k2[j]
        rhs(L, kp, c, xi, gain, tmp, hx, hv, hs, k3)
        for j in range(size):
            tmp[j] = y[j] + h * k3[j]
        rhs(L, kp, c, xi, gain, tmp, hx, hv, hs, k4)
        w = h / c[_SIX]
        for j in range(size):
            out[j] = y[j] + w * (((k1[j] + c[_TWO] * k2[j]) + c[_TWO] * k3[j]) + k4[j])

    @inner
    def dense(c, y, h, k1, k2, k3, k4, theta, out):
        """out = RK4's continuous extension at y + theta h (order 3, no evaluation of f)."""
        t2 = theta * theta
        t3 = t2 * theta
        b1 = theta - c[_B1] * t2 + c[_B3] * t3
        b2 = t2 - c[_B3] * t3
        b4 = -c[_HALF] * t2 + c[_B3] * t3
        for j in range(y.shape[0]):
            out[j] = y[j] + h * (((b1 * k1[j] + b2 * k2[j]) + b2 * k3[j]) + b4 * k4[j])

    @numba.njit(fastmath=False, error_model="numpy")
    def scenario(lap, pin, xi, gain_all, c, grid_t, n_steps, cap, y_all, triggers, work, diverged, b):
        """Scenario b's whole run (its rows of y_all, triggers, work, diverged)."""
        size = y_all.shape[1]
        n = pin.shape[1]
        dt = grid_t[1] - grid_t[0]
        L = lap[b]
        kp = pin[b]
        gain = gain_all[b]
        y = y_all[b].copy()
        y_step = np.empty(size, y.dtype)  # y at t_k, kept for the divergence freeze
        y_end = np.empty(size, y.dtype)
        y_at = np.empty(size, y.dtype)
        f_root = np.empty(size, y.dtype)
        tmp = np.empty(size, y.dtype)
        k1 = np.empty(size, y.dtype)
        k2 = np.empty(size, y.dtype)
        k3 = np.empty(size, y.dtype)
        k4 = np.empty(size, y.dtype)
        hx = y[:n].copy()
        hv = y[n:2 * n].copy()
        hs = hx + hv
        values = np.empty(n, y.dtype)
        e = np.empty(n, y.dtype)
        e_hi = np.empty(n, y.dtype)
        s = np.empty(n, y.dtype)
        fired = np.zeros(n, np.bool_)
        counts = np.zeros(n, np.int64)
        overflow_steps = 0
        instants = 0
        searches = 0
        iterations = 0
        rounds = 0
        div = False
        trigger(L, kp, c, xi, grid_t[0], y, hx, hv, values)  # E at t_0, held = the initial state
        for k in range(n_steps):
            if div:
                break
            tk = grid_t[k]
            for j in range(size):
                y_step[j] = y[j]
            h = c[_ZERO]
            force = k == 0
            located = 0
            while True:
                # 1. the cascade at t_k + h
                for i in range(n):
                    fired[i] = False
                for _ in range(n + 1):
                    new = False
                    for i in range(n):
                        if (values[i] >= 0 or force) and not fired[i]:
                            fired[i] = True
                            new = True
                            counts[i] += 1
                            hx[i] = y[i]
                            hv[i] = y[n + i]
                            hs[i] = hx[i] + hv[i]
                    if not new:
                        break
                    force = False
                    rounds += 1
                    trigger(L, kp, c, xi, tk + h, y, hx, hv, values)
                # 2. the search of the rest of the step
                searches += 1
                h_rem = dt - h
                t0 = tk + h
                rk4(L, kp, c, xi, gain, y, h_rem, hx, hv, hs, k1, k2, k3, k4, tmp, y_end)
                g_prev = values[0]
                for i in range(1, n):
                    g_prev = larger(g_prev, values[i])
                lo = hi = ghi = glo = gj = c[_ZERO]
                found = False
                for j in range(1, LOCATE_SAMPLES + 1):
                    if j < LOCATE_SAMPLES:
                        hj = h_rem * c[_SAMPLE + j - 1]
                        dense(c, y, h_rem, k1, k2, k3, k4, hj / h_rem, tmp)
                        gj = trigger(L, kp, c, xi, t0 + hj, tmp, hx, hv, e)
                    else:
                        hj = h_rem
                        gj = trigger(L, kp, c, xi, grid_t[k + 1], y_end, hx, hv, e)
                    if gj >= 0:
                        found = h_rem > 0
                        hi, ghi, glo = hj, gj, g_prev
                        for i in range(n):
                            e_hi[i] = e[i]
                        break
                    lo, g_prev = hj, gj
                if not found:  # no crossing: the step ends at t_{k+1}; e is E there
                    for i in range(n):
                        values[i] = e[i]
                    for j in range(size):
                        y[j] = y_end[j]
                    break
                if located >= cap:  # 5. the cap: the rest of the step on the grid
                    overflow_steps += 1
                    trigger(L, kp, c, xi, grid_t[k + 1], y_end, hx, hv, values)
                    for j in range(size):
                        y[j] = y_end[j]
                    break
                # 3. Illinois along the extension
                side = 0
                for _ in range(MAX_ROOT_ITERATIONS):
                    if not (hi - lo > c[_TOL] and ghi != 0):
                        break
                    iterations += 1
                    width = hi - lo
                    secant = hi - ghi * width / (ghi - glo)
                    if glo < 0 and np.isfinite(secant) and secant > lo and secant < hi:
                        xm = secant
                    else:
                        xm = lo + width / c[_TWO]
                    dense(c, y, h_rem, k1, k2, k3, k4, xm / h_rem, tmp)
                    gx = trigger(L, kp, c, xi, t0 + xm, tmp, hx, hv, e)
                    if gx >= 0:
                        if side == 1:
                            glo = glo / c[_TWO]
                        hi, ghi = xm, gx
                        for i in range(n):
                            e_hi[i] = e[i]
                        side = 1
                    else:
                        if side == -1:
                            ghi = ghi / c[_TWO]
                        lo, glo = xm, gx
                        side = -1
                # 4. the state at the root by RK4 from tau, and the polish
                # (the search's stages are not needed any more)
                rk4(L, kp, c, xi, gain, y, hi, hx, hv, hs, k1, k2, k3, k4, tmp, y_at)
                rhs(L, kp, c, xi, gain, y_at, hx, hv, hs, f_root)
                t_root = tk + (h + hi)
                trigger(L, kp, c, xi, t_root, y_at, hx, hv, values)
                slope(L, kp, c, t_root, y_at, f_root, hx, hv, s)
                delta = c[_INF]
                for i in range(n):
                    if e_hi[i] >= 0 and s[i] > 0:
                        delta = smaller(delta, -values[i] / s[i])
                if not (np.isfinite(delta) and abs(delta) <= c[_POLISH] * h_rem and hi + delta > 0
                        and hi + delta <= h_rem):
                    delta = c[_ZERO]
                for j in range(size):
                    y[j] = y_at[j] + delta * f_root[j]
                for i in range(n):
                    values[i] = values[i] + delta * s[i]
                    if e_hi[i] >= 0 and values[i] < 0:
                        values[i] = c[_ZERO]
                h = h + (hi + delta)
                located += 1
                instants += 1
            # 6. the divergence freeze at t_{k+1}
            finite = True
            err = c[_ZERO]
            lx = y[(2 + m) * n]
            lv = y[(2 + m) * n + 1]
            for j in range(size):
                finite = finite and np.isfinite(y[j])
            for i in range(n):
                dx = y[i] - lx
                dv = y[n + i] - lv
                err += dx * dx + dv * dv
            if not finite or not np.sqrt(err) <= c[_BOUND]:
                div = True
                for j in range(size):
                    y[j] = y_step[j]
        for j in range(size):
            y_all[b, j] = y[j]
        for i in range(n):
            triggers[b, i] = counts[i]
        work[b, 0] = overflow_steps
        work[b, 1] = instants
        work[b, 2] = searches
        work[b, 3] = iterations
        work[b, 4] = rounds
        diverged[b] = div

    # The scenario is a function of its own, not the body of the parallel loop, so
    # that a serial loop over scenarios can share it (`parallel=False`: numba
    # compiles a function called in a `prange` loop again for that loop).
    @numba.njit(parallel=True, fastmath=False, error_model="numpy")
    def parallel(lap, pin, xi, gain, c, grid_t, n_steps, cap, y_all, triggers, work, diverged):
        for b in numba.prange(y_all.shape[0]):
            scenario(lap, pin, xi, gain, c, grid_t, n_steps, cap, y_all, triggers, work, diverged, b)

    @numba.njit(fastmath=False, error_model="numpy")
    def serial(lap, pin, xi, gain, c, grid_t, n_steps, cap, y_all, triggers, work, diverged):
        for b in range(y_all.shape[0]):
            scenario(lap, pin, xi, gain, c, grid_t, n_steps, cap, y_all, triggers, work, diverged, b)

    return parallel, serial
