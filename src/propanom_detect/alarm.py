"""The operator alarm: a threshold on the causal fraction held for a number of samples.

The live monitor alarms on the *causal* fraction (:meth:`MDistanceDetector.causal_fractions`,
the stream's provisional ``overall``): a final ``F_FB`` needs up to the largest window span of
future samples. :class:`AlarmRule` alarms at sample t when the causal fraction exceeds
``threshold`` on ``persistence`` consecutive samples ending at t (NaN, i.e. unavailable,
counts as not exceeding), and the alarm is latched to the end of the run: an operator must
acknowledge it.

:func:`calibrate` picks the smallest threshold (at least 1) whose share of alarmed nominal
runs is at most a target (the per-run alarm budget). The calibration runs must be nominal runs
the detector was **not** fitted on (its cutoffs are quantiles of its own fitting runs, so
in-sample fractions are biased low); the share on the calibration runs is then an estimate,
to be verified on further fresh nominal runs (:func:`run_alarm_rate`).

Plain numpy, no ROS.
"""

from __future__ import annotations

import json
import math
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np

from propanom_detect.errors import DetectorFileError, ShapeError

FORMAT = "propanom-alarm-rule"
FORMAT_VERSION = 1


@dataclass(frozen=True)
class AlarmRule:
    """Alarm when the causal fraction exceeds ``threshold`` on ``persistence`` samples in a row.

    ``target_run_rate``, ``n_calibration_runs`` and ``calibration_run_rate`` record how
    :func:`calibrate` chose the threshold (None for a hand-made rule); they do not change
    what the rule does.
    """

    threshold: float
    persistence: int
    target_run_rate: float | None = None
    n_calibration_runs: int | None = None
    calibration_run_rate: float | None = None

    def __post_init__(self) -> None:
        if isinstance(self.persistence, bool) or not isinstance(self.persistence, int | np.integer):
            raise ValueError(f"persistence must be an int, got {self.persistence!r}")
        if self.persistence < 1:
            raise ValueError(f"persistence must be >= 1 sample, got {self.persistence}")
        if not math.isfinite(self.threshold):
            raise ValueError(f"threshold must be finite, got {self.threshold}")
        object.__setattr__(self, "threshold", float(self.threshold))
        object.__setattr__(self, "persistence", int(self.persistence))

    # ---------------------------------------------------------------- batch
    def triggered(self, fractions: np.ndarray) -> np.ndarray:
        """``(M, n)`` bool: the persistence is met at the sample (not latched).

        True at t when ``fractions[t - persistence + 1 .. t] > threshold`` (all of them).
        """
        f = _as_runs(fractions)
        k = self.persistence
        exceed = f > self.threshold  # NaN: False
        out = np.zeros(exceed.shape, dtype=bool)
        n = exceed.shape[1]
        if k > n:
            return out.reshape(np.shape(fractions))
        c = np.zeros((exceed.shape[0], n + 1), dtype=np.int64)
        np.cumsum(exceed, axis=1, out=c[:, 1:])
        out[:, k - 1 :] = (c[:, k:] - c[:, : n + 1 - k]) == k
        return out.reshape(np.shape(fractions))

    def alarms(self, fractions: np.ndarray) -> np.ndarray:
        """``(M, n)`` bool: in alarm, from the sample the persistence is met to the run's end."""
        trig = _as_runs(self.triggered(fractions))
        return np.logical_or.accumulate(trig, axis=1).reshape(np.shape(fractions))

    def first_alarm(self, fractions: np.ndarray) -> np.ndarray:
        """``(M,)`` int: the sample at which each run's alarm is raised, or -1 if never.

        For one run ``(n,)`` a 0-d array.
        """
        first = first_true(_as_runs(self.triggered(fractions)))
        return first.reshape(np.shape(fractions)[:-1])

    # ---------------------------------------------------------------- live
    def tracker(self) -> AlarmTracker:
        """A sample-by-sample alarm state for one run (the same decisions as :meth:`alarms`)."""
        return AlarmTracker(self)

    # ---------------------------------------------------------------- files
    def to_dict(self) -> dict:
        """JSON-serializable form (stored beside the detector)."""
        return {"format": FORMAT, "format_version": FORMAT_VERSION, **asdict(self)}

    @classmethod
    def from_dict(cls, d: dict) -> AlarmRule:
        """Inverse of :meth:`to_dict`; :class:`DetectorFileError` if it is not an alarm rule."""
        if not isinstance(d, dict) or d.get("format") != FORMAT:
            got = d.get("format") if isinstance(d, dict) else type(d).__name__
            raise DetectorFileError(f"not an alarm rule: format {got!r}, expected {FORMAT!r}")
        if d.get("format_version") != FORMAT_VERSION:
            raise DetectorFileError(
                f"alarm rule format version {d.get('format_version')}, "
                f"this code reads {FORMAT_VERSION}"
            )
        fields = {k: v for k, v in d.items() if k not in ("format", "format_version")}
        try:
            return cls(**fields)
        except (TypeError, ValueError) as exc:
            raise DetectorFileError(f"bad alarm rule {fields}: {exc}") from exc

    def save(self, path: str | Path) -> None:
        """Write :meth:`to_dict` as JSON."""
        Path(path).write_text(json.dumps(self.to_dict(), indent=1) + "\n")

    @classmethod
    def load(cls, path: str | Path) -> AlarmRule:
        """Read a rule written by :meth:`save`."""
        try:
            d = json.loads(Path(path).read_text())
        except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
            raise DetectorFileError(f"{path}: not an alarm rule file ({exc})") from exc
        return cls.from_dict(d)


class AlarmTracker:
    """Live alarm state of one run: ``update(fraction)`` per sample, in order."""

    def __init__(self, rule: AlarmRule) -> None:
        self.rule = rule
        self.reset()

    def reset(self) -> None:
        """Forget the run (a new trial, or the operator acknowledged and restarted)."""
        self.run_length = 0
        self.alarm = False
        self.first_alarm: int | None = None
        self.n_seen = 0

    def update(self, fraction: float) -> bool:
        """Take the next sample's causal fraction (NaN: unavailable); return the alarm state."""
        if fraction > self.rule.threshold:  # False for NaN
            self.run_length += 1
        else:
            self.run_length = 0
        if not self.alarm and self.run_length >= self.rule.persistence:
            self.alarm = True
            self.first_alarm = self.n_seen
        self.n_seen += 1
        return self.alarm


def run_scores(fractions: np.ndarray, persistence: int) -> np.ndarray:
    """``(M,)``: each run's max over t of the ``persistence``-sample running minimum.

    A run alarms under ``AlarmRule(threshold, persistence)`` exactly when its score exceeds
    ``threshold``. NaN counts as not exceeding (-inf); a run shorter than ``persistence``
    scores -inf.
    """
    f = _as_runs(fractions)
    if isinstance(persistence, bool) or int(persistence) != persistence or persistence < 1:
        raise ValueError(f"persistence must be an int >= 1, got {persistence!r}")
    k = int(persistence)
    v = np.where(np.isnan(f), -np.inf, f)
    m, n = v.shape
    if k > n:
        return np.full(m, -np.inf)
    # Running minimum by doubling: after covering w samples, combine with a shifted copy.
    run_min = v.copy()
    w = 1
    while w < k:
        step = min(w, k - w)
        run_min[:, : n - step] = np.minimum(run_min[:, : n - step], run_min[:, step:])
        run_min[:, n - step :] = -np.inf  # windows past the end do not exist
        w += step
    # run_min[:, t] is the min over [t, t + k - 1]; valid for t <= n - k.
    return run_min[:, : n - k + 1].max(axis=1)


def calibrate(fractions_nominal: np.ndarray, target_run_rate: float, persistence: int) -> AlarmRule:
    """The smallest threshold >= 1 whose share of alarmed runs is <= ``target_run_rate``.

    ``fractions_nominal (M, n)``: causal fractions of held-out nominal runs (runs the detector
    was not fitted on). Exact on these runs: a run alarms when its :func:`run_scores` exceeds
    the threshold, so the threshold is the ``(k+1)``-th largest score, ``k`` the most runs the
    budget allows (at least 1.0). The achieved share is an estimate for new runs: verify it on
    further fresh nominal runs with :func:`run_alarm_rate`.
    """
    if not 0.0 <= target_run_rate < 1.0:
        raise ValueError(f"target_run_rate must be in [0, 1), got {target_run_rate}")
    scores = run_scores(fractions_nominal, persistence)
    n_runs = len(scores)
    if n_runs == 0:
        raise ShapeError("fractions_nominal", "(M >= 1, n)", tuple(np.shape(fractions_nominal)))
    allowed = max(k for k in range(n_runs + 1) if k / n_runs <= target_run_rate)
    ranked = np.sort(scores)[::-1]
    threshold = 1.0 if allowed >= n_runs else max(1.0, float(ranked[allowed]))
    if not math.isfinite(threshold):
        raise ValueError(
            f"calibration needs an infinite threshold: {allowed + 1} or more of the {n_runs} "
            "nominal runs have infinite fractions"
        )
    achieved = float(np.mean(scores > threshold))
    return AlarmRule(threshold, int(persistence), float(target_run_rate), n_runs, achieved)


def run_alarm_rate(rule: AlarmRule, fractions: np.ndarray) -> float:
    """Share of runs ``(M, n)`` with an alarm at any sample."""
    return float(np.mean(_as_runs(rule.triggered(fractions)).any(axis=1)))


def sample_alarm_rate(rule: AlarmRule, fractions: np.ndarray, latched: bool = False) -> float:
    """Share of samples at which the persistence is met (``latched``: samples in alarm)."""
    flags = rule.alarms(fractions) if latched else rule.triggered(fractions)
    return float(np.mean(flags))


def first_true(flags: np.ndarray) -> np.ndarray:
    """Index of the first True along the last axis (the samples), or -1 where none is.

    ``(M, n)`` bool -> ``(M,)`` int (a run's first alarm from its alarm flags).
    """
    f = np.asarray(flags)
    return np.where(f.any(axis=-1), f.argmax(axis=-1), -1)


def _as_runs(fractions: np.ndarray) -> np.ndarray:
    """``(M, n)`` view of ``(M, n)`` or one run ``(n,)``."""
    f = np.asarray(fractions)
    if f.ndim == 1:
        return f[None, :]
    if f.ndim != 2:
        raise ShapeError("fractions", "(M, n) or (n,)", f.shape)
    return f
