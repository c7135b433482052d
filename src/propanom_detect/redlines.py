"""Redlines: the limit checks a launch team uses today, fitted to the nominal family.

Three kinds, each fitted to nominal runs ``(N, T, P)`` of the sensor channels (SI units) and
each giving a causal per-sample alarm with the channels that raised it:

- :class:`StaticRedlines`: one lower and one upper limit per channel, the channel's minimum
  and maximum over every nominal run and sample;
- :class:`PhaseRedlines`: the same per operation phase (``catalog.PHASES``: propellant
  loading, valve test, pre-launch pressurization), so a limit follows the phase's own range;
- :class:`BandRedlines`: a band per sample index, the per-sample minimum and maximum over the
  nominal runs (``band="minmax"``), or their mean +- k standard deviations (``band="sd"``).

Each limit is widened by ``margin`` times its *scale*: the nominal range the limit was taken
over (the channel's range for static limits, the phase's range for phase limits, the
per-sample range for the min/max band) or the per-sample standard deviation for the sd band.
One dimensionless scalar then serves channels in Pa, K and m alike, needs no distributional
assumption (the pressures are bang-bang, the level is bounded) and reads as a launch team sets
limits: "nominal experience plus 10 % of its span".

A channel is *out* at sample t when it is outside its widened limits on ``persistence``
consecutive samples ending at t (each channel counts its own persistence, as a redline system
does per measurement); the alarm is raised at the first sample where any channel is out and
latched to the end of the run. A non-finite sample (a lost measurement) is out of limits with
``invalid="alarm"`` (the default: a launch commit criterion needs its measurement) and breaks
the persistence with ``invalid="ignore"``.

:meth:`Redlines.calibrate` sets the margin to the smallest value >= 0 whose share of alarmed
nominal runs is at most a per-run budget, exactly on the calibration runs, through
:func:`propanom_detect.alarm.calibrate` (the same rule as the monitor's alarm): a run's
*held excess* at t, the largest margin its channels exceed for ``persistence`` samples, plays
the part of the alarm fraction (``1 + held excess``, threshold ``1 + margin``). The
calibration runs must not be the fitting runs (their extremes are the limits). Verify the
share on further fresh nominal runs (:meth:`Redlines.false_alarm_rate`).

Plain numpy, no ROS; fitted like a scikit-learn estimator.
"""

from __future__ import annotations

import json
import os
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from propanom_detect.alarm import AlarmRule, calibrate, first_true
from propanom_detect.errors import DetectorFileError, NonFiniteError, NotFittedError, ShapeError
from propanom_sim import catalog

INVALID_MODES = ("alarm", "ignore")
#: The ``format`` of a redline file (:meth:`Redlines.save`).
FORMAT = "propanom-redlines"
FORMAT_VERSION = 1


@dataclass(frozen=True)
class RedlineAlarms:
    """First alarms of runs: the sample (-1: never) and the channels out at that sample."""

    first_alarm: np.ndarray  # (M,) int
    channels_out: np.ndarray  # (M, P) bool, at the first alarm (all False if never)
    channels: tuple[str, ...]

    def channel_names(self, i: int) -> tuple[str, ...]:
        """Names of the channels out of limits at run ``i``'s first alarm."""
        return tuple(c for c, out in zip(self.channels, self.channels_out[i], strict=True) if out)


class Redlines:
    """Base class: per-sample lower/upper limits and scales, a margin, persistence, alarm.

    Parameters
    ----------
    margin:
        Widening of every limit in units of its scale (>= 0 after :meth:`calibrate`).
    persistence:
        Consecutive out-of-limit samples (per channel) that make the channel out.
    invalid:
        ``"alarm"``: a non-finite sample is out of limits; ``"ignore"``: it is not.
    floor:
        Smallest scale, as a fraction of the channel's overall nominal range (a per-sample
        range can be tiny where every nominal run agrees).
    """

    #: The method's name in reports.
    method = "redlines"

    def __init__(
        self,
        margin: float = 0.0,
        persistence: int = 1,
        invalid: str = "alarm",
        floor: float = 1e-3,
    ) -> None:
        self.margin = margin
        self.persistence = persistence
        self.invalid = invalid
        self.floor = floor

    # ------------------------------------------------------------------ fitting
    def fit(
        self,
        nominal: np.ndarray,
        channels: Sequence[str] | None = None,
        times: np.ndarray | None = None,
    ) -> Redlines:
        """Fit the limits to nominal runs ``(N, T, P)`` (finite values, SI units).

        ``channels`` default to ``catalog.CHANNELS`` when P matches, else ``ch0..``;
        ``times (T,)`` [s] default to the twin's grid (``k * catalog.SAMPLE_PERIOD``).
        """
        self._check_params()
        x = np.asarray(nominal, dtype=np.float64)
        if x.ndim != 3 or x.shape[0] < 1 or x.shape[1] < 1 or x.shape[2] < 1:
            raise ShapeError("nominal", "(N >= 1, T >= 1, P >= 1)", x.shape)
        if not np.isfinite(x).all():
            bad = np.argwhere(~np.isfinite(x))
            raise NonFiniteError("nominal", len(bad), tuple(int(i) for i in bad[0]))
        n_runs, n, p = x.shape
        if channels is None:
            channels = (
                catalog.CHANNELS if p == len(catalog.CHANNELS) else [f"ch{i}" for i in range(p)]
            )
        channels = tuple(str(c) for c in channels)
        if len(channels) != p:
            raise ShapeError("channels", f"({p},) names", (len(channels),))
        t = _times(n) if times is None else np.asarray(times, dtype=np.float64)
        if t.shape != (n,):
            raise ShapeError("times", f"({n},)", t.shape)
        span = x.max(axis=(0, 1)) - x.min(axis=(0, 1))
        self.channel_range_ = span
        floor = np.where(span > 0, self.floor * span, 1.0)
        lower, upper, scale = self._limits(x, t)
        self.lower_ = lower
        self.upper_ = upper
        self.scale_ = np.maximum(scale, floor)
        self.channels_ = channels
        self.n_samples_ = n
        self.n_nominal_ = n_runs
        self.calibration_: AlarmRule | None = None
        return self

    def _limits(self, x: np.ndarray, t: np.ndarray) -> tuple[np.ndarray, ...]:
        """(lower, upper, scale), each ``(T, P)`` or ``(1, P)``, before the margin."""
        raise NotImplementedError

    def _check_params(self) -> None:
        k = self.persistence
        if isinstance(k, bool) or not isinstance(k, int | np.integer) or k < 1:
            raise ValueError(f"persistence must be an int >= 1 sample, got {k!r}")
        if self.invalid not in INVALID_MODES:
            raise ValueError(f"invalid must be one of {INVALID_MODES}, got {self.invalid!r}")
        if not np.isfinite(self.margin):
            raise ValueError(f"margin must be finite, got {self.margin}")
        if not 0.0 <= self.floor < 1.0:
            raise ValueError(f"floor must be in [0, 1), got {self.floor}")

    # ------------------------------------------------------------------ scoring
    def excess(self, runs: np.ndarray) -> np.ndarray:
        """``(M, T, P)``: the margin each sample needs to be inside its limits.

        ``max((x - upper) / scale, (lower - x) / scale)``: negative inside the unwidened
        limits; a channel is outside its widened limits where this exceeds ``margin``.
        Non-finite samples: +inf (``invalid="alarm"``) or -inf (``"ignore"``).
        """
        return self._excess(self._check_runs(runs), slice(None))

    def excess_at(self, index: int, values: np.ndarray) -> np.ndarray:
        """``(P,)``: :meth:`excess` of one sample, the run's sample ``index`` (live use)."""
        self._fitted()
        x = np.asarray(values, dtype=np.float64)
        if x.shape != (len(self.channels_),):
            raise ShapeError("values", f"({len(self.channels_)},)", x.shape)
        row = 0 if self.lower_.shape[0] == 1 else int(index)
        if not 0 <= row < self.lower_.shape[0]:
            raise IndexError(f"sample {index}: the limits cover samples 0..{self.n_samples_ - 1}")
        return self._excess(x, row)

    def _excess(self, x: np.ndarray, rows) -> np.ndarray:
        """:meth:`excess` of samples ``x`` against the limits' rows ``rows`` (all of them, or
        one sample's)."""
        with np.errstate(invalid="ignore"):
            e = np.maximum(x - self.upper_[rows], self.lower_[rows] - x) / self.scale_[rows]
        bad = ~np.isfinite(x)
        if bad.any():
            e[bad] = np.inf if self.invalid == "alarm" else -np.inf
        return e

    def held_excess(self, runs: np.ndarray, per_channel: bool = False) -> np.ndarray:
        """``(M, T)``: the largest margin some channel exceeds on ``persistence`` samples
        ending at t (``-inf`` before ``persistence - 1``); ``(M, T, P)`` per channel."""
        e = self.excess(runs)
        k = int(self.persistence)
        held = np.full(e.shape, -np.inf)
        if k <= e.shape[1]:
            win = np.lib.stride_tricks.sliding_window_view(e, k, axis=1)
            held[:, k - 1 :] = win.min(axis=-1)
        return held if per_channel else held.max(axis=2)

    def out_of_limits(self, runs: np.ndarray) -> np.ndarray:
        """``(M, T, P)`` bool: channel out of its widened limits for ``persistence`` samples."""
        return self.held_excess(runs, per_channel=True) > self.margin

    def triggered(self, runs: np.ndarray) -> np.ndarray:
        """``(M, T)`` bool: some channel is out at t (not latched)."""
        return self.held_excess(runs) > self.margin

    def alarms(self, runs: np.ndarray) -> np.ndarray:
        """``(M, T)`` bool: in alarm, from the first out-of-limit sample to the run's end."""
        return np.logical_or.accumulate(self.triggered(runs), axis=1)

    def first_alarms(self, runs: np.ndarray, chunk_size: int = 64) -> RedlineAlarms:
        """First alarm of each run and the channels out there, ``chunk_size`` runs at a time."""
        x = np.asarray(runs)
        if x.ndim != 3:
            raise ShapeError("runs", "(M, T, P)", x.shape)
        first = np.full(x.shape[0], -1, dtype=np.int64)
        out = np.zeros((x.shape[0], x.shape[2]), dtype=bool)
        for lo in range(0, x.shape[0], chunk_size):
            hi = min(lo + chunk_size, x.shape[0])
            o = self.out_of_limits(x[lo:hi])
            f = first_true(o.any(axis=2))
            first[lo:hi] = f
            rows = np.flatnonzero(f >= 0)
            out[lo + rows] = o[rows, f[rows]]
        return RedlineAlarms(first, out, self.channels_)

    def false_alarm_rate(self, nominal: np.ndarray) -> float:
        """Share of (nominal) runs with an alarm at any sample."""
        return float(np.mean(self.first_alarms(nominal).first_alarm >= 0))

    # ------------------------------------------------------------------ calibration
    def calibrate(self, nominal_calib: np.ndarray, budget: float) -> Redlines:
        """Set ``margin`` so that at most ``budget`` of the runs ``(M, T, P)`` alarm.

        The smallest margin >= 0 meeting the budget on these runs (exact), chosen by
        :func:`propanom_detect.alarm.calibrate` on ``1 + held excess``. The runs must be
        nominal runs the limits were not fitted on. ``calibration_`` keeps the rule
        (target, number of runs, achieved share).
        """
        held = self.held_excess(nominal_calib)
        rule = calibrate(1.0 + held, budget, persistence=1)
        # Back from 1 + excess to the excess itself, exactly: the largest run score the
        # threshold keeps (so a run alarms at this margin iff it alarms under the rule).
        scores = held.max(axis=1)
        kept = scores[1.0 + scores <= rule.threshold]
        self.margin = max(0.0, float(kept.max())) if kept.size else 0.0
        self.calibration_ = rule
        return self

    # ------------------------------------------------------------------ limits
    def limits(self) -> tuple[np.ndarray, np.ndarray]:
        """The widened (lower, upper) limits, ``(T, P)`` or ``(1, P)``, SI units."""
        self._fitted()
        return self.lower_ - self.margin * self.scale_, self.upper_ + self.margin * self.scale_

    def to_dict(self) -> dict:
        """Settings, margin and calibration, JSON-serializable (the limits of static and phase
        redlines too; a band's are per sample, summarised by its width)."""
        self._fitted()
        d = {
            "method": self.method,
            "margin": float(self.margin),
            "persistence": int(self.persistence),
            "invalid": self.invalid,
            "n_nominal": int(self.n_nominal_),
            "channels": list(self.channels_),
            "calibration": None if self.calibration_ is None else self.calibration_.to_dict(),
        }
        lo, hi = self.limits()
        if lo.shape[0] == 1:
            d["limits"] = {
                c: [float(lo[0, j]), float(hi[0, j])] for j, c in enumerate(self.channels_)
            }
        return d

    # ------------------------------------------------------------------ files
    def save(self, path: str | os.PathLike[str]) -> Path:
        """Write the fitted limits, the margin and the settings to ``path`` (.npz)."""
        self._fitted()
        meta = {
            "format": FORMAT,
            "format_version": FORMAT_VERSION,
            "method": self.method,
            "params": self._params(),
            "channels": list(self.channels_),
            "n_samples": int(self.n_samples_),
            "n_nominal": int(self.n_nominal_),
            "calibration": None if self.calibration_ is None else self.calibration_.to_dict(),
        }
        arrays = {
            k: v for k, v in vars(self).items() if k.endswith("_") and isinstance(v, np.ndarray)
        }
        path = Path(path)
        with path.open("wb") as f:
            np.savez(f, meta=np.array(json.dumps(meta)), **arrays)
        return path

    @classmethod
    def load(cls, path: str | os.PathLike[str]) -> Redlines:
        """Read a file written by :meth:`save`; DetectorFileError (naming the file) if it is
        not one."""
        try:
            with np.load(path, allow_pickle=False) as z:
                meta = json.loads(str(z["meta"]))
                arrays = {k: z[k] for k in z.files if k != "meta"}
        except (OSError, ValueError, KeyError, json.JSONDecodeError) as exc:
            raise DetectorFileError(f"{path}: not a redline file ({exc})") from exc
        if not isinstance(meta, dict) or meta.get("format") != FORMAT:
            raise DetectorFileError(f"{path}: not a redline file (format {FORMAT!r} expected)")
        if meta.get("format_version") != FORMAT_VERSION:
            raise DetectorFileError(
                f"{path}: redline format version {meta.get('format_version')}, "
                f"this code reads {FORMAT_VERSION}"
            )
        try:
            red = make(meta["method"], **meta["params"])
            for name in ("lower_", "upper_", "scale_", "channel_range_"):
                setattr(red, name, arrays.pop(name))
            red.channels_ = tuple(str(c) for c in meta["channels"])
            red.n_samples_ = int(meta["n_samples"])
            red.n_nominal_ = int(meta["n_nominal"])
            cal = meta.get("calibration")
            red.calibration_ = None if cal is None else AlarmRule.from_dict(cal)
        except (KeyError, TypeError, ValueError) as exc:
            raise DetectorFileError(f"{path}: bad redline file ({exc})") from exc
        for name, value in arrays.items():
            setattr(red, name, value)
        if red.lower_.shape[-1] != len(red.channels_):
            raise DetectorFileError(
                f"{path}: limits for {red.lower_.shape[-1]} channels, {len(red.channels_)} named"
            )
        return red

    def _params(self) -> dict:
        """The constructor's settings (what :func:`make` takes besides the method)."""
        return {
            "margin": float(self.margin),
            "persistence": int(self.persistence),
            "invalid": self.invalid,
            "floor": float(self.floor),
        }

    def _fitted(self) -> None:
        if not hasattr(self, "lower_"):
            raise NotFittedError(f"{type(self).__name__} is not fitted: call fit() first")

    def _check_runs(self, runs: np.ndarray) -> np.ndarray:
        self._fitted()
        x = np.asarray(runs, dtype=np.float64)
        p = len(self.channels_)
        if x.ndim == 2:
            x = x[None]
        if x.ndim != 3 or x.shape[2] != p:
            raise ShapeError("runs", f"(M, T, {p})", np.shape(runs))
        if self.lower_.shape[0] != 1 and x.shape[1] != self.n_samples_:
            raise ShapeError("runs", f"(M, {self.n_samples_}, {p})", np.shape(runs))
        return x

    def __repr__(self) -> str:
        return (
            f"{type(self).__name__}(margin={self.margin:.4g}, persistence={self.persistence}, "
            f"invalid={self.invalid!r})"
        )


class StaticRedlines(Redlines):
    """One (lower, upper) limit per channel: nominal min/max over all runs and samples."""

    method = "static"

    def _limits(self, x: np.ndarray, t: np.ndarray) -> tuple[np.ndarray, ...]:
        lo = x.min(axis=(0, 1))[None]
        hi = x.max(axis=(0, 1))[None]
        return lo, hi, hi - lo


class PhaseRedlines(Redlines):
    """Per operation phase and channel: nominal min/max over the phase's samples.

    ``phases``: ``(name, start s, end s)`` in time order (default ``catalog.PHASES``); a sample
    belongs to the last phase starting at or before its time. ``phase_lower_`` and
    ``phase_upper_`` ``(n_phases, P)`` keep the unwidened limits.
    """

    method = "phase"

    def __init__(
        self, *args, phases: Sequence[tuple[str, float, float]] = catalog.PHASES, **kwargs
    ) -> None:
        super().__init__(*args, **kwargs)
        self.phases = phases

    def _limits(self, x: np.ndarray, t: np.ndarray) -> tuple[np.ndarray, ...]:
        idx = phase_index(t, self.phases)
        n_ph = len(self.phases)
        p = x.shape[2]
        lo = np.full((n_ph, p), np.nan)
        hi = np.full((n_ph, p), np.nan)
        for k in range(n_ph):
            sel = idx == k
            if sel.any():
                lo[k] = x[:, sel].min(axis=(0, 1))
                hi[k] = x[:, sel].max(axis=(0, 1))
        self.phase_lower_, self.phase_upper_ = lo, hi
        self.phase_of_sample_ = idx
        return lo[idx], hi[idx], hi[idx] - lo[idx]

    def _params(self) -> dict:
        return {**super()._params(), "phases": [list(p) for p in self.phases]}

    def phase_limits(self) -> dict[str, dict[str, list[float]]]:
        """Widened limits per phase and channel: ``{phase: {channel: [lower, upper]}}``."""
        self._fitted()
        lo, hi = self.limits()
        out = {}
        for k, (name, _, _) in enumerate(self.phases):
            sel = np.flatnonzero(self.phase_of_sample_ == k)
            if not sel.size:
                continue
            out[name] = {
                c: [float(lo[sel[0], j]), float(hi[sel[0], j])]
                for j, c in enumerate(self.channels_)
            }
        return out

    def to_dict(self) -> dict:
        d = super().to_dict()
        d["limits"] = self.phase_limits()
        return d


class BandRedlines(Redlines):
    """A band per sample index over the nominal runs.

    ``band="minmax"``: per-sample min/max, the margin in units of the per-sample range;
    ``band="sd"``: per-sample mean +- margin standard deviations (ddof 1; one run: 0, floored).
    """

    def __init__(self, *args, band: str = "minmax", **kwargs) -> None:
        super().__init__(*args, **kwargs)
        if band not in ("minmax", "sd"):
            raise ValueError(f"band must be 'minmax' or 'sd', got {band!r}")
        self.band = band

    @property
    def method(self) -> str:  # type: ignore[override]
        return "band" if self.band == "minmax" else "band-sd"

    def _limits(self, x: np.ndarray, t: np.ndarray) -> tuple[np.ndarray, ...]:
        if self.band == "sd":
            mean = x.mean(axis=0)
            sd = x.std(axis=0, ddof=1) if x.shape[0] > 1 else np.zeros_like(mean)
            return mean, mean, sd
        lo, hi = x.min(axis=0), x.max(axis=0)
        return lo, hi, hi - lo

    def to_dict(self) -> dict:
        d = super().to_dict()
        lo, hi = self.limits()
        d["band"] = self.band
        d["median_width"] = {
            c: float(np.median(hi[:, j] - lo[:, j])) for j, c in enumerate(self.channels_)
        }
        return d


def phase_index(times: np.ndarray, phases: Sequence[tuple[str, float, float]]) -> np.ndarray:
    """``(T,)`` index of the phase of each time: the last phase starting at or before it."""
    starts = np.array([float(s) for _, s, _ in phases])
    if starts.size == 0 or np.any(np.diff(starts) <= 0):
        raise ValueError(f"phases must be non-empty and in increasing start order, got {phases}")
    return np.clip(np.searchsorted(starts, np.asarray(times), side="right") - 1, 0, None)


def _times(n: int) -> np.ndarray:
    return np.arange(n, dtype=np.float64) * catalog.SAMPLE_PERIOD


def make(method: str, **params) -> Redlines:
    """A redline estimator by name: one of :data:`METHODS`."""
    if method == "static":
        return StaticRedlines(**params)
    if method == "phase":
        return PhaseRedlines(**params)
    if method in ("band", "band-sd"):
        return BandRedlines(band="minmax" if method == "band" else "sd", **params)
    raise ValueError(f"redline method must be one of {METHODS}, got {method!r}")


#: The redline methods by name (what ``propanom-redlines`` scores).
METHODS: tuple[str, ...] = ("static", "phase", "band", "band-sd")
