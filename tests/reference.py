"""Independent reference right-hand sides, written from docs/model.md in plain numpy.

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
    """The paper's protocol with adaptive c and d (docs/model.md)."""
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


def adaptive_fires(L, k, y, held, floor=0.0):
    """`floor` is the absolute term mu exp(-nu t) added to the threshold."""
    q = L @ held["x"] + k * (held["x"] - y["x0"])
    return (held["x"] - y["x"]) ** 2 >= np.abs(y["d"]) * q**2 + floor


def constant_threshold_fires(L, k, rho, y, held, form="relative", floor=0.0):
    zx = L @ held["x"] + k * (held["x"] - y["x0"])
    zv = L @ held["v"] + k * (held["v"] - y["v0"])
    rhs = rho * (0.12 * zx**2 + 0.18 * zv**2)
    if form == "degree_normalised":
        rhs = rhs / (np.diag(L) + k) ** 2
    return (held["x"] - y["x"]) ** 2 + (held["v"] - y["v"]) ** 2 >= rhs + floor


def absolute_floor(mu, nu, t):
    return mu * np.exp(-nu * t)


def adaptive_local_rhs(L, k, p, y, held):
    """The paper's protocol with the local gain law c_i' = kappa q_i^2."""
    q = L @ held["x"] + k * (held["x"] - y["x0"])
    u = -p["alpha"] * y["c"] * q - p["alpha"] * y["w"]
    return {
        "x": y["v"],
        "v": pendulum(y["x"], y["v"]) + u,
        "x0": y["v0"],
        "v0": pendulum(y["x0"], y["v0"]),
        "w": -p["gamma"] * y["w"] - p["beta"] * y["c"] * q,
        "c": p["kappa"] * q**2,
        "d": -p["xi"] * q**2,
        "energy": np.sum(u**2),
    }


def adaptive_local_fires(L, k, lower, y, held, floor=0.0):
    """(xh_i - x_i)^2 >= max(|d_i|, lower) q_i^2 + floor."""
    q = L @ held["x"] + k * (held["x"] - y["x0"])
    return (held["x"] - y["x"]) ** 2 >= np.maximum(np.abs(y["d"]), lower) * q**2 + floor


def exponential_fires(c0, c1, rate, t, y, held):
    """|(xh_i - x_i, vh_i - v_i)| >= c0 + c1 exp(-rate t) (Seyboth et al. 2013)."""
    error = np.hypot(held["x"] - y["x"], held["v"] - y["v"])
    return error >= c0 + c1 * np.exp(-rate * t)


def dynamic_slack(L, k, sigma, y, held):
    """sigma (zx_i^2 + zv_i^2) - (xh_i - x_i)^2 - (vh_i - v_i)^2."""
    zx = L @ held["x"] + k * (held["x"] - y["x0"])
    zv = L @ held["v"] + k * (held["v"] - y["v0"])
    return sigma * (zx**2 + zv**2) - (held["x"] - y["x"]) ** 2 - (held["v"] - y["v"]) ** 2


def dynamic_rhs(L, k, a, p, y, held):
    """Baseline controller and Girard's eta_i' = -rate eta_i + slack_i."""
    out = baseline_rhs(L, k, a, y, held)
    out["eta"] = -p["rate"] * y["eta"] + dynamic_slack(L, k, p["sigma"], y, held)
    return out


def dynamic_fires(L, k, p, y, held):
    """eta_i + theta slack_i <= 0 (Girard 2015)."""
    return y["eta"] + p["theta"] * dynamic_slack(L, k, p["sigma"], y, held) <= 0


def euler(rhs, y, dt):
    k1 = rhs(y)
    return {n: y[n] + dt * k1[n] for n in y}


def rk4(rhs, y, dt):
    k1 = rhs(y)
    k2 = rhs({n: y[n] + dt / 2 * k1[n] for n in y})
    k3 = rhs({n: y[n] + dt / 2 * k2[n] for n in y})
    k4 = rhs({n: y[n] + dt * k3[n] for n in y})
    return {n: y[n] + dt / 6 * (k1[n] + 2 * k2[n] + 2 * k3[n] + k4[n]) for n in y}
