"""lambda_min of H + H^T for an edge-list scenario, matrix-free, without LAPACK on N x N.

The spectral default gain (`mechanisms._baseline.spectral_gain`) needs
lambda_min(H + H^T), H = L + diag(k). For a dense scenario it is an `eigvalsh`; for a
scenario built by `Scenario.from_edges` an N x N eigendecomposition is what the
edge list exists to avoid, so this module estimates it by the Lanczos iteration
with full reorthogonalisation, in float64 numpy, from products with H + H^T only
(a gather and a sum over the padded neighbour list; for a directed graph H^T v is a
scatter-add by `np.bincount`).

What it returns, and on which side it errs. After m steps the smallest Ritz value
theta of the Krylov space is >= lambda_min (an over-estimate, which would give too
small a gain). The residual r = ||(H + H^T) y - theta y|| of its Ritz vector y
(= beta_m |s_m|, from the small tridiagonal problem) bounds the distance from theta
to the nearest eigenvalue, so the estimate returned is theta - r - (a rounding
allowance of 64 eps lambda_max): a lower bound of lambda_min whenever the eigenvalue
the iteration converged to is the smallest one, which from a random start fails
only if the start is (numerically) orthogonal to its eigenvector. The gain computed
from it is therefore larger than the sufficient condition asks, by a relative
(r + allowance) / lambda_min that the iteration drives below `RTOL` before it stops.
When it cannot (at most `MAX_STEPS` steps; spectra whose lowest eigenvalues
cluster, e.g. a long ring with one pinned agent, whose lambda_min ~ 1/N^2), or when
the estimate is not positive (a directed graph whose H + H^T is not positive
definite), the result is NaN and the caller must be given a `gain`.

Cost: O(m (N D + m N)) per graph, m <= MAX_STEPS; about 0.1 s for an Erdos-Renyi
graph of mean degree 6 and N = 16384 on one core.
"""

from __future__ import annotations

import numpy as np
from scipy.linalg import eigh_tridiagonal

__all__ = ["lambda_min_sym", "MAX_STEPS", "RTOL"]

# Lanczos steps at most, and the relative accuracy (r + allowance) / theta to stop at.
MAX_STEPS = 300
RTOL = 1e-6
# Steps between convergence checks (each check solves the small tridiagonal problem).
_CHECK_EVERY = 10


def _products(neighbours, weights, diagonal, pinning, directed):
    """v -> (H + H^T) v for one graph held as padded in-neighbour lists."""
    n = diagonal.shape[0]
    flat = neighbours.ravel()

    def h(v):
        return (diagonal + pinning) * v - np.sum(weights * v[neighbours], axis=1)

    def ht(v):
        # (H^T v)_j = (L_jj + k_j) v_j - sum_{i: j in N(i)} w_ij v_i
        return (diagonal + pinning) * v - np.bincount(flat, weights=(weights * v[:, None]).ravel(),
                                                      minlength=n)

    if directed:
        return lambda v: h(v) + ht(v)
    return lambda v: 2.0 * h(v)


def lambda_min_sym(neighbours, weights, diagonal, pinning, directed=False, *, max_steps=MAX_STEPS,
                   rtol=RTOL, seed=0):
    """A lower-bound estimate of lambda_min(H + H^T) for one graph (numpy arrays,
    neighbours (N, D), weights (N, D), diagonal (N,), pinning (N,)); NaN when the
    iteration did not reach `rtol`. It may be negative (a directed graph). See the
    module docstring for what is guaranteed."""
    neighbours = np.asarray(neighbours)
    weights = np.asarray(weights, np.float64)
    diagonal = np.asarray(diagonal, np.float64)
    pinning = np.asarray(pinning, np.float64)
    n = diagonal.shape[0]
    apply = _products(neighbours, weights, diagonal, pinning, directed)
    # Gershgorin: lambda_max(H + H^T) <= max_i 2 (L_ii + k_i) + column sums for a
    # directed graph; only its size matters here (the rounding allowance).
    scale = 4.0 * float(np.max(diagonal + pinning)) + 1e-300
    if directed:
        scale += 2.0 * float(np.max(np.bincount(neighbours.ravel(), weights=weights.ravel(),
                                                minlength=n)))
    allowance = 64 * np.finfo(np.float64).eps * scale
    steps = min(n, max_steps)
    q = np.empty((steps + 1, n))
    start = np.random.default_rng(seed).standard_normal(n)
    q[0] = start / np.linalg.norm(start)
    alpha = np.zeros(steps)
    beta = np.zeros(steps)
    estimate = np.nan
    for j in range(steps):
        w = apply(q[j])
        if j:
            w -= beta[j - 1] * q[j - 1]
        alpha[j] = q[j] @ w
        w -= alpha[j] * q[j]
        for _ in range(2):  # full reorthogonalisation, twice is enough
            w -= q[: j + 1].T @ (q[: j + 1] @ w)
        beta[j] = np.linalg.norm(w)
        exhausted = beta[j] <= allowance  # an invariant subspace: the Ritz values are exact
        if exhausted or j + 1 == steps or (j + 1) % _CHECK_EVERY == 0:
            theta, vectors = eigh_tridiagonal(alpha[: j + 1], beta[:j], select="i", select_range=(0, 0))
            residual = 0.0 if exhausted else beta[j] * abs(vectors[-1, 0])
            estimate = theta[0] - residual - allowance
            if exhausted or residual + allowance <= rtol * abs(theta[0]):
                return float(estimate)
        q[j + 1] = w / beta[j]
    if steps == n:  # the whole space: exact up to rounding
        return float(estimate)
    return float("nan")


def lambda_min_sym_of(sc):
    """`lambda_min_sym` of an edge-list scenario (one graph; batches map over it), as
    a value traceable under jit and vmap: NaN where the estimate is not a positive
    number. The iteration runs on the host (`jax.pure_callback`), in float64, and the
    result is rounded towards zero into the scenario's dtype, so that it stays a
    lower bound."""
    import jax

    lap = sc.laplacian
    dtype = np.dtype(sc.dtype)

    def host(neighbours, weights, diagonal, pinning):
        value = lambda_min_sym(neighbours, weights, diagonal, pinning, lap.directed)
        if not value > 0:
            return np.asarray(np.nan, dtype)
        rounded = dtype.type(value)
        if rounded > value:
            rounded = np.nextafter(rounded, dtype.type(0))
        return np.asarray(rounded, dtype)

    return jax.pure_callback(host, jax.ShapeDtypeStruct((), dtype), lap.neighbours, lap.weights,
                             lap.diagonal, sc.pinning, vmap_method="sequential")
