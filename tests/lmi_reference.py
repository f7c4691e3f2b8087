"""Theorem 1's matrix Pi written out entry by entry from the paper's eq. (5-a).

Nothing here imports etc_jax: `etc_jax.theory.lmi` (tests/test_lmi.py) and the paper
report's Theorem 1 numbers (tests/test_paper_report.py) are checked against it.
"""

import numpy as np

# The paper's claimed feasible point (its Numerical results): C_hat = H^{-1} / 20 and
# Delta_D = 0.5 I, with its varsigma = -0.5 and rho = -2, and the protocol's gains.
PAPER_POINT = dict(mu=2.0, varpi=1.5, eta=20.5, omega=40.0, varsigma=-0.5, rho=-2.0, alpha=1.0, beta=30.0,
                   gamma=35.0)


def kappa(varpi, eta, rho, alpha, beta):
    return max(rho * (varpi + eta / 2 + alpha / (2 * beta)), eta / 2, alpha / (2 * beta))


def hand_pi(H, H_sq, c, dd, mu=2.0, varpi=1.5, eta=20.5, omega=40.0, varsigma=-0.5,
            rho=-2.0, alpha=1.0, beta=30.0, gamma=35.0):
    """Pi entry by entry from the printed eq. (5-a), for C_hat and Delta_D given as
    their diagonals (vectors) or as matrices: upper blocks as printed, "*" the
    transpose, diagonal blocks replaced by their symmetric parts (the same
    quadratic form). `H_sq` is H^2 (by hand for small cases)."""
    n = len(H)
    C = np.diag(c) if np.ndim(c) == 1 else np.asarray(c, float)
    D = np.diag(dd) if np.ndim(dd) == 1 else np.asarray(dd, float)
    CH, DH2 = C @ H, D @ H_sq  # (C_hat H)_ij = sum_k C_ik H_kj
    kap = kappa(varpi, eta, rho, alpha, beta)
    P = np.zeros((4 * n, 4 * n))
    X, V, W, E = 0, 1, 2, 3
    for i in range(n):
        for j in range(n):
            eye = 1.0 if i == j else 0.0
            ch, ch_t = CH[i, j], CH[j, i]
            dh, dh_t = DH2[i, j], DH2[j, i]
            upper = {
                (X, X): 0.5 * (varpi * (alpha - beta) * (ch + ch_t) - omega * (dh + dh_t)) + kap * eye,
                (X, V): (mu / 2 - varpi * varsigma / 2) * eye,
                (X, W): varpi / 2 * (alpha - gamma) * eye + (alpha**2 - beta**2) / (2 * beta) * eta * ch,
                (V, V): (-varpi + varsigma * eta + kap) * eye,
                (V, W): (-alpha * eta + varpi / 2 + alpha * gamma * eta / (2 * beta)
                         - varsigma * alpha / (2 * beta)) * eye,
                (W, W): (alpha**2 * eta / beta - gamma * eta + kap) * eye,
                (X, E): varpi * (alpha - beta) * ch - omega * dh,
                (V, E): 0.0,
                (W, E): (alpha**2 - beta**2) / beta * eta * ch,
                (E, E): -omega * (eye + 0.5 * (dh + dh_t)),
            }
            for (a, b), value in upper.items():
                P[a * n + i, b * n + j] = value
                P[b * n + j, a * n + i] = value
    return P


def paper_point(H, **changes):
    """Pi at the paper's point (`PAPER_POINT`, C_hat = H^{-1} / 20, Delta_D = 0.5 I),
    with `changes` to its scalars (e.g. the pendulum's varsigma and rho)."""
    return hand_pi(H, H @ H, np.linalg.inv(H) / 20, np.full(len(H), 0.5), **{**PAPER_POINT, **changes})
