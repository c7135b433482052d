"""Window means, covariances and their Cholesky factors from lagged moment sums."""

from __future__ import annotations

import numpy as np

from propanom_detect.kernels import lagged_sums, window_distances
from propanom_detect.windows import WindowSpec


def fold_assignment(n_trials: int, n_folds: int) -> np.ndarray:
    """Fold of each nominal trial: trial ``i`` goes to fold ``i % n_folds`` (0 = in-sample).

    Deterministic and independent of the data, so a refit reproduces the same cutoffs. With
    ``n_folds = 0`` every trial is in fold 0 (one fold, used in-sample).
    """
    if n_folds == 0:
        return np.zeros(n_trials, dtype=np.int64)
    return np.arange(n_trials, dtype=np.int64) % n_folds


def window_moments(
    lag_sums: np.ndarray,
    sums: np.ndarray,
    count: int,
    center: np.ndarray,
    spec: WindowSpec,
    theta: float,
) -> tuple[np.ndarray, np.ndarray]:
    """Mean and upper Cholesky factor of ``Sigma + theta^2 I`` for every window start.

    Parameters
    ----------
    lag_sums, sums
        ``(P, n, m)`` and ``(P, n)``: sums over the trials used of ``xc[t] xc[t + l s]`` and
        ``xc[t]``, where ``xc = x - center``.
    count
        Number of trials summed (at least 2: the covariance is unbiased, ddof = 1).
    center
        ``(P, n)``: the per-sample values the data were centered on.

    Returns
    -------
    mu
        ``(S, P, m)`` window means.
    chol
        ``(S, P, m, m)`` upper factors U with ``U^T U = Sigma + theta^2 I``.
    """
    n_channels, n, _ = lag_sums.shape
    m, s = spec.points, spec.stride
    starts = np.arange(spec.n_starts(n))
    j = np.arange(m)
    delta = sums / count  # mean of xc over the trials used, (P, n)
    t_idx = starts[:, None] + j[None, :] * s  # (S, m)
    mu = (center + delta)[:, t_idx].transpose(1, 0, 2)  # (S, P, m)
    row_t = starts[:, None, None] + np.minimum(j[:, None], j[None, :])[None] * s  # (S, m, m)
    lag = np.abs(j[:, None] - j[None, :])  # (m, m)
    raw = lag_sums[:, row_t, lag]  # (P, S, m, m)
    dm = delta[:, t_idx]  # (P, S, m)
    sigma = (raw - count * dm[..., :, None] * dm[..., None, :]) / (count - 1)
    sigma = sigma.transpose(1, 0, 2, 3)
    sigma[..., j, j] += theta**2
    lower = np.linalg.cholesky(sigma)
    chol = np.ascontiguousarray(np.swapaxes(lower, -1, -2))
    return np.ascontiguousarray(mu), chol


def score_windows(
    x: np.ndarray, mu: np.ndarray, chol: np.ndarray, spec: WindowSpec
) -> np.ndarray:
    """Per-channel M-distances ``(C, P, S)`` of normalized trials ``x (C, P, n)``."""
    out = np.empty((x.shape[0], x.shape[1], mu.shape[0]))
    window_distances(x, mu, chol, spec.stride, out)
    return out


def fit_window(
    xn: np.ndarray,
    spec: WindowSpec,
    theta: float,
    n_folds: int,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Fit one window size on normalized nominal trials ``xn (N, P, n)``.

    Returns the final mean and factor (fitted on all trials) and the per-channel distances
    ``(N, P, S)`` of every nominal trial that the cutoffs are taken from: in-sample when
    ``n_folds = 0``, otherwise each trial scored by the moments fitted without its fold (the
    fold's sums subtracted from the total: downdating, not refitting).
    """
    n_trials = xn.shape[0]
    center = xn.mean(axis=0)
    xc = np.ascontiguousarray(xn - center)
    fold = fold_assignment(n_trials, n_folds)
    n_sets = max(n_folds, 1)
    lag_sums, sums = lagged_sums(xc, fold, n_sets, spec.stride, spec.points)
    total_lag, total = lag_sums.sum(axis=0), sums.sum(axis=0)
    mu, chol = window_moments(total_lag, total, n_trials, center, spec, theta)
    if n_folds == 0:
        return mu, chol, score_windows(xn, mu, chol, spec)
    dist = np.empty((n_trials, xn.shape[1], mu.shape[0]))
    for k in range(n_folds):
        held = fold == k
        mu_k, chol_k = window_moments(
            total_lag - lag_sums[k], total - sums[k], int(n_trials - held.sum()), center, spec, theta
        )
        dist[held] = score_windows(np.ascontiguousarray(xn[held]), mu_k, chol_k, spec)
    return mu, chol, dist
