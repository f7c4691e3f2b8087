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

__all__ = ["lambda_min_sym", "lambda_min_sym_of", "directed_weights", "MAX_STEPS", "RTOL"]

# Lanczos steps at most, and the relative accuracy (r + allowance) / theta to stop at.
MAX_STEPS = 300
RTOL = 1e-6
# Steps between convergence checks (each check solves the small tridiagonal problem).
_CHECK_EVERY = 10


def _products(neighbours, weights, diagonal, pinning, directed, p=None):
    """v -> (P H + H^T P) v for one graph held as padded in-neighbour lists
    (P = diag(p), P = I when p is None: H + H^T)."""
    n = diagonal.shape[0]
    flat = neighbours.ravel()

    def h(v):
        return (diagonal + pinning) * v - np.sum(weights * v[neighbours], axis=1)

    def ht(v):
        # (H^T v)_j = (L_jj + k_j) v_j - sum_{i: j in N(i)} w_ij v_i
        return (diagonal + pinning) * v - np.bincount(flat, weights=(weights * v[:, None]).ravel(),
                                                      minlength=n)

    if directed:
        if p is None:
            return lambda v: h(v) + ht(v)
        return lambda v: p * h(v) + ht(p * v)
    return lambda v: 2.0 * h(v)


def directed_weights(neighbours, weights, diagonal, pinning):
    """p with H^T p = 1 (a sparse LU solve, scipy): P = diag(p) weighs a directed
    graph's condition (see `mechanisms._baseline.spectral_gain`)."""
    import scipy.sparse as sp
    from scipy.sparse.linalg import spsolve

    n = diagonal.shape[0]
    rows = np.repeat(np.arange(n), neighbours.shape[1])
    h = sp.csr_matrix((-np.asarray(weights, np.float64).ravel(), (rows, np.asarray(neighbours).ravel())),
                      shape=(n, n)) + sp.diags([np.asarray(diagonal, np.float64) + pinning], [0])
    return np.asarray(spsolve(h.T.tocsc(), np.ones(n)))


def lambda_min_sym(neighbours, weights, diagonal, pinning, directed=False, *, p=None,
                   max_steps=MAX_STEPS, rtol=RTOL, seed=0):
    """A lower-bound estimate of lambda_min(H + H^T) for one graph (numpy arrays,
    neighbours (N, D), weights (N, D), diagonal (N,), pinning (N,)); NaN when the
    iteration did not reach `rtol`. It may be negative (a directed graph). With
    `p` (directed only): lambda_min(P H + H^T P), P = diag(p). See the module
    docstring for what is guaranteed."""
    neighbours = np.asarray(neighbours)
    weights = np.asarray(weights, np.float64)
    diagonal = np.asarray(diagonal, np.float64)
    pinning = np.asarray(pinning, np.float64)
    n = diagonal.shape[0]
    apply = _products(neighbours, weights, diagonal, pinning, directed, p)
    # Gershgorin: lambda_max(H + H^T) <= max_i 2 (L_ii + k_i) + column sums for a
    # directed graph; only its size matters here (the rounding allowance).
    scale = 4.0 * float(np.max(diagonal + pinning)) + 1e-300
    if directed:
        scale += 2.0 * float(np.max(np.bincount(neighbours.ravel(), weights=weights.ravel(),
                                                minlength=n)))
        if p is not None:
            scale *= float(np.max(np.abs(p)))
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
    """(lambda, p_max) of an edge-list scenario, traceable under jit and vmap (one
    graph; batches map over it): undirected, lambda = `lambda_min_sym` of H + H^T and
    p_max = 1; directed, lambda = lambda_min(P H + H^T P) with H^T p = 1 and p_max =
    max p (the weighted condition of `spectral_gain`). lambda is NaN where the
    estimate is not a positive number (or p is not positive). The work runs on the
    host (`jax.pure_callback`), in float64; lambda is rounded towards zero and p_max
    away from it in the scenario's dtype, so that the gain stays on the large side."""
    import jax

    lap = sc.laplacian
    dtype = np.dtype(sc.dtype)
    directed = lap.directed

    def host(neighbours, weights, diagonal, pinning):
        p = directed_weights(neighbours, weights, diagonal, pinning) if directed else None
        if p is not None and not np.all(p > 0):
            return np.asarray([np.nan, np.nan], dtype)
        value = lambda_min_sym(neighbours, weights, diagonal, pinning, directed, p=p)
        p_max = 1.0 if p is None else float(np.max(p))
        if not value > 0:
            return np.asarray([np.nan, p_max], dtype)
        rounded, p_rounded = dtype.type(value), dtype.type(p_max)
        if rounded > value:
            rounded = np.nextafter(rounded, dtype.type(0))
        if p_rounded < p_max:
            p_rounded = np.nextafter(p_rounded, dtype.type(np.inf))
        return np.asarray([rounded, p_rounded], dtype)

    out = jax.pure_callback(host, jax.ShapeDtypeStruct((2,), dtype), lap.neighbours, lap.weights,
                            lap.diagonal, sc.pinning, vmap_method="sequential")
    return out[0], out[1]
