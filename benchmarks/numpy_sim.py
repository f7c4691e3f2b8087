"""The fixed-step simulator written again in plain numpy, as a researcher would.

Vectorised over the batch (arrays of shape (B, N), agents last), a Python loop over
the steps. It implements the paper's two mechanisms exactly as docs/model.md
specifies them ("How a fixed step works", Metrics): the t = 0 broadcast, held
values constant over an RK4 (or Euler) step, divergence freezing, and the same
metrics as `etc_jax.simulate`. It imports nothing from etc_jax, so it is an
independent check as well as the numpy baseline of `benchmarks/perf.py`.

    from benchmarks import numpy_sim
    out = numpy_sim.simulate(L, k, x, v, x0, v0, "adaptive", T=1.0, dt=1e-3)
    out["triggers"]            # (B, N) broadcasts per agent, the t = 0 one included

A Laplacian of shape (N, N) is shared by the batch (one matrix product per
evaluation, `h @ L.T`); one of shape (B, N, N) gives one matrix per scenario
(`einsum("bij,bj->bi")`).
"""

from __future__ import annotations

import numpy as np

__all__ = ["simulate", "ADAPTIVE", "CONSTANT_THRESHOLD"]

# The paper's pendulum: f(x, v) = -(g/l) sin x - (k/m) v.
G, LENGTH, DAMPING, MASS = 9.8, 4.0, 0.1, 1.0
# The paper's adaptive ETM (xi for six agents; 0.4 each otherwise), c0, d0, w0.
ADAPTIVE = dict(alpha=1.0, beta=30.0, gamma=35.0, delta=13.67, c0=1.0, d0=0.1, w0=0.0,
                xi=(0.5, 0.2, 0.4, 0.3, 0.5, 0.6), xi_default=0.4)
# The reconstructed constant-threshold rule (form "relative"), spectral gain margin.
CONSTANT_THRESHOLD = dict(rho=0.1, position_weight=0.12, velocity_weight=0.18, margin=1.5)
TOL, BOUND = 1e-2, 1e6
_NO_GAP = np.iinfo(np.int32).max


def _f(x, v):
    return -(G / LENGTH) * np.sin(x) - (DAMPING / MASS) * v


class _Laplacian:
    """L @ h for a batch of held values h (B, N)."""

    def __init__(self, laplacian):
        self.L = laplacian
        self.shared = laplacian.ndim == 2
        self.LT = laplacian.T.copy() if self.shared else None

    def __call__(self, h):
        return h @ self.LT if self.shared else np.einsum("bij,bj->bi", self.L, h)


def _adaptive(lap, k, p, n, dtype):
    xi = np.asarray(p["xi"] if n == len(p["xi"]) else (p["xi_default"],) * n, dtype)
    a, b, g, dl = (dtype(p[name]) for name in ("alpha", "beta", "gamma", "delta"))
    gain_c = dl * (b * b - a * a) / b

    def rhs(y, held):
        x, v, x0, v0, (w, c, d) = y
        xh = held[0]
        q = lap(xh) + k * (xh - x0[:, None])
        u = -a * c * q - a * w
        rates = (-g * w - b * c * q, (b - a) * (xh - x0[:, None]) * q + gain_c * w * q, -xi * q * q)
        return (v, _f(x, v) + u, v0, _f(x0, v0), rates), np.sum(u * u, axis=1)

    def fires(y, held):
        x, v, x0, v0, (w, c, d) = y
        xh = held[0]
        q = lap(xh) + k * (xh - x0[:, None])
        return (xh - x) ** 2 - np.abs(d) * q * q >= 0

    def init(x):
        ones = np.ones_like(x)
        return (p["w0"] * ones, p["c0"] * ones, p["d0"] * ones)

    return rhs, fires, init, lambda x, v: (x.copy(),)


def _constant_threshold(lap, k, p, laplacian, dtype):
    h = laplacian + k[..., :, None] * np.eye(k.shape[-1], dtype=dtype)  # H = L + diag(k)
    lam = np.linalg.eigvalsh(h + np.swapaxes(h, -1, -2))[..., 0]
    gain = np.asarray(p["margin"] * 2 * (G / LENGTH) / lam, dtype)
    gain = gain[:, None] if gain.ndim else gain
    rho1 = dtype(p["rho"] * p["position_weight"])
    rho2 = dtype(p["rho"] * p["velocity_weight"])

    def rhs(y, held):
        x, v, x0, v0, _ = y
        xh, vh = held
        u = -gain * (lap(xh + vh) + k * ((x - x0[:, None]) + (v - v0[:, None])))
        return (v, _f(x, v) + u, v0, _f(x0, v0), ()), np.sum(u * u, axis=1)

    def fires(y, held):
        x, v, x0, v0, _ = y
        xh, vh = held
        zx = lap(xh) + k * (xh - x0[:, None])
        zv = lap(vh) + k * (vh - v0[:, None])
        return (xh - x) ** 2 + (vh - v) ** 2 - (rho1 * zx * zx + rho2 * zv * zv) >= 0

    return rhs, fires, lambda x: (), lambda x, v: (x.copy(), v.copy())


def _axpy(y, a, k):
    x, v, x0, v0, m = y
    kx, kv, kx0, kv0, km = k
    return (x + a * kx, v + a * kv, x0 + a * kx0, v0 + a * kv0, tuple(s + a * r for s, r in zip(m, km)))


def simulate(laplacian, pinning, x, v, leader_x, leader_v, mechanism="adaptive", *, T=30.0,
             dt=1e-3, method="rk4", params=None, dtype=np.float64, tol=TOL, bound=BOUND, events=False):
    """Simulate a batch; returns a dict of numpy arrays (see the module docstring).

    `mechanism` is "adaptive" or "constant_threshold"; `params` overrides entries
    of ADAPTIVE or CONSTANT_THRESHOLD. `events`: also return "events", a list of
    (scenario, agent, step) of every broadcast, in the order of the steps.
    """
    dtype = np.dtype(dtype).type
    x = np.array(x, dtype, ndmin=2)
    v = np.array(v, dtype, ndmin=2)
    batch, n = x.shape
    x0 = np.broadcast_to(np.asarray(leader_x, dtype), (batch,)).copy()
    v0 = np.broadcast_to(np.asarray(leader_v, dtype), (batch,)).copy()
    laplacian = np.asarray(laplacian, dtype)
    k = np.asarray(pinning, dtype)
    lap = _Laplacian(laplacian)
    if mechanism == "adaptive":
        rhs, fires, init, broadcast = _adaptive(lap, k, {**ADAPTIVE, **(params or {})}, n, dtype)
    elif mechanism == "constant_threshold":
        rhs, fires, init, broadcast = _constant_threshold(
            lap, k, {**CONSTANT_THRESHOLD, **(params or {})}, laplacian, dtype)
    else:
        raise ValueError(f"unknown mechanism {mechanism!r}")
    n_steps = max(1, int(round(T / dt)))
    dt = dtype(dt)
    half = dt / dtype(2)

    y = (x, v, x0, v0, init(x))
    energy = np.zeros(batch, dtype)
    held = broadcast(x, v)
    triggers = np.zeros((batch, n), np.int64)
    last_event = np.full((batch, n), -1, np.int64)
    min_gap = np.full(batch, _NO_GAP, np.int64)
    resolution_limited = np.zeros((batch, n), np.int64)
    e0 = _error(y)
    max_error = e0
    last_unsettled = np.where(e0 > tol, 0, -1)
    diverged = np.zeros(batch, bool)
    diverged_step = np.full(batch, -1, np.int64)
    log = []

    for step in range(n_steps):
        fire = fires(y, held)
        if step == 0:
            fire[:] = True
        fire &= ~diverged[:, None]
        current = broadcast(y[0], y[1])
        held = tuple(np.where(fire, c, h) for c, h in zip(current, held))
        refire = fire & (last_event >= 0)
        gap = step - last_event
        resolution_limited += refire & (gap == 1)
        min_gap = np.minimum(min_gap, np.where(refire, gap, _NO_GAP).min(axis=1))
        triggers += fire
        if events:
            log.extend((int(b), int(i), step) for b, i in zip(*np.nonzero(fire)))
        last_event = np.where(fire, step, last_event)

        k1, e1 = rhs(y, held)
        if method == "euler":
            y_next, energy_next = _axpy(y, dt, k1), energy + dt * e1
        else:
            k2, e2 = rhs(_axpy(y, half, k1), held)
            k3, e3 = rhs(_axpy(y, half, k2), held)
            k4, e4 = rhs(_axpy(y, dt, k3), held)
            w = dt / dtype(6)
            y_next = _combine(y, w, k1, k2, k3, k4)
            energy_next = energy + w * (e1 + 2 * e2 + 2 * e3 + e4)
        e_next = _error(y_next)
        finite = np.isfinite(energy_next) & np.all(
            [np.isfinite(a).reshape(batch, -1).all(axis=1) for a in _leaves(y_next)], axis=0)
        blew_up = ~diverged & (~finite | ~(e_next <= bound))
        diverged = diverged | blew_up
        keep = diverged
        y = _select(keep, y, y_next)
        energy = np.where(keep, energy, energy_next)
        max_error = np.where(diverged, max_error, np.maximum(max_error, e_next))
        last_unsettled = np.where(~diverged & (e_next > tol), step + 1, last_unsettled)
        diverged_step = np.where(blew_up, step, diverged_step)

    settled = ~diverged & (last_unsettled < n_steps)
    extra = dict(events=log) if events else {}
    return dict(**extra,
        triggers=triggers,
        resolution_limited=resolution_limited,
        min_inter_event=np.where(min_gap == _NO_GAP, np.inf, min_gap * dt),
        settled=settled,
        settling_time=np.where(settled, (last_unsettled + 1) * dt, np.nan),
        final_error=np.where(diverged, np.inf, _error(y)),
        max_error=np.where(diverged, np.inf, max_error),
        diverged=diverged,
        diverged_time=np.where(diverged, diverged_step * dt, np.nan),
        control_energy=energy,
        x=y[0], v=y[1], leader_x=y[2], leader_v=y[3], mechanism_state=y[4],
    )


def _combine(y, w, k1, k2, k3, k4):
    def one(a, b, c, d, e):
        return a + w * (b + 2 * c + 2 * d + e)

    x, v, x0, v0, m = y
    out = [one(*z) for z in zip((x, v, x0, v0), k1[:4], k2[:4], k3[:4], k4[:4])]
    mech = tuple(one(*z) for z in zip(m, k1[4], k2[4], k3[4], k4[4]))
    return (*out, mech)


def _leaves(y):
    return [y[0], y[1], y[2], y[3], *y[4]]


def _select(keep, old, new):
    def pick(o, n_):
        mask = keep if o.ndim == 1 else keep[:, None]
        return np.where(mask, o, n_)

    return (pick(old[0], new[0]), pick(old[1], new[1]), pick(old[2], new[2]), pick(old[3], new[3]),
            tuple(pick(o, n_) for o, n_ in zip(old[4], new[4])))


def _error(y):
    x, v, x0, v0, _ = y
    return np.sqrt(np.sum((x - x0[:, None]) ** 2 + (v - v0[:, None]) ** 2, axis=1))
