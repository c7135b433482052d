"""Numba kernels: lagged moment sums for fitting, Mahalanobis distances for scoring.

One distance routine, :func:`window_distance`, serves batch scoring and the live stream,
so the two give bit-identical distances. No fast-math: the floating-point operation order is
fixed by the source.
"""

from __future__ import annotations

import numpy as np
from numba import njit, prange


@njit(cache=True)
def window_block(x, p, a, stride, mu_a, chol_a, diff, d2, out):  # pragma: no cover - numba
    """M-distances of channel ``p`` over the window starting at ``a``, for a block of trials.

    ``x`` is ``(P, n, C)`` normalized data (trials innermost, so every loop below runs over
    contiguous trials and vectorizes); ``mu_a`` ``(P, m)`` and ``chol_a`` ``(P, m, m)`` are the
    window's mean and upper Cholesky factor U (``Sigma + theta^2 I = U^T U``); ``diff (m, C)``
    and ``d2 (C,)`` are scratch. Writes ``||U^-T (x - mu)||`` into ``out (C,)``.

    Forward substitution, blocked by 4 columns: each row below a block is updated once with
    the block's 4 solved rows (fewer loads and stores of the scratch than one column at a
    time). NaN anywhere in the window gives NaN.
    """
    m = mu_a.shape[1]
    n_trials = x.shape[2]
    for k in range(m):
        mk = mu_a[p, k]
        t = a + k * stride
        for i in range(n_trials):
            diff[k, i] = x[p, t, i] - mk
    for i in range(n_trials):
        d2[i] = 0.0
    c = 0
    while c < m:
        nb = min(4, m - c)
        # Solve the block's rows c .. c+nb-1 (already updated by all earlier blocks).
        for q in range(nb):
            cq = c + q
            for qq in range(q):
                u = chol_a[p, c + qq, cq]
                for i in range(n_trials):
                    diff[cq, i] -= u * diff[c + qq, i]
            ucc = chol_a[p, cq, cq]
            for i in range(n_trials):
                y = diff[cq, i] / ucc
                diff[cq, i] = y
                d2[i] += y * y
        # Update the rows below the block.
        if nb == 4:
            for r in range(c + 4, m):
                a0 = chol_a[p, c, r]
                a1 = chol_a[p, c + 1, r]
                a2 = chol_a[p, c + 2, r]
                a3 = chol_a[p, c + 3, r]
                for i in range(n_trials):
                    diff[r, i] -= (a0 * diff[c, i] + a1 * diff[c + 1, i]) + (
                        a2 * diff[c + 2, i] + a3 * diff[c + 3, i]
                    )
        else:
            for r in range(c + nb, m):
                for qq in range(nb):
                    u = chol_a[p, c + qq, r]
                    for i in range(n_trials):
                        diff[r, i] -= u * diff[c + qq, i]
        c += nb
    for i in range(n_trials):
        out[i] = np.sqrt(d2[i])


@njit(parallel=True, cache=True)
def window_distances(x, mu, chol, stride, out):  # pragma: no cover - numba
    """Per-channel distances of every window start for a block of trials.

    ``x (P, n, C)``, ``mu (S, P, m)``, ``chol (S, P, m, m)``, ``out (P, S, C)``. Parallel over
    window starts, so each start's factors are loaded once per block of trials.
    """
    n_channels, _, n_trials = x.shape
    n_starts, _, m = mu.shape
    for a in prange(n_starts):
        diff = np.empty((m, n_trials))
        d2 = np.empty(n_trials)
        mu_a = mu[a]
        chol_a = chol[a]
        for p in range(n_channels):
            window_block(x, p, a, stride, mu_a, chol_a, diff, d2, out[p, a])


@njit(cache=True)
def stream_window(x, a, stride, mu_a, chol_a, out):  # pragma: no cover - numba
    """Per-channel distances ``out (P,)`` of one window of one trial; ``x`` is ``(P, n, 1)``.

    The live stream's step: the same arithmetic as :func:`window_distances`, so the stream's
    distances are bit-identical to the batch ones.
    """
    m = mu_a.shape[1]
    diff = np.empty((m, 1))
    d2 = np.empty(1)
    res = np.empty(1)
    for p in range(x.shape[0]):
        window_block(x, p, a, stride, mu_a, chol_a, diff, d2, res)
        out[p] = res[0]


@njit(parallel=True, cache=True)
def lagged_sums(xc, fold, n_folds, stride, m):  # pragma: no cover - numba
    """Per-fold sums of x and of lagged products x[t] x[t + l s], for l = 0..m-1.

    ``xc (N, P, n)`` (centered), ``fold (N,)`` in 0..n_folds-1. Returns ``R (n_folds, P, m, n)``
    (lag-major; zero where t + l s >= n) and ``S (n_folds, P, n)``. A window's covariance is
    assembled from these (``Sigma[j, k] = R[|j - k|, a + min(j, k) s]``), and a fold's
    complement is the total minus the fold: the cross-fitted moments cost no refit.
    """
    n_trials, n_channels, n = xc.shape
    R = np.zeros((n_folds, n_channels, m, n))
    S = np.zeros((n_folds, n_channels, n))
    for p in prange(n_channels):
        for i in range(n_trials):
            k = fold[i]
            for t in range(n):
                S[k, p, t] += xc[i, p, t]
            for lag in range(m):
                off = lag * stride
                for t in range(n - off):
                    R[k, p, lag, t] += xc[i, p, t] * xc[i, p, t + off]
    return R, S


@njit(parallel=True, cache=True)
def window_moments_kernel(
    lag_sums, sums, count, center, stride, theta, mu, chol
):  # pragma: no cover - numba
    """Window means and upper Cholesky factors from lagged sums (see ``fitting``).

    ``lag_sums (P, m, n)``, ``sums (P, n)``, ``center (P, n)``; writes ``mu (S, P, m)`` and
    ``chol (S, P, m, m)`` (upper factor U of ``Sigma + theta^2 I``, zeros below the diagonal).
    The factorization runs on all window starts of a channel at once, starts innermost, so
    every step is a vector operation. Returns the number of matrices that were not positive
    definite (their factor holds NaN).
    """
    n_channels = lag_sums.shape[0]
    n_starts, _, m = mu.shape
    bad = np.zeros(n_channels, dtype=np.int64)
    for p in prange(n_channels):
        dm = np.empty((m, n_starts))
        u = np.empty((m, m, n_starts))
        acc = np.empty(n_starts)
        for j in range(m):
            for a in range(n_starts):
                t = a + j * stride
                dm[j, a] = sums[p, t] / count
                mu[a, p, j] = center[p, t] + dm[j, a]
        for j in range(m):
            # Row j of U: covariance row j, minus the rows above, over the diagonal.
            for k in range(j, m):
                for a in range(n_starts):
                    acc[a] = (lag_sums[p, k - j, a + j * stride] - count * dm[j, a] * dm[k, a]) / (
                        count - 1
                    )
                if k == j:
                    for a in range(n_starts):
                        acc[a] += theta * theta
                for q in range(j):
                    for a in range(n_starts):
                        acc[a] -= u[q, j, a] * u[q, k, a]
                if k == j:
                    for a in range(n_starts):
                        if acc[a] > 0.0:
                            u[j, j, a] = np.sqrt(acc[a])
                        else:
                            u[j, j, a] = np.nan
                            bad[p] += 1
                else:
                    for a in range(n_starts):
                        u[j, k, a] = acc[a] / u[j, j, a]
        for a in range(n_starts):
            for j in range(m):
                for k in range(m):
                    chol[a, p, j, k] = u[j, k, a] if k >= j else 0.0
    return bad.sum()
