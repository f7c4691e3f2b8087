"""Theorem 1's matrix Pi (the paper's eq. (5-a)) and a gradient search for Pi < 0.

The paper proves consensus when a symmetric 4N x 4N matrix Pi, built from
H = L + diag(k), the protocol gains alpha, beta, gamma and the Lyapunov
parameters mu, varpi, eta, omega, C_hat, Delta_D, varsigma, rho, is negative
definite. In blocks (each N x N; ordering z = (x~, v~, w), then epsilon):

    Pi = [[Pi_11, Pi_12], [*, Pi_22]],  Pi_11 = [[A11, A12, A13], [*, A22, A23], [*, *, A33]]

    A11 = varpi (alpha - beta) C_hat H + kappa I - omega Delta_D H^2
    A12 = (mu / 2 - varpi varsigma / 2) I
    A13 = varpi / 2 (alpha - gamma) I + (alpha^2 - beta^2) / (2 beta) eta C_hat H
    A22 = (-varpi + varsigma eta + kappa) I
    A23 = (-alpha eta + varpi / 2 + alpha gamma eta / (2 beta) - varsigma alpha / (2 beta)) I
    A33 = (alpha^2 eta / beta - gamma eta + kappa) I
    Pi_12 = [varpi (alpha - beta) C_hat H - omega Delta_D H^2;  0;  (alpha^2 - beta^2) / beta eta C_hat H]
    Pi_22 = -omega (I + Delta_D H^2)
    kappa = max{rho (varpi + eta / 2 + alpha / (2 beta)), eta / 2, alpha / (2 beta)}

exactly as printed (scalars in a block multiply I_N). Two readings are needed to
turn the print into one symmetric matrix, and both leave the quadratic form
z^T Pi z unchanged: "*" is the transpose of the mirrored block, and a diagonal
block that is not symmetric (C_hat H and Delta_D H^2 need not be, for a diagonal
C_hat or Delta_D that is not a multiple of I) is replaced by its symmetric part.

`search` looks for parameters with lambda_max(Pi) < 0 by Adam (optax) on a
smooth upper bound of lambda_max, from several random starts, over positive
parameters (an exp reparametrisation). Pi is positively homogeneous of degree
one in (mu, varpi, eta, omega) (up to the constant alpha / (2 beta) in kappa), so
scaling alone moves lambda_max toward 0 or -infinity without changing its sign:
the search fixes varpi, which only fixes the scale.
"""

from __future__ import annotations

import dataclasses
import functools
from typing import Any, Mapping

import jax
import jax.numpy as jnp
import numpy as np
import optax

__all__ = [
    "PAPER_PARAMS",
    "LYAPUNOV_NAMES",
    "GAIN_NAMES",
    "kappa",
    "pi_blocks",
    "pi_matrix",
    "lambda_max",
    "pendulum_constants",
    "SEARCH_FREE",
    "SearchResult",
    "search",
    "minimise_max_eigenvalue",
]

# The paper's claimed feasible point (Section "Numerical results"); c_hat = None
# stands for its C_hat = H^{-1} / 20, which depends on H.
PAPER_PARAMS = {
    "mu": 2.0,
    "varpi": 1.5,
    "eta": 20.5,
    "omega": 40.0,
    "delta_d": 0.5,
    "varsigma": -0.5,
    "rho": -2.0,
    "c_hat": None,
    "alpha": 1.0,
    "beta": 30.0,
    "gamma": 35.0,
}
PAPER_C_HAT_SCALE = 1.0 / 20.0  # C_hat = H^{-1} / 20
# The free Lyapunov parameters, and the protocol gains the search may also free.
# varsigma and rho are not free: they are constants of the self-dynamics (Assumption 1).
LYAPUNOV_NAMES = ("mu", "varpi", "eta", "omega", "c_hat", "delta_d")
GAIN_NAMES = ("alpha", "beta", "gamma")
_POSITIVE = ("mu", "varpi", "eta", "omega", "alpha", "beta", "gamma")
_MATRICES = ("c_hat", "delta_d")
# The search keeps each free parameter within this factor of its start centre,
# searches over these by default (varpi fixes the scale; see `search`), and
# follows a soft maximum of the eigenvalues with this temperature.
SEARCH_BOX = 1e4
SEARCH_FREE = ("mu", "eta", "omega", "c_hat", "delta_d")
SOFT_MAX_TEMPERATURE = 0.05


# -- the matrix -----------------------------------------------------------------------


def kappa(*, rho, varpi, eta, alpha, beta):
    """kappa = max{rho (varpi + eta/2 + alpha/(2 beta)), eta/2, alpha/(2 beta)}."""
    return jnp.maximum(
        jnp.maximum(rho * (varpi + eta / 2 + alpha / (2 * beta)), eta / 2), alpha / (2 * beta)
    )


def _as_matrix(value, n, dtype):
    """A scalar (times I), a vector (the diagonal) or an n x n matrix."""
    value = jnp.asarray(value, dtype)
    if value.ndim == 0:
        return value * jnp.eye(n, dtype=dtype)
    if value.ndim == 1:
        return jnp.diag(value)
    return value


def _sym(m):
    return (m + m.T) / 2


def _blocks(H, p) -> dict:
    """The printed blocks (unchecked, traceable). `p` holds every parameter."""
    n = H.shape[0]
    dtype = H.dtype
    eye = jnp.eye(n, dtype=dtype)
    mu, varpi, eta, omega = p["mu"], p["varpi"], p["eta"], p["omega"]
    varsigma, rho = p["varsigma"], p["rho"]
    alpha, beta, gamma = p["alpha"], p["beta"], p["gamma"]
    c_hat = p["c_hat"]
    c_hat = PAPER_C_HAT_SCALE * jnp.linalg.inv(H) if c_hat is None else _as_matrix(c_hat, n, dtype)
    delta_d = _as_matrix(p["delta_d"], n, dtype)
    k = kappa(rho=rho, varpi=varpi, eta=eta, alpha=alpha, beta=beta)
    ch = c_hat @ H
    dh2 = delta_d @ H @ H
    return {
        "kappa": k,
        "A11": _sym(varpi * (alpha - beta) * ch - omega * dh2) + k * eye,
        "A12": (mu / 2 - varpi * varsigma / 2) * eye,
        "A13": varpi / 2 * (alpha - gamma) * eye + (alpha**2 - beta**2) / (2 * beta) * eta * ch,
        "A22": (-varpi + varsigma * eta + k) * eye,
        "A23": (-alpha * eta + varpi / 2 + alpha * gamma * eta / (2 * beta)
                - varsigma * alpha / (2 * beta)) * eye,
        "A33": (alpha**2 * eta / beta - gamma * eta + k) * eye,
        "P1": varpi * (alpha - beta) * ch - omega * dh2,  # Pi_12, first block row
        "P2": jnp.zeros((n, n), dtype),
        "P3": (alpha**2 - beta**2) / beta * eta * ch,
        "Pi22": -omega * (eye + _sym(dh2)),
    }


def _assemble(b):
    rows = [
        [b["A11"], b["A12"], b["A13"], b["P1"]],
        [b["A12"].T, b["A22"], b["A23"], b["P2"]],
        [b["A13"].T, b["A23"].T, b["A33"], b["P3"]],
        [b["P1"].T, b["P2"].T, b["P3"].T, b["Pi22"]],
    ]
    return jnp.block(rows)


def _pi(H, p):
    return _assemble(_blocks(H, p))


def _params(overrides: Mapping[str, Any]) -> dict:
    unknown = sorted(set(overrides) - set(PAPER_PARAMS))
    if unknown:
        raise ValueError(
            f"unknown parameter(s) {', '.join(unknown)}; the parameters of Pi are "
            f"{', '.join(PAPER_PARAMS)}"
        )
    return {**PAPER_PARAMS, **overrides}


def _check_h(H):
    try:
        h = np.asarray(H, dtype=np.float64)
    except (TypeError, ValueError) as err:
        raise ValueError(f"H must be a numeric matrix: {err}") from None
    if h.ndim != 2 or h.shape[0] != h.shape[1] or h.shape[0] < 1:
        raise ValueError(f"H must be a square N x N matrix, got shape {h.shape}")
    if not np.all(np.isfinite(h)):
        raise ValueError("H has non-finite entries")
    tol = 16 * h.shape[0] * np.finfo(np.float64).eps * max(1.0, np.abs(h).max())
    if np.abs(h - h.T).max() > tol:
        i, j = np.unravel_index(np.argmax(np.abs(h - h.T)), h.shape)
        raise ValueError(
            f"H must be symmetric (H = L + diag(k) of an undirected graph): entry "
            f"({i + 1}, {j + 1}) = {h[i, j]:g} but ({j + 1}, {i + 1}) = {h[j, i]:g}"
        )
    lam_min = np.linalg.eigvalsh(h)[0]
    if not lam_min > 0:
        raise ValueError(
            f"H must be positive definite (at least one follower linked to the leader "
            f"on a connected graph); its smallest eigenvalue is {lam_min:g}"
        )
    return h


def _check_params(p, n):
    for name in _POSITIVE:
        value = np.asarray(p[name], dtype=float)
        if value.shape != () or not np.isfinite(value) or value <= 0:
            raise ValueError(f"{name} must be a positive finite scalar, got {p[name]!r}")
    for name in ("varsigma", "rho"):
        value = np.asarray(p[name], dtype=float)
        if value.shape != () or not np.isfinite(value):
            raise ValueError(f"{name} must be a finite scalar, got {p[name]!r}")
    for name in _MATRICES:
        if p[name] is None:
            if name == "c_hat":
                continue
            raise ValueError(f"{name} must be given")
        value = np.asarray(p[name], dtype=float)
        if value.ndim > 2 or (value.ndim >= 1 and value.shape != (n,) * value.ndim):
            raise ValueError(
                f"{name} must be a scalar (times I), a vector of {n} diagonal entries or "
                f"an {n} x {n} matrix, got shape {value.shape}"
            )
        if not np.all(np.isfinite(value)):
            raise ValueError(f"{name} has non-finite entries")


def pi_blocks(H, **params) -> dict:
    """The blocks of Pi as numpy arrays (A11..A33, P1..P3, Pi22) and kappa."""
    h = _check_h(H)
    p = _params(params)
    _check_params(p, h.shape[0])
    with jax.enable_x64(True):
        blocks = _blocks(jnp.asarray(h), p)
        return {name: np.asarray(value) for name, value in blocks.items()}


def pi_matrix(H, **params) -> np.ndarray:
    """The symmetric 4N x 4N matrix Pi of the paper's eq. (5-a), in float64.

    Keyword arguments override the paper's claimed parameters (`PAPER_PARAMS`).
    `c_hat` and `delta_d` may be a scalar (times I), a vector (a diagonal matrix)
    or a matrix; `c_hat=None` is the paper's H^{-1} / 20.
    """
    h = _check_h(H)
    p = _params(params)
    _check_params(p, h.shape[0])
    with jax.enable_x64(True):
        return np.asarray(_pi(jnp.asarray(h), p))


def lambda_max(H, **params) -> float:
    """The largest eigenvalue of Pi (Pi < 0 exactly when it is negative)."""
    return float(np.linalg.eigvalsh(pi_matrix(H, **params))[-1])


def pendulum_constants(dynamics) -> dict:
    """The constants of the paper's Assumption 1 that the damped pendulum admits.

    f(x, v) = -(g/l) sin x - (k/m) v equals varsigma v + f(x) with varsigma = -k/m,
    and no other varsigma bounds it for both signs of v; the smallest Lipschitz
    constant of -(g/l) sin x is rho = g/l (the slope at x = 0). The paper's
    varsigma = -0.5 and rho = -2 are not admissible for its own pendulum.
    """
    return {
        "varsigma": -float(dynamics.k) / float(dynamics.m),
        "rho": float(dynamics.g) / float(dynamics.l),
    }


# -- the search -----------------------------------------------------------------------


def _minimise(matrix_fn, init, steps, learning_rate, temperature):
    """Adam on s logsumexp(lambda / s) >= lambda_max, every start at once (vmap)."""

    def surrogate(theta):
        lam = jnp.linalg.eigvalsh(matrix_fn(theta))
        return temperature * jax.nn.logsumexp(lam / temperature)

    def exact(theta):
        return jnp.linalg.eigvalsh(matrix_fn(theta))[-1]

    optimiser = optax.adam(learning_rate)

    def run_one(theta0):
        def body(carry, _):
            theta, state, best_theta, best = carry
            grad = jax.grad(surrogate)(theta)
            # A non-finite gradient (a degenerate spectrum) must not poison the start.
            grad = jax.tree_util.tree_map(lambda g: jnp.where(jnp.isfinite(g), g, 0.0), grad)
            updates, state = optimiser.update(grad, state, theta)
            theta = optax.apply_updates(theta, updates)
            value = exact(theta)
            better = value < best
            best_theta = jax.tree_util.tree_map(
                lambda new, old: jnp.where(better, new, old), theta, best_theta
            )
            return (theta, state, best_theta, jnp.where(better, value, best)), None

        carry = (theta0, optimiser.init(theta0), theta0, exact(theta0))
        (_, _, best_theta, best), _ = jax.lax.scan(body, carry, None, length=steps)
        return best_theta, best

    return jax.vmap(run_one)(init)


def minimise_max_eigenvalue(matrix_fn, init, *, steps=2000, learning_rate=0.05,
                            temperature=SOFT_MAX_TEMPERATURE):
    """Minimise lambda_max(matrix_fn(theta)) over unconstrained theta by Adam.

    `matrix_fn(theta)` maps a pytree of unconstrained parameters to a symmetric
    matrix; `init` is a pytree whose leaves carry a leading axis of starts (all
    starts run at once under vmap). Adam follows the gradient of the smooth upper
    bound s logsumexp(lambda / s) >= lambda_max (s = `temperature`), which stays
    differentiable where eigenvalues cross. Returns (theta of every start at its
    best step, lambda_max there), "best" by the exact lambda_max.
    """
    run = jax.jit(lambda theta: _minimise(matrix_fn, theta, steps, learning_rate, temperature))
    return run(init)


def _bounded(centre, theta, bound):
    """centre * exp(b tanh(theta / b)): positive, within a factor e^b of centre."""
    return centre * jnp.exp(bound * jnp.tanh(theta / bound))


def _search_params(base, centre, free, tie, bound, theta):
    """Every parameter of Pi from the unconstrained theta; fixed ones come from base.

    Every searchable name is always present, and `free` (booleans) picks which
    follow theta, so one compiled search serves every choice of free parameters.
    """
    p = dict(base)
    for name, c in centre.items():
        value = _bounded(c, theta[name], bound)
        if name in _MATRICES:
            value = jnp.diag(value)
        p[name] = jnp.where(free[name], value, base[name])
    p["eta"] = jnp.where(tie > 0, tie * p["varpi"], p["eta"])
    return p


@functools.partial(jax.jit, static_argnames=("steps",))
def _search_core(H, base, centre, free, tie, bound, init, learning_rate, *, steps):
    def matrix(theta):
        return _pi(H, _search_params(base, centre, free, tie, bound, theta))

    def masked(theta):  # non-free entries of theta stay at 0 (no gradient reaches them)
        return {k: jnp.where(free[k], v, jax.lax.stop_gradient(v)) for k, v in theta.items()}

    return _minimise(lambda th: matrix(masked(th)), init, steps, learning_rate,
                     SOFT_MAX_TEMPERATURE)


@dataclasses.dataclass(frozen=True)
class SearchResult:
    """The best point of a search for Pi < 0 on one H."""

    lambda_max: float  # lambda_max(Pi) at the best point, through `pi_matrix`
    params: dict  # every parameter of Pi there (c_hat and delta_d as their diagonals)
    free: tuple  # the names searched over
    start_lambda_max: tuple  # the best lambda_max reached from each start
    eta_over_varpi: float | None  # the tie eta = delta varpi, if one was imposed

    @property
    def success(self) -> bool:
        return self.lambda_max < 0


def search(H, *, free=SEARCH_FREE, fixed=None, eta_over_varpi=None, starts=8, steps=2000,
           learning_rate=0.05, seed=0, spread=1.5, box=SEARCH_BOX) -> SearchResult:
    """Search for parameters that make Pi negative definite, by Adam from several starts.

    `free` names the parameters searched over (a subset of LYAPUNOV_NAMES and
    GAIN_NAMES); the others take `fixed`, else the paper's values (c_hat = H^{-1}/20
    when it is not free). Each free parameter stays positive, and within a factor
    `box` of its start centre, through centre * exp(b tanh(theta / b)), b = ln(box);
    c_hat and delta_d are positive diagonal matrices. `eta_over_varpi` imposes the
    proof's tie eta = delta varpi (eta is then not free). Start centres are the
    paper's values (C_hat: diag(1 / (20 H_ii))); start 0 is the centre itself, the
    others multiply it by exp of N(0, spread^2) noise drawn from `seed`.

    varpi is not free by default: Pi is positively homogeneous of degree one in
    (mu, varpi, eta, omega) whenever kappa = max{rho (...), eta/2} (the constant
    alpha / (2 beta) in kappa aside), so fixing varpi only fixes the scale of a
    point, and makes lambda_max comparable with the paper's point.
    """
    h = _check_h(H)
    n = h.shape[0]
    free = tuple(free)
    searchable = LYAPUNOV_NAMES + GAIN_NAMES
    bad = sorted(set(free) - set(searchable))
    if bad:
        raise ValueError(
            f"cannot search over {', '.join(bad)}; free parameters are "
            f"{', '.join(searchable)} (varsigma and rho are constants of f)"
        )
    if eta_over_varpi is not None:
        if not (np.isfinite(eta_over_varpi) and eta_over_varpi > 0):
            raise ValueError(f"eta_over_varpi must be positive, got {eta_over_varpi}")
        free = tuple(name for name in free if name != "eta")
    for name, value in (("starts", starts), ("steps", steps)):
        if isinstance(value, bool) or not (isinstance(value, (int, np.integer)) and value >= 1):
            raise ValueError(f"{name} must be a positive int, got {value!r}")
    if not (np.isfinite(box) and box > 1):
        raise ValueError(f"box must be a finite factor > 1, got {box}")
    base = _params(dict(fixed or {}))
    _check_params(base, n)

    with jax.enable_x64(True):
        dtype = jnp.float64
        matrices = {
            "c_hat": PAPER_C_HAT_SCALE * np.linalg.inv(h) if base["c_hat"] is None
            else np.asarray(_as_matrix(base["c_hat"], n, dtype)),
            "delta_d": np.asarray(_as_matrix(base["delta_d"], n, dtype)),
        }
        base_arrays = {k: jnp.asarray(matrices.get(k, v), dtype) for k, v in base.items()}
        centre = {}  # each searchable parameter's start centre
        for name in searchable:
            if name == "c_hat":
                centre[name] = PAPER_C_HAT_SCALE / np.diag(h)
            elif name == "delta_d":
                centre[name] = np.diag(matrices["delta_d"]).copy()
            else:
                centre[name] = np.asarray(float(base[name]))
        key = jax.random.key(seed)
        init = {}
        for index, name in enumerate(searchable):
            noise = spread * jax.random.normal(
                jax.random.fold_in(key, index), (starts,) + centre[name].shape, dtype
            )
            init[name] = jnp.where(name in free, noise.at[0].set(0.0), 0.0)
        centre = {k: jnp.asarray(v, dtype) for k, v in centre.items()}
        mask = {k: jnp.asarray(k in free) for k in searchable}
        tie = jnp.asarray(0.0 if eta_over_varpi is None else eta_over_varpi, dtype)
        bound = jnp.asarray(np.log(box), dtype)

        best, values = _search_core(jnp.asarray(h), base_arrays, centre, mask, tie, bound, init,
                                    jnp.asarray(learning_rate, dtype), steps=steps)
        i = int(np.argmin(np.asarray(values)))
        theta = {k: v[i] for k, v in best.items()}
        found = {name: _bounded(centre[name], theta[name], bound) for name in free}
    params = dict(base)
    params.update({k: (np.asarray(v).tolist() if np.ndim(v) else float(v)) for k, v in found.items()})
    if eta_over_varpi is not None:
        params["eta"] = eta_over_varpi * float(params["varpi"])
    return SearchResult(
        # Re-evaluated through the checked public path: the verdict rests on pi_matrix.
        lambda_max=lambda_max(h, **params),
        params=params,
        free=free,
        start_lambda_max=tuple(float(v) for v in np.asarray(values)),
        eta_over_varpi=eta_over_varpi,
    )
