"""Window means, covariances and their Cholesky factors from lagged moment sums."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from propanom_detect.kernels import lagged_sums, window_distances, window_moments_kernel
from propanom_detect.windows import WindowSpec
from propanom_sim.batch.parallel import TaskPool, preload

preload(__name__)  # fold_sums and score_fold run as tasks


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

    ``folds[k] (N_k, P, n)``: the trials of fold k (all trials for in-sample), in trial order,
    centered on the per-sample nominal mean ``center (P, n)``; ``blocks[k]``: the same
    trials in blocks of about 64 in the scoring kernel's layout ``(P, n, C)``.
    """

    folds: list[np.ndarray]
    center: np.ndarray
    n_folds: int
    blocks: list[list[np.ndarray]]

    @property
    def n_trials(self) -> int:
        """Nominal trials in all folds."""
        return sum(len(f) for f in self.folds)

    @classmethod
    def build(cls, xn: np.ndarray, n_folds: int, block: int = 64) -> NominalSet:
        """From normalized nominal trials ``xn (N, P, n)``."""
        center = xn.mean(axis=0)
        # Where every trial holds the same value (a channel without dispersion there), the
        # mean can be off by rounding; the exact value makes a matching input score d = 0.
        # Data with any dispersion at a sample keep the computed mean (same bytes as before).
        same = (xn == xn[:1]).all(axis=0)
        if same.any():
            center = np.where(same, xn[0], center)
        fold = fold_assignment(xn.shape[0], n_folds)
        folds, blocks = [], []
        for k in range(max(n_folds, 1)):
            idx = np.flatnonzero(fold == k)
            xk = xn[idx]
            folds.append(np.ascontiguousarray(xk - center))
            xt = xk.transpose(1, 2, 0)  # (P, n, N_k)
            blocks.append(
                [
                    np.ascontiguousarray(xt[:, :, lo : lo + block])
                    for lo in range(0, len(idx), block)
                ]
            )
        return cls(folds, center, n_folds, blocks)


def fold_sums(xc: np.ndarray, spec: WindowSpec) -> tuple[np.ndarray, np.ndarray]:
    """Lagged-product and plain sums ``(P, m, n)``, ``(P, n)`` of one fold's centered trials.

    A task of the fit: summed in trial order within the fold, so the sums are the same bytes
    wherever the task runs.
    """
    lag, sums = lagged_sums(xc, np.zeros(len(xc), dtype=np.int64), 1, spec.stride, spec.points)
    return lag[0], sums[0]


def score_fold(
    blocks: list[np.ndarray],
    lag_sums: np.ndarray,
    sums: np.ndarray,
    count: int,
    center: np.ndarray,
    spec: WindowSpec,
    theta: float,
) -> np.ndarray:
    """Distances ``(P, S, N_k)`` of one fold's trials under the moments of the given sums.

    A task of the fit: the moments are rebuilt from the (small) sums where the task runs
    rather than shipped (they are ``m`` times larger).
    """
    mu, chol = window_moments(lag_sums, sums, count, center, spec, theta)
    if not blocks:
        return np.empty((center.shape[0], mu.shape[0], 0))
    return np.concatenate([score_block(xb, mu, chol, spec) for xb in blocks], axis=-1)


def fit_window(
    nominal: NominalSet, spec: WindowSpec, theta: float, pool: TaskPool | None = None
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Fit one window size on a prepared nominal set.

    Returns the final mean and factor (fitted on all trials) and the per-channel distances
    ``(P, S, N)`` of every nominal trial (in fold order: the trials of fold 0, then fold 1 ...)
    that the cutoffs are taken from: in-sample when ``n_folds = 0``, otherwise each trial
    scored by the moments fitted without its fold (the fold's sums subtracted from the total:
    downdating, not refitting). The per-fold sums and scores are tasks of ``pool`` (default:
    this process), combined here in fold order: the result does not depend on the pool.
    """
    pool = TaskPool() if pool is None else pool
    with pool:
        return _fit_window(nominal, spec, theta, pool)


def _fit_window(nominal: NominalSet, spec: WindowSpec, theta: float, pool: TaskPool):
    center, n_folds, n_trials = nominal.center, nominal.n_folds, nominal.n_trials
    # Task keys name the work (a lost worker's tasks are reported by key).
    sums_key = [f"window {spec.size} fold {k} sums" for k in range(len(nominal.folds))]
    parts = dict(
        pool.map(fold_sums, {sums_key[k]: (xc, spec) for k, xc in enumerate(nominal.folds)})
    )
    lag_sums = np.stack([parts[key][0] for key in sums_key])
    sums = np.stack([parts[key][1] for key in sums_key])
    total_lag, total = lag_sums.sum(axis=0), sums.sum(axis=0)
    mu, chol = window_moments(total_lag, total, n_trials, center, spec, theta)
    if n_folds == 0:
        args = [(nominal.blocks[0], total_lag, total, n_trials, center, spec, theta)]
    else:
        args = [
            (
                blocks,
                total_lag - lag_sums[k],
                total - sums[k],
                n_trials - len(nominal.folds[k]),
                center,
                spec,
                theta,
            )
            for k, blocks in enumerate(nominal.blocks)
        ]
    # Columns in fold order, not trial order: the cutoff quantiles do not depend on the order.
    score_key = [f"window {spec.size} fold {k} scores" for k in range(len(args))]
    scores = dict(pool.map(score_fold, dict(zip(score_key, args, strict=True))))
    dist = np.concatenate([scores[key] for key in score_key], axis=-1)
    return mu, chol, dist
