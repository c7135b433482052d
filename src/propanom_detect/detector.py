"""The M-distance detector (paper section II.C, Eqs. 1-4): fit on nominal runs, score runs.

See ``docs/detector.md`` for the exact definition. In short: channels are normalized by the
nominal mean and standard deviation; for every window size, window start and channel the
nominal mean and covariance give a Mahalanobis distance ``d^p`` (with ``theta^2 I`` added to
the covariance); ``d = max_p d^p``; the cutoff of a window start is the ``P*`` quantile of the
nominal ``d`` (cross-fitted by default); ``F = d / cutoff``; per sample the forward and backward
windows are combined by a minimum and the window sizes by a maximum.

Product mode (``cutoff="per-channel"``): each channel is scaled by its own cutoff before the
channel maximum, ``F = max_p (d^p / cutoff^p)``, so a heavy-tailed channel cannot set the cutoff
of the quiet ones. :meth:`MDistanceDetector.causal_fractions` gives the causal (backward-window)
fractions that a live alarm must use.
"""

from __future__ import annotations

import hashlib
import json
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from propanom_detect import windows as _win
from propanom_detect.errors import (
    ChannelMismatchError,
    NonFiniteError,
    ShapeError,
)
from propanom_detect.fileformat import load_state, save_detector
from propanom_detect.fitting import NominalSet, fit_window, score_block
from propanom_detect.state import CUTOFF_MODES as CUTOFF_MODES
from propanom_detect.state import DetectorState, WindowFit
from propanom_detect.stream import DetectionStream
from propanom_detect.windows import (
    WindowSpec,
    overall_fraction,
    window_exists,
)

if TYPE_CHECKING:
    from propanom_sim.batch.parallel import TaskPool

#: Smallest cutoff: where all nominal distances of a window are 0 (a sample that has no
#: dispersion on every channel), F = d / 1e-12 flags any deviation.
CUTOFF_FLOOR = 1e-12

#: Progress callback: called with the number of trials just finished.
Progress = Callable[[int], object]


@dataclass
class WindowFractions:
    """Detection fractions of every window start for one window size."""

    spec: WindowSpec
    fraction: np.ndarray  # (M, S): d / cutoff
    channel: np.ndarray | None  # (M, P, S): d^p / cutoff^p


@dataclass
class DetectionResult:
    """Per-sample detection fractions of a batch of trials.

    Attributes
    ----------
    overall
        ``(M, n)``: ``F_ovr``, the maximum over window sizes of ``F_FB``.
    forward_backward
        ``(M, n_windows, n)``: ``F_FB`` per window size (NaN where the run is too short for
        either window), or None if not requested.
    per_channel
        ``(M, P, n)``: the same combination of each channel's own fraction
        ``d^p / cutoff^p``, for diagnosis, or None if not requested.
    anomalous
        ``(M, n)`` bool: ``overall > 1``.
    """

    overall: np.ndarray
    forward_backward: np.ndarray | None
    per_channel: np.ndarray | None

    @property
    def anomalous(self) -> np.ndarray:
        return self.overall > 1.0


class MDistanceDetector(DetectorState):
    """Mahalanobis-distance detector over time windows with forward-backward fractions.

    Parameters
    ----------
    windows, strides
        Window sizes ``T`` and their strides ``s`` (``T`` a multiple of ``s``; the covariance
        is ``T/s`` square).
    theta
        Regularization: ``Sigma + theta^2 I`` is inverted (normalized units).
    p_star
        Probability level of the cutoff (the nominal quantile of ``d``).
    cutoff_folds
        0: cutoffs from in-sample nominal distances (the paper). K >= 2: each nominal trial's
        distance comes from the moments fitted without its fold (trial i in fold i % K).
    cutoff
        ``"max"`` (the paper): ``F = max_p d^p / quantile(max_p d^p)``. ``"per-channel"``
        (product mode): ``F = max_p (d^p / cutoff^p)`` with ``cutoff^p`` the ``P*`` quantile of
        channel p's own nominal ``d^p``, so a heavy-tailed channel does not blind the others.
        Both are applied per window, before the forward-backward minimum.
    """

    # ------------------------------------------------------------------ fitting
    def fit(
        self,
        nominal: np.ndarray,
        channels: Sequence[str] | None = None,
        progress: Progress | None = None,
        pool: TaskPool | None = None,
    ) -> MDistanceDetector:
        """Fit means, covariances and cutoffs on nominal trials ``(N, n, P)``.

        ``channels`` names the P columns; by default the catalog's channels when P matches
        them, else ``channel_0 ..``. ``progress`` is called with 1 after each window size.
        The per-fold work runs on ``pool`` (default: this process); the fit is the same
        bytes whichever pool runs it.
        """
        nominal = np.asarray(nominal, dtype=np.float64)
        if nominal.ndim != 3:
            raise ShapeError("nominal", "(N, n_samples, n_channels)", nominal.shape)
        n_trials, n, n_channels = nominal.shape
        channels = _default_channels(n_channels) if channels is None else tuple(channels)
        if len(channels) != n_channels:
            raise ChannelMismatchError(
                tuple(channels), tuple(f"column {i}" for i in range(n_channels))
            )
        min_trials = 2 if self.cutoff_folds == 0 else _min_trials_for_folds(self.cutoff_folds)
        if n_trials < min_trials:
            raise ShapeError("nominal", f"at least {min_trials} trials", nominal.shape)
        too_long = [s.size for s in self.specs if s.span >= n]
        if too_long:
            raise ShapeError(
                "nominal", f"more than the span of windows {too_long} samples", nominal.shape
            )
        _check_finite("nominal", nominal)

        mean = nominal.mean(axis=(0, 1))
        std = nominal.std(axis=(0, 1))
        std = np.where(std > 0, std, 1.0)
        xn = np.ascontiguousarray(((nominal - mean) / std).transpose(0, 2, 1))
        prepared = NominalSet.build(xn, self.cutoff_folds)
        del xn
        fits = []
        for spec in self.specs:
            mu, chol, dist = fit_window(prepared, spec, self.theta, pool)  # dist (P, S, N)
            cutoff = np.quantile(dist.max(axis=0), self.p_star, axis=-1)
            cutoff_channel = np.quantile(dist, self.p_star, axis=-1)
            # A window whose nominal distances are all zero (no dispersion at all) would give
            # 0/0; the floor makes any deviation there anomalous and a match nominal.
            cutoff = np.maximum(cutoff, CUTOFF_FLOOR)
            cutoff_channel = np.maximum(cutoff_channel, CUTOFF_FLOOR)
            fits.append(WindowFit(spec, mu, chol, cutoff, cutoff_channel))
            if progress is not None:
                progress(1)
        fingerprint = _fingerprint(nominal, channels, self.identity_settings())
        self.set_fitted(channels, n, n_trials, mean, std, fits, fingerprint)
        return self

    # ------------------------------------------------------------------ scoring
    def normalize(self, x: np.ndarray) -> np.ndarray:
        """Normalized block ``(P, n, M)`` of trials ``x (M, n, P)`` (the kernels' layout)."""
        self.require_fitted()
        xb = (np.asarray(x, dtype=np.float64) - self.norm_mean) / self.norm_std
        return np.ascontiguousarray(xb.transpose(2, 1, 0))

    def window_fractions(
        self,
        x: np.ndarray,
        channels: Sequence[str] | None = None,
        per_channel: bool = True,
        allow_nan: bool = False,
    ) -> list[WindowFractions]:
        """Detection fractions of every window start, per window size (Eq. 2).

        ``x (M, n, P)`` must have the fitted horizon and channels. With ``allow_nan`` NaN input
        gives NaN fractions for the windows touching it instead of raising. Not chunked: for
        many trials call it on slices.
        """
        x = self._check_input(x, channels)
        x = np.asarray(x, dtype=np.float64)
        if not allow_nan:
            _check_finite("x", x)
        return self._window_fractions(self.normalize(x), per_channel)

    def _window_fractions(self, xb: np.ndarray, per_channel: bool) -> list[WindowFractions]:
        out = []
        for fit in self.fits:
            dist = score_block(xb, fit.mu, fit.chol, fit.spec)  # (P, S, C)
            scaled = None
            if self.cutoff == "max":
                frac = (dist.max(axis=0) / fit.cutoff[:, None]).T
            else:
                scaled = dist / fit.cutoff_channel[:, :, None]
                frac = scaled.max(axis=0).T
            chan = None
            if per_channel:
                if scaled is None:
                    scaled = dist / fit.cutoff_channel[:, :, None]
                chan = scaled.transpose(2, 0, 1)
            out.append(WindowFractions(fit.spec, np.ascontiguousarray(frac), chan))
        return out

    def fractions(
        self,
        x: np.ndarray,
        channels: Sequence[str] | None = None,
        per_channel: bool = True,
        forward_backward: bool = True,
        chunk_size: int = 64,
        progress: Progress | None = None,
        allow_nan: bool = False,
    ) -> DetectionResult:
        """Per-sample detection fractions (Eqs. 3-4) of trials ``x (M, n, P)``.

        Scores in chunks of ``chunk_size`` trials so memory stays bounded by the chunk
        (``M x n`` for ``overall`` plus the optional outputs); ``progress(k)`` is called after
        each chunk with its size. ``per_channel=False`` / ``forward_backward=False`` skip those
        outputs (they are ``P`` and ``n_windows`` times the size of ``overall``).
        """
        x = self._check_input(x, channels)
        n_trials, n, n_channels = x.shape
        overall = np.empty((n_trials, n))
        fb_all = np.empty((n_trials, len(self.specs), n)) if forward_backward else None
        pc_all = np.empty((n_trials, n_channels, n)) if per_channel else None
        exists = np.stack([window_exists(s, n) for s in self.specs])
        for lo in range(0, n_trials, chunk_size):
            hi = min(lo + chunk_size, n_trials)
            chunk = np.asarray(x[lo:hi], dtype=np.float64)
            if not allow_nan:
                _check_finite("x", chunk, offset=lo)
            wf = self._window_fractions(self.normalize(chunk), per_channel)
            fb = np.stack(
                [_win.forward_backward(w.fraction, w.spec.span, n)[2] for w in wf], axis=1
            )
            overall[lo:hi] = overall_fraction(fb, exists)
            if fb_all is not None:
                fb_all[lo:hi] = fb
            if pc_all is not None:
                fbc = np.stack(
                    [_win.forward_backward(w.channel, w.spec.span, n)[2] for w in wf], axis=-2
                )  # (C, P, n_windows, n)
                pc_all[lo:hi] = overall_fraction(fbc, exists)
            if progress is not None:
                progress(hi - lo)
        return DetectionResult(overall, fb_all, pc_all)

    def causal_fractions(
        self,
        x: np.ndarray,
        channels: Sequence[str] | None = None,
        chunk_size: int = 64,
        progress: Progress | None = None,
        allow_nan: bool = False,
    ) -> np.ndarray:
        """``(M, n)`` causal fractions of trials ``x (M, n, P)``: what a live alarm may use.

        At sample t, the maximum over window sizes of the *backward* window (the one ending at
        t; window sizes whose span exceeds t are skipped): the stream's provisional
        ``overall``, bit for bit. It needs no future sample, unlike ``F_FB`` (up to the
        largest span later). NaN where a window that exists touches bad data.
        """
        return self._causal(x, channels, chunk_size, progress, allow_nan, per_channel=False)

    def causal_channel_fractions(
        self,
        x: np.ndarray,
        channels: Sequence[str] | None = None,
        chunk_size: int = 64,
        allow_nan: bool = False,
    ) -> np.ndarray:
        """``(M, n, P)`` causal fraction of each channel of trials ``x (M, n, P)``: the
        stream's provisional ``per_channel`` (which channel is far from its nominal family,
        where the alarm says why). Scored in chunks of ``chunk_size`` trials."""
        return self._causal(x, channels, chunk_size, None, allow_nan, per_channel=True)

    def _causal(
        self,
        x: np.ndarray,
        channels: Sequence[str] | None,
        chunk_size: int,
        progress: Progress | None,
        allow_nan: bool,
        per_channel: bool,
    ) -> np.ndarray:
        """The backward windows' fractions, overall (M, n) or per channel (M, n, P)."""
        x = self._check_input(x, channels)
        n_trials, n, n_channels = x.shape
        out = np.empty((n_trials, n, n_channels) if per_channel else (n_trials, n))
        has_b = np.stack([np.arange(n) >= s.span for s in self.specs])
        for lo in range(0, n_trials, chunk_size):
            hi = min(lo + chunk_size, n_trials)
            chunk = np.asarray(x[lo:hi], dtype=np.float64)
            if not allow_nan:
                _check_finite("x", chunk, offset=lo)
            wf = self._window_fractions(self.normalize(chunk), per_channel=per_channel)
            if per_channel:  # (C, P, n_windows, n)
                back = np.stack([_win.backward(w.channel, w.spec.span, n) for w in wf], axis=-2)
                out[lo:hi] = overall_fraction(back, has_b).transpose(0, 2, 1)
            else:  # (C, n_windows, n)
                back = np.stack([_win.backward(w.fraction, w.spec.span, n) for w in wf], axis=1)
                out[lo:hi] = overall_fraction(back, has_b)
            if progress is not None:
                progress(hi - lo)
        return out

    def anomalous(
        self,
        x: np.ndarray,
        channels: Sequence[str] | None = None,
        chunk_size: int = 64,
        progress: Progress | None = None,
    ) -> np.ndarray:
        """``(M, n)`` bool: where ``F_ovr > 1`` (the relabeling input), at minimum memory."""
        res = self.fractions(
            x,
            channels,
            per_channel=False,
            forward_backward=False,
            chunk_size=chunk_size,
            progress=progress,
        )
        return res.anomalous

    def stream(self) -> DetectionStream:
        """A live stream for one trial (see :class:`~propanom_detect.stream.DetectionStream`)."""
        self.require_fitted()
        return DetectionStream(self)

    # ------------------------------------------------------------------ files
    def save(self, path: str | Path) -> None:
        """Write the fitted detector to ``path`` (format: ``docs/detector.md``, no pickle)."""
        self.require_fitted()
        save_detector(self, path)

    @classmethod
    def load(cls, path: str | Path) -> MDistanceDetector:
        """Read a detector written by :meth:`save`."""
        return cls.from_state(load_state(path))

    # ------------------------------------------------------------------ checks
    def _check_input(self, x: np.ndarray, channels: Sequence[str] | None) -> np.ndarray:
        """Check channels and shape; ``x`` stays as given (a memmap is not read here)."""
        self.require_fitted()
        assert self.channels is not None
        if channels is not None and tuple(channels) != self.channels:
            raise ChannelMismatchError(self.channels, tuple(channels))
        if not hasattr(x, "shape"):
            x = np.asarray(x, dtype=np.float64)
        expected = f"(M, {self.n_samples}, {len(self.channels)})"
        if len(x.shape) != 3 or x.shape[1] != self.n_samples or x.shape[2] != len(self.channels):
            raise ShapeError("x", expected, tuple(x.shape))
        return x

    def __repr__(self) -> str:
        state = f"fitted on {self.n_nominal} trials" if self.fits else "not fitted"
        return f"MDistanceDetector({self.settings()}, {state})"


def _default_channels(n_channels: int) -> tuple[str, ...]:
    from propanom_sim.catalog import CHANNELS

    if n_channels == len(CHANNELS):
        return CHANNELS
    return tuple(f"channel_{i}" for i in range(n_channels))


def _min_trials_for_folds(n_folds: int) -> int:
    """Fewest trials so that every fold is non-empty and every complement has 2 trials."""
    n = n_folds
    while n - -(-n // n_folds) < 2:
        n += 1
    return n


def _check_finite(name: str, x: np.ndarray, offset: int = 0) -> None:
    """Raise :class:`NonFiniteError` if ``x`` holds NaN/inf (``offset``: first trial index)."""
    bad = ~np.isfinite(x)
    if bad.any():
        first = tuple(int(i) for i in np.argwhere(bad)[0])
        first = (first[0] + offset, *first[1:])
        raise NonFiniteError(name, int(bad.sum()), first)


def _fingerprint(nominal: np.ndarray, channels: tuple[str, ...], settings: dict) -> str:
    """sha256 of the nominal data (float64, C order), its shape, channels and settings."""
    h = hashlib.sha256()
    h.update(json.dumps({"shape": nominal.shape, "channels": channels, **settings}).encode())
    h.update(np.ascontiguousarray(nominal).tobytes())
    return h.hexdigest()
