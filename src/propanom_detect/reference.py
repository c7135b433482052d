"""A direct, loop-by-loop numpy implementation of the detector's definition.

Slow on purpose and written for reading: it is the yardstick the tests compare the fast
detector with, and the baseline the bench measures the speedup against. One window start and
channel at a time, ``np.cov`` and ``np.linalg.solve``, one sample at a time for Eqs. 3-4.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np


def normalize(nominal: np.ndarray, *others: np.ndarray) -> list[np.ndarray]:
    """Normalize every array by the nominal per-channel mean and std over trials and time."""
    mean = nominal.mean(axis=(0, 1))
    std = nominal.std(axis=(0, 1))
    return [(a - mean) / std for a in (nominal, *others)]


def window_distances(
    train: np.ndarray,
    score: np.ndarray,
    size: int,
    stride: int,
    theta: float,
    starts: np.ndarray | None = None,
) -> np.ndarray:
    """Per-channel distances ``(M, P, S)`` of ``score`` under moments fitted on ``train``.

    Both normalized, ``(N, n, P)`` and ``(M, n, P)``. ``starts`` restricts the window
    starts computed (the bench times a subset); the others are left NaN.
    """
    _, n, n_channels = train.shape
    m = size // stride
    span = (m - 1) * stride
    n_starts = n - span
    out = np.full((score.shape[0], n_channels, n_starts), np.nan)
    for a in range(n_starts) if starts is None else starts:
        idx = a + stride * np.arange(m)
        for p in range(n_channels):
            window = train[:, idx, p]  # (N, m)
            mu = window.mean(axis=0)
            sigma = np.atleast_2d(np.cov(window, rowvar=False, ddof=1))
            a_mat = sigma + theta**2 * np.eye(m)
            diff = score[:, idx, p] - mu  # (M, m)
            sol = np.linalg.solve(a_mat, diff.T).T
            out[:, p, a] = np.sqrt(np.sum(diff * sol, axis=1))
    return out


def cross_fitted_distances(
    nominal: np.ndarray, size: int, stride: int, theta: float, folds: int
) -> np.ndarray:
    """Nominal distances with each fold scored by an explicit refit on the other folds."""
    n_trials = nominal.shape[0]
    fold = np.arange(n_trials) % folds
    out = None
    for k in range(folds):
        d = window_distances(nominal[fold != k], nominal[fold == k], size, stride, theta)
        if out is None:
            out = np.empty((n_trials, *d.shape[1:]))
        out[fold == k] = d
    assert out is not None
    return out


def per_sample(window_fraction: np.ndarray, span: int, n: int) -> np.ndarray:
    """``F_FB`` per sample ``(M, n)`` from window fractions ``(M, S)``, one sample at a time."""
    n_starts = n - span
    out = np.full((window_fraction.shape[0], n), np.nan)
    for t in range(n):
        sides = []
        if t - span >= 0:
            sides.append(window_fraction[:, t - span])  # backward: the window ending at t
        if t < n_starts:
            sides.append(window_fraction[:, t])  # forward: the window starting at t
        if sides:
            out[:, t] = np.min(np.stack(sides), axis=0)
    return out


def detect(
    nominal: np.ndarray,
    x: np.ndarray,
    windows: Sequence[int] = (1, 20, 100),
    strides: Sequence[int] = (1, 1, 5),
    theta: float = 1e-4,
    p_star: float = 0.99,
    folds: int = 0,
) -> dict[str, object]:
    """Everything the definition specifies, for ``x (M, n, P)`` against ``nominal (N, n, P)``.

    Returns a dict with lists per window size (``cutoff (S,)``, ``cutoff_channel (P, S)``,
    ``distance (M, S)``, ``fraction (M, S)``, ``fb (M, n)``, ``fb_channel (M, P, n)``) and
    ``overall (M, n)``, ``per_channel (M, P, n)``.
    """
    zn, zx = normalize(nominal, x)
    n = nominal.shape[1]
    res: dict[str, list] = {
        k: [] for k in ("cutoff", "cutoff_channel", "distance", "fraction", "fb", "fb_channel")
    }
    for size, stride in zip(windows, strides, strict=True):
        span = (size // stride - 1) * stride
        if folds == 0:
            d_nom = window_distances(zn, zn, size, stride, theta)
        else:
            d_nom = cross_fitted_distances(zn, size, stride, theta, folds)
        cutoff = np.quantile(d_nom.max(axis=1), p_star, axis=0)
        cutoff_channel = np.quantile(d_nom, p_star, axis=0)
        dx = window_distances(zn, zx, size, stride, theta)
        frac = dx.max(axis=1) / cutoff
        frac_c = dx / cutoff_channel
        res["cutoff"].append(cutoff)
        res["cutoff_channel"].append(cutoff_channel)
        res["distance"].append(dx.max(axis=1))
        res["fraction"].append(frac)
        res["fb"].append(per_sample(frac, span, n))
        res["fb_channel"].append(
            np.stack([per_sample(frac_c[:, p], span, n) for p in range(x.shape[2])], axis=1)
        )
    fb = np.stack(res["fb"], axis=1)
    fbc = np.stack(res["fb_channel"], axis=2)
    out: dict[str, object] = dict(res)
    out["overall"] = _nanmax(fb, 1)
    out["per_channel"] = _nanmax(fbc, 2)
    return out


def _nanmax(a: np.ndarray, axis: int) -> np.ndarray:
    """Max ignoring NaN (a window size that does not fit at a sample); NaN if all are."""
    filled = np.where(np.isnan(a), -np.inf, a)
    out = filled.max(axis=axis)
    return np.where(np.isneginf(out), np.nan, out)
