"""The operator state's confidence: the probability that the reported class is right.

The classifier's probability of the class the state reports is not that probability: the
state reports a class only once the alarm is up and the classifier has named it on the
debounce of samples, and it holds the class while the classifier's probability of it wanders
(on 72 fresh faults the state was right 97.7 % of its named samples while that probability
averaged 0.79). :class:`ConfidenceCalibration` maps it to the frequency with which a named
sample's class was right on the validation split (isotonic regression, scikit-learn), so a
control room reads 0.9 as "right nine times in ten". "Right" is the operator numbers'
"first class right": the reported class is in the trial's confusable set
(:func:`propanom_sim.catalog.confusable_set`); a class named on a nominal run is wrong.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from propanom_sim import catalog

FORMAT = "propanom-confidence"
#: Bins of :func:`expected_calibration_error` (equal width on [0, 1]).
ECE_BINS = 10


@dataclass(frozen=True)
class ConfidenceCalibration:
    """A monotone map from the classifier's probability of the reported class to the
    probability that the class is right: linear between the knots ``(x, y)``, flat beyond."""

    x: tuple[float, ...]
    y: tuple[float, ...]
    #: The command that fitted it (a shipped card says how it was made).
    made_by: str = ""

    def __post_init__(self) -> None:
        x, y = np.asarray(self.x, dtype=np.float64), np.asarray(self.y, dtype=np.float64)
        if x.ndim != 1 or x.shape != y.shape or x.size < 1:
            raise ValueError(
                f"confidence knots must be two equal 1-D lists, got {x.shape}, {y.shape}"
            )
        if np.any(np.diff(x) < 0) or np.any(np.diff(y) < 0):
            raise ValueError("confidence knots must be non-decreasing in x and in y")
        if np.any((y < 0) | (y > 1)) or not np.all(np.isfinite(x)):
            raise ValueError("confidence values must lie in [0, 1], knots be finite")
        object.__setattr__(self, "x", tuple(map(float, x)))
        object.__setattr__(self, "y", tuple(map(float, y)))

    def __call__(self, probability: np.ndarray | float) -> np.ndarray:
        return np.interp(probability, self.x, self.y)

    def to_dict(self) -> dict:
        return {"format": FORMAT, "x": list(self.x), "y": list(self.y), "made_by": self.made_by}

    @classmethod
    def from_dict(cls, d: dict) -> ConfidenceCalibration:
        if d.get("format") != FORMAT:
            raise ValueError(f"not a {FORMAT} table: format {d.get('format')!r}")
        return cls(tuple(d["x"]), tuple(d["y"]), str(d.get("made_by", "")))


def state_confidence(
    state: np.ndarray, proba: np.ndarray, calibration: ConfidenceCalibration | None
) -> np.ndarray:
    """(...) confidence of each sample's state: where a class is reported (state > 0) the
    calibrated probability that it is right (without a calibration, the classifier's
    probability of it); NaN where no class is reported."""
    state = np.asarray(state)
    p = np.take_along_axis(np.asarray(proba), np.clip(state, 0, None)[..., None], -1)[..., 0]
    if calibration is not None:
        p = calibration(p)
    return np.where(state > 0, p, np.nan)


def named_samples(
    states: Sequence[np.ndarray], probas: Sequence[np.ndarray], class_ids: Sequence[int]
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Every sample with a reported class of the runs: (the classifier's probability of the
    reported class, whether the class is right, the run's class), flat."""
    p, right, cls = [], [], []
    for state, proba, c in zip(states, probas, class_ids, strict=True):
        named = np.flatnonzero(np.asarray(state) > 0)
        s = np.asarray(state)[named]
        p.append(np.asarray(proba)[named, s])
        ok = sorted(catalog.confusable_set(int(c))) if c else []
        right.append(np.isin(s, ok))
        cls.append(np.full(named.size, int(c)))
    return np.concatenate(p), np.concatenate(right), np.concatenate(cls)


def fit_confidence(
    probability: np.ndarray, right: np.ndarray, made_by: str = ""
) -> ConfidenceCalibration:
    """Isotonic regression of ``right`` on ``probability`` over named samples."""
    from sklearn.isotonic import IsotonicRegression

    probability, right = np.asarray(probability, dtype=np.float64), np.asarray(right, float)
    if probability.size == 0:
        raise ValueError("no named samples to fit the confidence on")
    iso = IsotonicRegression(y_min=0.0, y_max=1.0, out_of_bounds="clip").fit(probability, right)
    return ConfidenceCalibration(
        tuple(iso.X_thresholds_), tuple(np.clip(iso.y_thresholds_, 0, 1)), made_by
    )


def expected_calibration_error(
    confidence: np.ndarray, right: np.ndarray, n_bins: int = ECE_BINS
) -> float:
    """Expected calibration error: over equal-width confidence bins, the sample-weighted mean
    of |mean confidence - fraction right| (NaN without samples)."""
    confidence, right = np.asarray(confidence, dtype=np.float64), np.asarray(right, float)
    if confidence.size == 0:
        return float("nan")
    bins = np.clip((confidence * n_bins).astype(int), 0, n_bins - 1)
    total = 0.0
    for b in np.unique(bins):
        sel = bins == b
        total += sel.sum() * abs(confidence[sel].mean() - right[sel].mean())
    return float(total / confidence.size)
