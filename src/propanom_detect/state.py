"""The detector's fitted state: what ``fileformat`` writes and reads, what a stream scores with.

:class:`DetectorState` holds the settings (validated) and the fitted arrays of an M-distance
detector, and nothing that computes with them. :class:`~propanom_detect.detector.MDistanceDetector`
is a state with fitting and scoring; :mod:`propanom_detect.fileformat` saves any state and
loads one; :class:`~propanom_detect.stream.DetectionStream` reads one. All three import this
module and none of them imports another's, so the file format and the stream need no detector.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import TypeVar

import numpy as np

from propanom_detect.errors import NotFittedError
from propanom_detect.windows import WindowSpec, make_windows

#: Cutoff modes: "max" (the paper, Eq. 2: one cutoff on the channel maximum) and
#: "per-channel" (each channel divided by its own cutoff, then the maximum).
CUTOFF_MODES = ("max", "per-channel")

#: The fitted attributes of a state, set by fitting or loading (None / empty before).
FITTED = ("channels", "n_samples", "n_nominal", "norm_mean", "norm_std", "fits", "fingerprint")

_State = TypeVar("_State", bound="DetectorState")


@dataclass
class WindowFit:
    """Fitted state of one window size."""

    spec: WindowSpec
    mu: np.ndarray  # (S, P, m) window means (normalized units)
    chol: np.ndarray  # (S, P, m, m) upper Cholesky factors of Sigma + theta^2 I
    cutoff: np.ndarray  # (S,) P* quantile of nominal d = max_p d^p
    cutoff_channel: np.ndarray  # (P, S) P* quantile of nominal d^p


class DetectorState:
    """Settings and fitted arrays of an M-distance detector (parameters: ``MDistanceDetector``)."""

    def __init__(
        self,
        windows: Sequence[int] = (1, 20, 100),
        strides: Sequence[int] = (1, 1, 5),
        theta: float = 1e-4,
        p_star: float = 0.99,
        cutoff_folds: int = 5,
        cutoff: str = "max",
    ) -> None:
        self.specs = make_windows(tuple(windows), tuple(strides))
        if len({s.size for s in self.specs}) != len(self.specs):
            raise ValueError(f"window sizes must be distinct, got {tuple(windows)}")
        if not theta > 0:
            raise ValueError(f"theta must be > 0, got {theta}")
        if not 0 < p_star < 1:
            raise ValueError(f"p_star must be in (0, 1), got {p_star}")
        if cutoff_folds == 1 or cutoff_folds < 0:
            raise ValueError(f"cutoff_folds must be 0 (in-sample) or >= 2, got {cutoff_folds}")
        if cutoff not in CUTOFF_MODES:
            raise ValueError(f"cutoff must be one of {CUTOFF_MODES}, got {cutoff!r}")
        self.cutoff = str(cutoff)
        self.theta = float(theta)
        self.p_star = float(p_star)
        self.cutoff_folds = int(cutoff_folds)
        self.channels: tuple[str, ...] | None = None
        self.n_samples: int | None = None
        self.n_nominal: int | None = None
        self.norm_mean: np.ndarray | None = None
        self.norm_std: np.ndarray | None = None
        self.fits: list[WindowFit] = []
        self.fingerprint: str | None = None

    # ------------------------------------------------------------------ properties
    @property
    def windows(self) -> tuple[int, ...]:
        return tuple(s.size for s in self.specs)

    @property
    def strides(self) -> tuple[int, ...]:
        return tuple(s.stride for s in self.specs)

    @property
    def is_fitted(self) -> bool:
        return bool(self.fits)

    @property
    def n_channels(self) -> int:
        self.require_fitted()
        assert self.channels is not None
        return len(self.channels)

    def settings(self) -> dict:
        """The constructor arguments, JSON-serializable."""
        return {
            "windows": list(self.windows),
            "strides": list(self.strides),
            "theta": self.theta,
            "p_star": self.p_star,
            "cutoff_folds": self.cutoff_folds,
            "cutoff": self.cutoff,
        }

    def identity_settings(self) -> dict:
        """The settings that enter the fingerprint: ``cutoff`` only in per-channel mode, so
        the paper's mode keeps the fingerprints of detectors fitted before the option."""
        out = self.settings()
        if out["cutoff"] == "max":
            del out["cutoff"]
        return out

    @classmethod
    def from_state(cls: type[_State], state: DetectorState) -> _State:
        """A ``cls`` with the settings and the fitted arrays of ``state`` (not copied)."""
        out = cls(**state.settings())
        for name in FITTED:
            setattr(out, name, getattr(state, name))
        return out

    def set_fitted(
        self,
        channels: tuple[str, ...],
        n_samples: int,
        n_nominal: int,
        norm_mean: np.ndarray,
        norm_std: np.ndarray,
        fits: list[WindowFit],
        fingerprint: str,
    ) -> None:
        """Install fitted arrays (from fitting or from a file): one :class:`WindowFit` per
        window size, in ``specs`` order."""
        self.channels = tuple(channels)
        self.n_samples = int(n_samples)
        self.n_nominal = int(n_nominal)
        self.norm_mean, self.norm_std = norm_mean, norm_std
        self.fits = fits
        self.fingerprint = fingerprint

    def require_fitted(self) -> None:
        """Raise :class:`NotFittedError` unless fitted (or loaded)."""
        if not self.fits:
            raise NotFittedError("the detector is not fitted: call fit() or load()")
