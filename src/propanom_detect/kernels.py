"""Numba kernels: lagged moment sums for fitting, Mahalanobis distances for scoring.

One distance routine, :func:`window_distance`, serves batch scoring and the live stream,
so the two give bit-identical distances. No fast-math: the floating-point operation order is
fixed by the source.
"""

from __future__ import annotations

import numpy as np
from numba import njit, prange


@njit(cache=True)
def window_distance(x, i, p, a, stride, mu_a, chol_a, diff):  # pragma: no cover - numba
    """M-distance of channel ``p`` of trial ``i`` over the window starting at ``a``.

    ``x`` is ``(C, P, n)`` normalized data, ``mu_a`` ``(P, m)`` and ``chol_a`` ``(P, m, m)``
    the window's mean and upper Cholesky factor U (``Sigma + theta^2 I = U^T U``); ``diff`` is
    scratch of length m. Returns ``||U^-T (x - mu)||``, by forward substitution (column
    oriented so the inner loop is a contiguous axpy). NaN in the window gives NaN.
    """
    m = mu_a.shape[1]
    for k in range(m):
        diff[k] = x[i, p, a + k * stride] - mu_a[p, k]
    d2 = 0.0
    for c in range(m):
        y = diff[c] / chol_a[p, c, c]
        d2 += y * y
        for r in range(c + 1, m):
            diff[r] -= chol_a[p, c, r] * y
    return np.sqrt(d2)


@njit(parallel=True, cache=True)
def window_distances(x, mu, chol, stride, out):  # pragma: no cover - numba
    """Per-channel distances of every window start for a chunk of trials.

    ``x (C, P, n)``, ``mu (S, P, m)``, ``chol (S, P, m, m)``, ``out (C, P, S)``. Parallel over
    window starts, so each start's factors are loaded once per chunk of trials.
    """
    n_trials, n_channels, _ = x.shape
    n_starts, _, m = mu.shape
    for a in prange(n_starts):
        diff = np.empty(m)
        mu_a = mu[a]
        chol_a = chol[a]
        for i in range(n_trials):
            for p in range(n_channels):
                out[i, p, a] = window_distance(x, i, p, a, stride, mu_a, chol_a, diff)


@njit(cache=True)
def stream_window(x, a, stride, mu_a, chol_a, out):  # pragma: no cover - numba
    """Per-channel distances of one window (the live stream's step); ``x`` is ``(1, P, n)``."""
    m = mu_a.shape[1]
    diff = np.empty(m)
    for p in range(x.shape[1]):
        out[p] = window_distance(x, 0, p, a, stride, mu_a, chol_a, diff)


@njit(parallel=True, cache=True)
def lagged_sums(xc, fold, n_folds, stride, m):  # pragma: no cover - numba
    """Per-fold sums of x and of lagged products x[t] x[t + l s], for l = 0..m-1.

    ``xc (N, P, n)`` (centered), ``fold (N,)`` in 0..n_folds-1. Returns ``R (n_folds, P, n, m)``
    (zero where t + l s >= n) and ``S (n_folds, P, n)``. A window's covariance is assembled
    from these (``Sigma[j, k] = R[a + min(j, k) s, |j - k|]``), and a fold's complement is the
    total minus the fold: the cross-fitted moments cost no refit.
    """
    n_trials, n_channels, n = xc.shape
    R = np.zeros((n_folds, n_channels, n, m))
    S = np.zeros((n_folds, n_channels, n))
    for p in prange(n_channels):
        for i in range(n_trials):
            k = fold[i]
            for t in range(n):
                v = xc[i, p, t]
                S[k, p, t] += v
                for lag in range(m):
                    u = t + lag * stride
                    if u >= n:
                        break
                    R[k, p, t, lag] += v * xc[i, p, u]
    return R, S
