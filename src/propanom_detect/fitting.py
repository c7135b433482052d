"""Window means, covariances and their Cholesky factors from lagged moment sums."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from propanom_detect.kernels import lagged_sums, window_distances, window_moments_kernel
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
        ``(P, m, n)`` and ``(P, n)``: sums over the trials used of ``xc[t] xc[t + l s]`` and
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
    n_channels, _, n = lag_sums.shape
    m = spec.points
    n_starts = spec.n_starts(n)
    mu = np.empty((n_starts, n_channels, m))
    chol = np.empty((n_starts, n_channels, m, m))
    n_bad = window_moments_kernel(
        np.ascontiguousarray(lag_sums),
        np.ascontiguousarray(sums),
        float(count),
        np.ascontiguousarray(center),
        spec.stride,
        float(theta),
        mu,
        chol,
    )
    if n_bad:
        raise np.linalg.LinAlgError(
            f"{n_bad} window covariance(s) of size {spec.size} not positive definite"
        )
    return mu, chol


def score_block(xb: np.ndarray, mu: np.ndarray, chol: np.ndarray, spec: WindowSpec) -> np.ndarray:
    """Per-channel M-distances ``(P, S, C)`` of a block of normalized trials ``xb (P, n, C)``.

    Trials innermost: the kernel's loops run over contiguous trials. Blocks of about 64
    trials keep the kernel's scratch in the L1 cache.
    """
    out = np.empty((xb.shape[0], mu.shape[0], xb.shape[2]))
    window_distances(xb, mu, chol, spec.stride, out)
    return out


def score_windows(
    x: np.ndarray, mu: np.ndarray, chol: np.ndarray, spec: WindowSpec, block: int = 64
) -> np.ndarray:
    """Per-channel M-distances ``(C, P, S)`` of normalized trials ``x (C, P, n)``."""
    n_trials, n_channels, _ = x.shape
    out = np.empty((n_trials, n_channels, mu.shape[0]))
    for lo in range(0, n_trials, block):
        xb = np.ascontiguousarray(x[lo : lo + block].transpose(1, 2, 0))  # (P, n, C)
        out[lo : lo + block] = score_block(xb, mu, chol, spec).transpose(2, 0, 1)
    return out


@dataclass
class NominalSet:
    """Normalized nominal trials prepared once for fitting every window size.

    ``xc (N, P, n)``: trials centered on the per-sample nominal mean ``center (P, n)``;
    ``fold (N,)``: fold of each trial; ``blocks[k]``: the trials of fold k (all trials for
    in-sample) as ``(indices, block (P, n, C))`` in the scoring kernel's layout.
    """

    xc: np.ndarray
    center: np.ndarray
    fold: np.ndarray
    n_folds: int
    blocks: list[list[tuple[np.ndarray, np.ndarray]]]

    @classmethod
    def build(cls, xn: np.ndarray, n_folds: int, block: int = 64) -> NominalSet:
        """From normalized nominal trials ``xn (N, P, n)``."""
        center = xn.mean(axis=0)
        xc = np.ascontiguousarray(xn - center)
        fold = fold_assignment(xn.shape[0], n_folds)
        xt = xn.transpose(1, 2, 0)  # (P, n, N) view
        blocks = []
        for k in range(max(n_folds, 1)):
            idx = np.flatnonzero(fold == k)
            blocks.append(
                [
                    (idx[lo : lo + block], np.ascontiguousarray(xt[:, :, idx[lo : lo + block]]))
                    for lo in range(0, len(idx), block)
                ]
            )
        return cls(xc, center, fold, n_folds, blocks)


def fit_window(
    nominal: NominalSet, spec: WindowSpec, theta: float
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Fit one window size on a prepared nominal set.

    Returns the final mean and factor (fitted on all trials) and the per-channel distances
    ``(P, S, N)`` of every nominal trial (in fold order: the trials of fold 0, then fold 1 ...)
    that the cutoffs are taken from: in-sample when
    ``n_folds = 0``, otherwise each trial scored by the moments fitted without its fold (the
    fold's sums subtracted from the total: downdating, not refitting).
    """
    xc, center, n_folds = nominal.xc, nominal.center, nominal.n_folds
    n_trials, n_channels, _ = xc.shape
    lag_sums, sums = lagged_sums(xc, nominal.fold, max(n_folds, 1), spec.stride, spec.points)
    total_lag, total = lag_sums.sum(axis=0), sums.sum(axis=0)
    mu, chol = window_moments(total_lag, total, n_trials, center, spec, theta)
    # Columns in fold order, not trial order: the cutoff quantiles do not depend on the order,
    # and contiguous writes are cheaper than scattering into trial order.
    dist = np.empty((n_channels, mu.shape[0], n_trials))
    pos = 0
    for k, blocks in enumerate(nominal.blocks):
        if n_folds == 0:
            mu_k, chol_k = mu, chol
        else:
            held = int((nominal.fold == k).sum())
            mu_k, chol_k = window_moments(
                total_lag - lag_sums[k], total - sums[k], n_trials - held, center, spec, theta
            )
        for _, xb in blocks:
            dist[:, :, pos : pos + xb.shape[2]] = score_block(xb, mu_k, chol_k, spec)
            pos += xb.shape[2]
    return mu, chol, dist
