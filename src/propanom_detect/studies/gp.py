"""Gaussian-process validation data of the paper's Table A.2 (Fig. 5 and Fig. A.2).

Single-output zero-mean GPs on ``t`` in [0, 1]:

- ``k_nom(t, t') = 0.3 + 0.4 t t' + 3 (t t')^2 + t t'^2 + t' t^2``
- ``W_[a,b](t, t') = relu(1 - |2t - (a+b)| / (b-a)) relu(1 - |2t' - (a+b)| / (b-a))``
- ``k_anom(t, t') = k_nom(t, t') + 0.3 W_[a,b](t, t') exp(-2 sin^2(10 pi |t - t'|))``

**Positive semidefiniteness.** ``k_nom = phi(t)^T A phi(t')`` with ``phi = (1, t, t^2)`` and
``A = [[0.3, 0, 0], [0, 0.4, 1], [0, 1, 3]]``; A is positive definite (its lower block has
determinant 1.2 - 1 = 0.2), so ``k_nom`` is PSD *of rank 3*. On a grid of n points its Gram
matrix therefore has 3 positive eigenvalues and n - 3 that are zero in exact arithmetic and
come out as roundoff of either sign (about 1e-15 relative): Cholesky fails and the matrix is
"not PSD" numerically. We check the eigenvalues (:func:`psd_check`), and sample through the
eigendecomposition with every eigenvalue below ``n * eps * max eigenvalue`` clipped to zero (no
jitter: jitter would add white noise outside the rank-3 subspace and change the data). The
nominal samples are thus exactly quadratics in t. ``k_anom`` adds a PSD term (a rank-one window
times a periodic kernel) and is sampled the same way.

The anomaly is present exactly where ``W > 0``, i.e. ``a < t < b``: the truth labels.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np


def grid(n_points: int = 200) -> np.ndarray:
    """``n_points`` equally spaced times on [0, 1]."""
    return np.linspace(0.0, 1.0, n_points)


def k_nom(t: np.ndarray, s: np.ndarray) -> np.ndarray:
    """Nominal kernel of Table A.2, on all pairs of ``t`` and ``s``."""
    tt, ss = np.meshgrid(t, s, indexing="ij")
    return 0.3 + 0.4 * tt * ss + 3.0 * (tt * ss) ** 2 + tt * ss**2 + ss * tt**2


def window(t: np.ndarray, a: float, b: float) -> np.ndarray:
    """The triangular window ``relu(1 - |2t - (a+b)| / (b-a))`` (one factor of W)."""
    return np.maximum(1.0 - np.abs(2.0 * t - (a + b)) / (b - a), 0.0)


def k_anom(t: np.ndarray, s: np.ndarray, a: float, b: float) -> np.ndarray:
    """Anomaly kernel of Table A.2: nominal plus a windowed periodic term."""
    tt, ss = np.meshgrid(t, s, indexing="ij")
    periodic = np.exp(-2.0 * np.sin(10.0 * np.pi * np.abs(tt - ss)) ** 2)
    return k_nom(t, s) + 0.3 * np.outer(window(t, a, b), window(s, a, b)) * periodic


@dataclass(frozen=True)
class PSDCheck:
    """Eigenvalue summary of a Gram matrix."""

    min_eigenvalue: float
    max_eigenvalue: float
    n_negative: int
    n_clipped: int  # eigenvalues set to zero (below tolerance, either sign)
    rank: int


def _eig_clipped(gram: np.ndarray) -> tuple[np.ndarray, np.ndarray, PSDCheck]:
    vals, vecs = np.linalg.eigh(gram)
    tol = gram.shape[0] * np.finfo(float).eps * vals.max()
    keep = vals > tol
    check = PSDCheck(
        float(vals.min()),
        float(vals.max()),
        int((vals < 0).sum()),
        int((~keep).sum()),
        int(keep.sum()),
    )
    return np.where(keep, vals, 0.0), vecs, check


def psd_check(gram: np.ndarray) -> PSDCheck:
    """Eigenvalues of ``gram``: how many are negative, how many get clipped, the rank."""
    return _eig_clipped(gram)[2]


def sample(gram: np.ndarray, n_samples: int, rng: np.random.Generator) -> np.ndarray:
    """``(n_samples, n)`` draws from N(0, gram), clipping roundoff eigenvalues to zero."""
    vals, vecs, _ = _eig_clipped(gram)
    z = rng.standard_normal((n_samples, len(vals)))
    return (z * np.sqrt(vals)) @ vecs.T


@dataclass
class GPAnomalies:
    """Anomaly trials with their windows."""

    y: np.ndarray  # (M, n)
    a: np.ndarray  # (M,) window start (time units)
    b: np.ndarray  # (M,) window end
    truth: np.ndarray  # (M, n) bool: a < t < b


def nominal_trials(n_trials: int, t: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """``(n_trials, n)`` nominal GP draws."""
    return sample(k_nom(t, t), n_trials, rng)


def anomaly_trials(
    t: np.ndarray,
    windows: Sequence[tuple[float, float]],
    rng: np.random.Generator,
) -> GPAnomalies:
    """One anomaly draw per ``(a, b)`` window."""
    ys, a_s, b_s = [], [], []
    for a, b in windows:
        ys.append(sample(k_anom(t, t, a, b), 1, rng)[0])
        a_s.append(a)
        b_s.append(b)
    a_arr, b_arr = np.array(a_s), np.array(b_s)
    truth = (t[None, :] > a_arr[:, None]) & (t[None, :] < b_arr[:, None])
    return GPAnomalies(np.array(ys), a_arr, b_arr, truth)


def random_windows(
    n_trials: int, duration: float, rng: np.random.Generator, margin: float = 0.05
) -> list[tuple[float, float]]:
    """``n_trials`` windows of the given duration, centers uniform inside [margin, 1-margin]."""
    lo, hi = margin + duration / 2, 1.0 - margin - duration / 2
    centers = rng.uniform(lo, hi, size=n_trials)
    return [(c - duration / 2, c + duration / 2) for c in centers]


def detected_interval(detected: np.ndarray, truth: np.ndarray) -> tuple[int, int] | None:
    """The run of consecutive detections overlapping the truth most: ``(first, last)``."""
    runs = []
    start = None
    for i, d in enumerate(np.append(detected, False)):
        if d and start is None:
            start = i
        elif not d and start is not None:
            runs.append((start, i - 1))
            start = None
    if not runs:
        return None
    overlap = [truth[s : e + 1].sum() for s, e in runs]
    best = int(np.argmax(overlap))
    return runs[best] if overlap[best] > 0 else None


def localization_error(detected: np.ndarray, truth: np.ndarray) -> tuple[float, float]:
    """Mean |start error| and |end error| in samples over trials (rows).

    The predicted interval is :func:`detected_interval`; a trial with no overlapping
    detection counts the truth duration as both errors.
    """
    starts, ends = [], []
    for det_row, truth_row in zip(detected, truth, strict=True):
        idx = np.flatnonzero(truth_row)
        found = detected_interval(det_row, truth_row)
        if found is None:
            starts.append(len(idx))
            ends.append(len(idx))
        else:
            starts.append(abs(found[0] - idx[0]))
            ends.append(abs(found[1] - idx[-1]))
    return float(np.mean(starts)), float(np.mean(ends))
