"""Time windows and the forward-backward combination of window detection fractions.

A window of size ``T`` and stride ``s`` has ``m = T / s`` points: the window starting at
sample ``a`` holds samples ``a, a+s, ..., a+(m-1)s``. Its *span* is ``(m-1)s``. On a run of
``n`` samples the window starts are ``a = 0 .. n-1-span``.

For sample ``t`` the backward window starts at ``t - span`` (it ends at ``t``) and the forward
window starts at ``t``. ``F_FB(t)`` is the smaller of their detection fractions (paper Eq. 3);
where only one exists (near the ends of a run) it is that one, where neither exists (runs
shorter than ``2 span + 1``) it is NaN.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class WindowSpec:
    """One window size with its stride."""

    size: int
    stride: int

    def __post_init__(self) -> None:
        if self.size < 1 or self.stride < 1:
            raise ValueError(f"window size and stride must be >= 1, got {self}")
        if self.size % self.stride:
            raise ValueError(f"window size {self.size} is not a multiple of stride {self.stride}")

    @property
    def points(self) -> int:
        """Number of samples in the window, ``m = T / s`` (the covariance is m x m)."""
        return self.size // self.stride

    @property
    def span(self) -> int:
        """Distance from the first to the last sample of the window, ``(m-1)s``."""
        return (self.points - 1) * self.stride

    def n_starts(self, n_samples: int) -> int:
        """Number of window starts on a run of ``n_samples`` samples."""
        return max(n_samples - self.span, 0)

    def offsets(self) -> np.ndarray:
        """Sample offsets of the window's points from its start."""
        return np.arange(self.points) * self.stride


def make_windows(windows: tuple[int, ...], strides: tuple[int, ...]) -> tuple[WindowSpec, ...]:
    """Build window specs from parallel tuples of sizes and strides."""
    windows = tuple(int(w) for w in windows)
    strides = tuple(int(s) for s in strides)
    if len(windows) != len(strides) or not windows:
        raise ValueError(f"need one stride per window, got windows={windows} strides={strides}")
    return tuple(WindowSpec(w, s) for w, s in zip(windows, strides, strict=True))


def forward_backward(
    window_fraction: np.ndarray, span: int, n_samples: int
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Per-sample forward, backward and forward-backward fractions from window fractions.

    Parameters
    ----------
    window_fraction
        ``(..., n_starts)``: detection fraction of the window starting at each start.
    span
        The window's span ``(m-1)s``.
    n_samples
        Run length ``n``; ``n_starts`` must equal ``n - span``.

    Returns
    -------
    forward, backward, fb
        ``(..., n_samples)`` each. ``forward[t]`` is the window starting at ``t`` (NaN where
        it does not exist), ``backward[t]`` the window ending at ``t``; ``fb`` is their
        minimum, or the one that exists. NaN fractions (windows touching bad samples) stay NaN:
        ``fb`` is NaN if any existing side is NaN.
    """
    n_starts = window_fraction.shape[-1]
    if n_starts != n_samples - span:
        raise ValueError(f"{n_starts} window starts do not match n={n_samples}, span={span}")
    shape = (*window_fraction.shape[:-1], n_samples)
    forward = np.full(shape, np.nan)
    backward = np.full(shape, np.nan)
    forward[..., :n_starts] = window_fraction
    backward[..., span:] = window_fraction
    has_f = np.arange(n_samples) < n_starts
    has_b = np.arange(n_samples) >= span
    # np.minimum propagates NaN, which is what unavailable windows need.
    fb = np.where(has_f & has_b, np.minimum(forward, backward), np.where(has_f, forward, backward))
    return forward, backward, fb


def backward(window_fraction: np.ndarray, span: int, n_samples: int) -> np.ndarray:
    """``(..., n_samples)``: the fraction of the window ending at each sample (causal).

    NaN before ``span`` (no window ends there yet). The stream's provisional per-window value.
    """
    n_starts = window_fraction.shape[-1]
    if n_starts != n_samples - span:
        raise ValueError(f"{n_starts} window starts do not match n={n_samples}, span={span}")
    out = np.full((*window_fraction.shape[:-1], n_samples), np.nan)
    out[..., span:] = window_fraction
    return out


def window_exists(spec: WindowSpec, n_samples: int) -> np.ndarray:
    """``(n_samples,)`` bool: whether sample t has a forward or a backward window."""
    t = np.arange(n_samples)
    return (t < spec.n_starts(n_samples)) | (t >= spec.span)


def overall_fraction(fb: np.ndarray, exists: np.ndarray) -> np.ndarray:
    """``F_ovr`` from ``fb (..., n_windows, n)`` and ``exists (n_windows, n)``.

    Max over the window sizes that have a window at the sample. NaN from a window that exists
    (bad data) makes the result NaN; a sample with no window of any size is NaN.
    """
    masked = np.where(exists, fb, -np.inf)
    out = np.max(masked, axis=-2)
    return np.where(np.isneginf(out), np.nan, out)
