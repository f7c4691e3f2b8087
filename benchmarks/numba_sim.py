"""The fixed-step simulator in numba: scalar code per scenario, parallel over scenarios.

An optional extra of the benchmark (`pip install -e '.[bench]'`); nothing else
imports it. Same semantics and metrics as `benchmarks/numpy_sim.py` (docs/model.md,
"How a fixed step works"), for the paper's two mechanisms, RK4 only, one
Laplacian per scenario (shape (B, N, N)). `numba.prange` splits the scenarios over
the cores; each scenario's whole time loop runs in registers and L1.

Constants are passed in an array of the state's dtype, so that float32 runs do
their arithmetic in float32 (a Python float literal would promote it to float64).
"""

from __future__ import annotations

import numpy as np

try:
    import numba
except ImportError:  # pragma: no cover - optional
    numba = None

__all__ = ["available", "simulate"]

G, LENGTH, DAMPING, MASS = 9.8, 4.0, 0.1, 1.0
_XI = (0.5, 0.2, 0.4, 0.3, 0.5, 0.6)


def available() -> bool:
    return numba is not None


def simulate(laplacian, pinning, x, v, leader_x, leader_v, mechanism="adaptive", *, T=30.0, dt=1e-3,
             rho=0.1, dtype=np.float64):
    """Simulate a batch; returns dict(triggers, resolution_limited, final_error,
    control_energy, diverged, x, v) as numpy arrays."""
    if numba is None:
        raise ImportError("numba is not installed (pip install numba)")
    dtype = np.dtype(dtype)
    x = np.array(x, dtype, ndmin=2)
    batch, n = x.shape
    lap = np.ascontiguousarray(np.broadcast_to(np.asarray(laplacian, dtype), (batch, n, n)))
    pin = np.ascontiguousarray(np.broadcast_to(np.asarray(pinning, dtype), (batch, n)))
    v = np.array(v, dtype, ndmin=2)
    x0 = np.ascontiguousarray(np.broadcast_to(np.asarray(leader_x, dtype), (batch,)))
    v0 = np.ascontiguousarray(np.broadcast_to(np.asarray(leader_v, dtype), (batch,)))
    n_steps = max(1, int(round(T / dt)))
    triggers = np.zeros((batch, n), np.int64)
    resolution = np.zeros((batch, n), np.int64)
    out_x = np.empty((batch, n), dtype)
    out_v = np.empty((batch, n), dtype)
    energy = np.zeros(batch, dtype)
    error = np.zeros(batch, dtype)
    diverged = np.zeros(batch, np.bool_)
    if mechanism == "adaptive":
        xi = np.asarray(_XI if n == len(_XI) else (0.4,) * n, dtype)
        a, b, g, dl = 1.0, 30.0, 35.0, 13.67
        c = np.asarray([G / LENGTH, DAMPING / MASS, a, b, g, dl * (b * b - a * a) / b,
                        0.0, 0.1, 1.0, 0.5, 2.0, 6.0, 1e-2, 1e6], dtype)
        _kernels()[0](lap, pin, x, v, x0, v0, xi, c, dtype.type(dt), n_steps,
                      triggers, resolution, out_x, out_v, energy, error, diverged)
    elif mechanism == "constant_threshold":
        h = lap + pin[:, :, None] * np.eye(n, dtype=dtype)
        lam = np.linalg.eigvalsh((h + np.swapaxes(h, 1, 2)).astype(np.float64))[:, 0]
        gain = (1.5 * 2 * (G / LENGTH) / lam).astype(dtype)
        c = np.asarray([G / LENGTH, DAMPING / MASS, rho * 0.12, rho * 0.18,
                        0.0, 0.0, 0.0, 0.0, 1.0, 0.5, 2.0, 6.0, 1e-2, 1e6], dtype)
        _kernels()[1](lap, pin, x, v, x0, v0, gain, c, dtype.type(dt), n_steps,
                      triggers, resolution, out_x, out_v, energy, error, diverged)
    else:
        raise ValueError(f"unknown mechanism {mechanism!r}")
    return dict(triggers=triggers, resolution_limited=resolution, final_error=error,
                control_energy=energy, diverged=diverged, x=out_x, v=out_v)


_CACHE = []


def _kernels():
    """Compile (once) and return the two kernels; numba compiles them at first call."""
    if _CACHE:
        return _CACHE
    njit = numba.njit(parallel=True, cache=False, fastmath=False)
    inner = numba.njit(inline="always", fastmath=False)

    @inner
    def f(c, x, v):
        return -c[0] * np.sin(x) - c[1] * v

    @inner
    def adaptive_rhs(L, k, xi, c, xh, x0, y, dy):
        # y: [x(n), v(n), w(n), cc(n), d(n), x0, v0]; returns sum u^2
        n = k.shape[0]
        lx = y[5 * n]
        e = c[6]
        for i in range(n):
            q = c[6]
            for j in range(n):
                q += L[i, j] * xh[j]
            q += k[i] * (xh[i] - lx)
            w = y[2 * n + i]
            cc = y[3 * n + i]
            u = -c[2] * cc * q - c[2] * w
            dy[i] = y[n + i]
            dy[n + i] = f(c, y[i], y[n + i]) + u
            dy[2 * n + i] = -c[4] * w - c[3] * cc * q
            dy[3 * n + i] = (c[3] - c[2]) * (xh[i] - lx) * q + c[5] * w * q
            dy[4 * n + i] = -xi[i] * q * q
            e += u * u
        dy[5 * n] = y[5 * n + 1]
        dy[5 * n + 1] = f(c, y[5 * n], y[5 * n + 1])
        return e

    @inner
    def ct_rhs(L, k, gain, c, xh, vh, y, dy):
        # y: [x(n), v(n), x0, v0]
        n = k.shape[0]
        lx = y[2 * n]
        lv = y[2 * n + 1]
        e = c[4]
        for i in range(n):
            s = c[4]
            for j in range(n):
                s += L[i, j] * (xh[j] + vh[j])
            u = -gain * (s + k[i] * ((y[i] - lx) + (y[n + i] - lv)))
            dy[i] = y[n + i]
            dy[n + i] = f(c, y[i], y[n + i]) + u
            e += u * u
        dy[2 * n] = lv
        dy[2 * n + 1] = f(c, lx, lv)
        return e

    def make(kind):
        rhs = adaptive_rhs if kind == 0 else ct_rhs
        n_state = 5 if kind == 0 else 2

        @njit
        def kernel(lap, pin, x, v, x0, v0, par, c, dt, n_steps, triggers, resolution, out_x, out_v,
                   energy, error, diverged):
            batch, n = x.shape
            size = n_state * n + 2
            for b in numba.prange(batch):
                L = lap[b]
                k = pin[b]
                y = np.empty(size, x.dtype)
                ys = np.empty(size, x.dtype)
                k1 = np.empty(size, x.dtype)
                k2 = np.empty(size, x.dtype)
                k3 = np.empty(size, x.dtype)
                k4 = np.empty(size, x.dtype)
                xh = np.empty(n, x.dtype)
                vh = np.empty(n, x.dtype)
                last = np.full(n, -1, np.int64)
                for i in range(n):
                    y[i] = x[b, i]
                    y[n + i] = v[b, i]
                    if kind == 0:
                        y[2 * n + i] = c[6]   # w0
                        y[3 * n + i] = c[8]   # c0
                        y[4 * n + i] = c[7]   # d0
                y[n_state * n] = x0[b]
                y[n_state * n + 1] = v0[b]
                en = c[6]  # 0
                div = False
                for i in range(n):
                    xh[i] = y[i]
                    vh[i] = y[n + i]
                for step in range(n_steps):
                    lx = y[n_state * n]
                    lv = y[n_state * n + 1]
                    for i in range(n):
                        if kind == 0:
                            q = c[6]
                            for j in range(n):
                                q += L[i, j] * xh[j]
                            q += k[i] * (xh[i] - lx)
                            fire = (xh[i] - y[i]) ** 2 - abs(y[4 * n + i]) * q * q >= c[6]
                        else:
                            zx = c[4]
                            zv = c[4]
                            for j in range(n):
                                zx += L[i, j] * xh[j]
                                zv += L[i, j] * vh[j]
                            zx += k[i] * (xh[i] - lx)
                            zv += k[i] * (vh[i] - lv)
                            fire = ((xh[i] - y[i]) ** 2 + (vh[i] - y[n + i]) ** 2
                                    - (c[2] * zx * zx + c[3] * zv * zv)) >= c[4]
                        fire = (fire or step == 0) and not div
                        if fire:
                            if last[i] >= 0 and step - last[i] == 1:
                                resolution[b, i] += 1
                            triggers[b, i] += 1
                            last[i] = step
                    for i in range(n):
                        if last[i] == step:
                            xh[i] = y[i]
                            vh[i] = y[n + i]
                    half = dt * c[9]
                    if kind == 0:
                        e1 = rhs(L, k, par, c, xh, lx, y, k1)
                        for m in range(size):
                            ys[m] = y[m] + half * k1[m]
                        e2 = rhs(L, k, par, c, xh, ys[n_state * n], ys, k2)
                        for m in range(size):
                            ys[m] = y[m] + half * k2[m]
                        e3 = rhs(L, k, par, c, xh, ys[n_state * n], ys, k3)
                        for m in range(size):
                            ys[m] = y[m] + dt * k3[m]
                        e4 = rhs(L, k, par, c, xh, ys[n_state * n], ys, k4)
                    else:
                        e1 = rhs(L, k, par[b], c, xh, vh, y, k1)
                        for m in range(size):
                            ys[m] = y[m] + half * k1[m]
                        e2 = rhs(L, k, par[b], c, xh, vh, ys, k2)
                        for m in range(size):
                            ys[m] = y[m] + half * k2[m]
                        e3 = rhs(L, k, par[b], c, xh, vh, ys, k3)
                        for m in range(size):
                            ys[m] = y[m] + dt * k3[m]
                        e4 = rhs(L, k, par[b], c, xh, vh, ys, k4)
                    w6 = dt / c[11]
                    finite = True
                    for m in range(size):
                        ys[m] = y[m] + w6 * (k1[m] + c[10] * k2[m] + c[10] * k3[m] + k4[m])
                        finite = finite and np.isfinite(ys[m])
                    en_next = en + w6 * (e1 + c[10] * e2 + c[10] * e3 + e4)
                    finite = finite and np.isfinite(en_next)
                    err = c[4] if kind == 1 else c[6]
                    for i in range(n):
                        err += (ys[i] - ys[n_state * n]) ** 2 + (ys[n + i] - ys[n_state * n + 1]) ** 2
                    err = np.sqrt(err)
                    if not div and (not finite or not err <= c[13]):
                        div = True
                    if not div:
                        for m in range(size):
                            y[m] = ys[m]
                        en = en_next
                err = c[4] if kind == 1 else c[6]
                for i in range(n):
                    out_x[b, i] = y[i]
                    out_v[b, i] = y[n + i]
                    err += (y[i] - y[n_state * n]) ** 2 + (y[n + i] - y[n_state * n + 1]) ** 2
                error[b] = np.inf if div else np.sqrt(err)
                energy[b] = en
                diverged[b] = div

        return kernel

    _CACHE.extend([make(0), make(1)])
    return _CACHE
