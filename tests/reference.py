"""Independent reference right-hand sides, written from paper-notes.md in plain numpy.

Nothing here imports etc_jax: these are what the simulator is checked against.
State per mechanism is a dict of numpy arrays; `held` is a dict too.
"""

import numpy as np

G, LENGTH, DAMPING, MASS = 9.8, 4.0, 0.1, 1.0


def pendulum(x, v):
    return -(G / LENGTH) * np.sin(x) - (DAMPING / MASS) * v


def spectral_gain(L, k, margin=1.5):
    H = L + np.diag(k)
    return margin * 2 * (G / LENGTH) / np.linalg.eigvalsh(H + H.T).min()


def baseline_u(L, k, a, y, held):
    """u_i = -a sum_j L_ij (xh_j + vh_j) - a k_i ((x_i - x0) + (v_i - v0))."""
    return -a * (L @ (held["x"] + held["v"])) - a * k * ((y["x"] - y["x0"]) + (y["v"] - y["v0"]))


def baseline_rhs(L, k, a, y, held):
    u = baseline_u(L, k, a, y, held)
    return {
        "x": y["v"],
        "v": pendulum(y["x"], y["v"]) + u,
        "x0": y["v0"],
        "v0": pendulum(y["x0"], y["v0"]),
        "energy": np.sum(u**2),
    }


def adaptive_rhs(L, k, p, y, held, gain_error="held"):
    """The seed's protocol with adaptive c and d (paper-notes.md, Mechanism 1)."""
    q = L @ held["x"] + k * (held["x"] - y["x0"])
    own = held["x"] if gain_error == "held" else y["x"]
    a, b, g, dl = p["alpha"], p["beta"], p["gamma"], p["delta"]
    u = -a * y["c"] * q - a * y["w"]
    return {
        "x": y["v"],
        "v": pendulum(y["x"], y["v"]) + u,
        "x0": y["v0"],
        "v0": pendulum(y["x0"], y["v0"]),
        "w": -g * y["w"] - b * y["c"] * q,
        "c": (b - a) * (own - y["x0"]) * q + dl * (b**2 - a**2) / b * y["w"] * q,
        "d": -p["xi"] * q**2,
        "energy": np.sum(u**2),
    }


def adaptive_fires(L, k, y, held):
    q = L @ held["x"] + k * (held["x"] - y["x0"])
    return (held["x"] - y["x"]) ** 2 >= np.abs(y["d"]) * q**2


def constant_threshold_fires(L, k, rho, y, held, form="relative"):
    zx = L @ held["x"] + k * (held["x"] - y["x0"])
    zv = L @ held["v"] + k * (held["v"] - y["v0"])
    rhs = rho * (0.12 * zx**2 + 0.18 * zv**2)
    if form == "degree_normalised":
        rhs = rhs / (np.diag(L) + k) ** 2
    return (held["x"] - y["x"]) ** 2 + (held["v"] - y["v"]) ** 2 >= rhs


def euler(rhs, y, dt):
    k1 = rhs(y)
    return {n: y[n] + dt * k1[n] for n in y}


def rk4(rhs, y, dt):
    k1 = rhs(y)
    k2 = rhs({n: y[n] + dt / 2 * k1[n] for n in y})
    k3 = rhs({n: y[n] + dt / 2 * k2[n] for n in y})
    k4 = rhs({n: y[n] + dt * k3[n] for n in y})
    return {n: y[n] + dt / 6 * (k1[n] + 2 * k2[n] + 2 * k3[n] + k4[n]) for n in y}
