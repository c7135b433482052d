"""The operator state at every sample: one rule, the same in batch (``assess``) and live.

What a control room acts on is not the class probabilities but one state per sample:

- ``0``: nominal (no alarm);
- ``1..24``: an anomaly class, reported once the alarm is up and the classifier has named
  the same class on ``debounce`` consecutive samples (the latest such class is shown), and
  some part other than the band check has alarmed (every trained class is a valve fault: a
  run only the band check finds off-nominal is no evidence for one);
- ``-1``: alarmed, but no class reported yet ("unknown anomaly");
- ``-2``: a sensor fault: one transducer fails its validation checks
  (``propanom_detect.sensor_checks``: dropout, stuck, excess noise, an isolated step), the
  channel named with the state. It raises the alarm, is latched, and takes precedence over a
  class: a bad transducer corrupts what the classifier sees.
- ``-3``: an instrument fault: a valve's limit switch the pressures contradict (the switch
  checks of ``propanom_sim.twin.valve_features``: a valve that passed gas where its switch
  says it never opened, or none where it says it left its seat), or the valve telemetry
  lost; the valve and switch named with the state. Latched like a sensor fault, with that
  valve's checks set aside from then on (the other valves stay watched), and while a switch
  disagreement waits for the pressures to tell, no class is newly reported: a valve that
  works is not called failed on its switch's word.

The alarm is causal and latched (``propanom_detect.alarm``): the detector's causal fraction
(backward windows only, per-channel cutoffs in product mode) together with the valve
telemetry's limit checks (``propanom_sim.twin.valve_features.limit_fractions``: any stroke outside
its acceptance band, any uncommanded or partial stroke, an LRV crack or reseat outside the
nominal family's range, the pressure slope of a volume its valves hold closed outside the
nominal family's at the same isolation age) and, where the card has one, the band check
(``propanom_detect.redlines.BandRedlines``: the channels whose nominal trajectory the loading
schedule sets, against the nominal family's envelope at the same sample; its margin
calibrated so that the whole alarm keeps its nominal budget), held above the calibrated
threshold for the rule's persistence. The classifier sees the inputs it was trained on.

Batch and live share :class:`StateMachine`; the batch detector and classifier paths equal the
streaming ones bit for bit (tests/test_monitor.py), so ``assess`` is what the graph publishes.
"""

from __future__ import annotations

import json
import os
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from propanom_classify.confidence import ConfidenceCalibration, state_confidence
from propanom_classify.evidence import NO_CHANNEL, Evidence
from propanom_classify.instrument_faults import NO_INSTRUMENT, instrument_at, instruments_of
from propanom_classify.metrics import INSTRUMENT_FAULT, SENSOR_FAULT, UNKNOWN
from propanom_classify.reasons import instrument_reason, sensor_reason
from propanom_classify.state_kernel import run_states
from propanom_detect.alarm import AlarmRule, AlarmTracker
from propanom_detect.detector import MDistanceDetector
from propanom_detect.redlines import Redlines
from propanom_detect.sensor_checks import SensorChecks
from propanom_sim import catalog
from propanom_sim.twin.design import DEFAULT_DESIGN, PlantDesign
from propanom_sim.twin.stroke_reference import (
    BAND_MARGIN,
    STAGES,
    TIMING_FEATURES,
    StrokeReference,
)
from propanom_sim.twin.valve_features import (
    feature_bands,
    limit_fractions,
    slope_table,
    trial_valve_features,
)

#: What a monitor's model and detector may take: the sensors, then the valve features.
MODEL_INPUTS: tuple[str, ...] = catalog.INPUT_SETS["sensors+valves"]
#: Every input a monitor uses, in column order: :data:`MODEL_INPUTS`, then the switch
#: checks (which make the state; no model or detector takes them).
ALL_INPUTS: tuple[str, ...] = MODEL_INPUTS + catalog.SWITCH_CHECKS
VALVE_COLUMNS = slice(len(catalog.CHANNELS), len(MODEL_INPUTS))
SWITCH_CHECK_COLUMNS = slice(len(MODEL_INPUTS), len(ALL_INPUTS))
#: A stroke stage whose first measurement in a run is already off the monitor's reference by
#: at most this fraction of the valve's stroke is another build of the valve, not a failure
#: (the catalog's slowest-to-see opening, 25 ms on SOV-PT, is half its stroke; a second
#: build strokes within +-15 %): the stage is set aside for the run and said once.
MISMATCH_FRACTION = 0.3
_TIMING_NAMES = [n for n in catalog.VALVE_FEATURES if n in TIMING_FEATURES]
_TIMING_COLUMNS = np.array([ALL_INPUTS.index(n) for n in _TIMING_NAMES])
_LRV_TIMING = np.array(
    [TIMING_FEATURES[n][0] == catalog.VALVES.index("LRV") for n in _TIMING_NAMES]
)
#: An LRV of another build: its partial strokes (the classifier sees 0, as in a nominal run)
#: and the limit on the reseats that end them (the classifier keeps the reseat shift: a crack
#: shift without its reseat shift is what a high crack looks like to it).
_PARTIAL_COLUMN = ALL_INPUTS.index("lrv_partial_stroke")
#: A relief valve may simmer a time or two as it relieves (nominal vehicles: at most 3
#: partial strokes in a run, most 1); a shifted crack or reseat makes it cycle without ever
#: reaching full open, stroke after stroke (3 to 22 in a run, measured on the twin's LRV low
#: crack and high reseat). The partial strokes of a run before this many are a simmer: not
#: judged (the classifier and the limit check see 0), the rest are. Only partial strokes
#: about as long as the LRV's travel out and back are a simmer (the reference's open and
#: close travel, by 1 + BAND_MARGIN): an LRV that fails open leaves its seat for 1.3-1.5 s.
SIMMER_PARTIAL_STROKES = 3
_RESEAT_COLUMN = ALL_INPUTS.index("lrv_reseat_shift")


class ReferenceMismatch:
    """Stroke stages of one run whose first measurement is already off the reference.

    ``push(x)`` takes one sample's inputs (len(ALL_INPUTS),) and returns them with the timing
    features of such stages set to 0 from then on (neither their limit check nor the
    classifier sees a build difference as a failure); :attr:`found` lists them as
    (feature name, first excess s). :meth:`apply` is the same over a whole run at once.

    An LRV that strokes off the reference is another build of the relief valve, and its
    simmer (off the seat and back without reaching full open) is not what the reference's
    limits were fitted on: a slower or larger LRV simmers where the twin's does not, with
    partial strokes as long as a low crack's or a high reseat's, and a simmer's reseat reads
    up to 12 kPa below a full stroke's (beyond the twin family's reseat range). From the
    first such LRV stage on, the partial-stroke feature is set aside too
    (:attr:`partial_set_aside`) and the reseat shift's limit (:meth:`for_limits`; the
    classifier still sees it); the crack shift stays watched.

    On any LRV, a run's first :data:`SIMMER_PARTIAL_STROKES` - 1 partial strokes no longer
    than :attr:`simmer_s` are a simmer and read 0 (:attr:`simmers` counts the run's partial
    strokes).
    """

    def __init__(self, reference: StrokeReference) -> None:
        t_open, t_close = reference.stroke_times()
        v = [TIMING_FEATURES[n][0] for n in _TIMING_NAMES]
        self._limit = MISMATCH_FRACTION * np.maximum(np.take(t_open, v), np.take(t_close, v))
        lrv = reference.nominal_s[catalog.VALVES.index("LRV")]
        travel = lrv[STAGES.index("open_travel")] + lrv[STAGES.index("close_travel")]
        #: The longest partial stroke that may be a simmer (s).
        self.simmer_s = (1.0 + BAND_MARGIN) * travel
        self.reset()

    def reset(self) -> None:
        self._seen = np.zeros(len(_TIMING_COLUMNS), dtype=bool)
        self._masked = np.zeros(len(_TIMING_COLUMNS), dtype=bool)
        self.found: list[tuple[str, float]] = []
        #: Whether the LRV's simmer is set aside (an LRV stage was, earlier).
        self.partial_set_aside = False
        self._lrv_from = 0  # the sample it was, in a run given to apply
        #: Partial strokes of the run so far (each a new nonzero value of the feature).
        self.simmers = 0
        self._partial = 0.0

    def _simmer(self, x: np.ndarray) -> np.ndarray:
        """One sample: its partial stroke read 0 while the run has had too few."""
        p = x[_PARTIAL_COLUMN]
        if p != 0.0 and p != self._partial:
            self.simmers += 1
        self._partial = p
        if 0.0 < p <= self.simmer_s and self.simmers < SIMMER_PARTIAL_STROKES:
            x = x.copy()
            x[_PARTIAL_COLUMN] = 0.0
        return x

    def _simmers(self, x: np.ndarray) -> np.ndarray:
        """:meth:`_simmer` over a whole run."""
        p = x[:, _PARTIAL_COLUMN]
        new = (p != 0.0) & (p != np.concatenate(([0.0], p[:-1])))
        count = np.cumsum(new)
        self.simmers = int(count[-1]) if len(count) else 0
        self._partial = float(p[-1]) if len(p) else 0.0
        early = (p > 0.0) & (p <= self.simmer_s) & (count < SIMMER_PARTIAL_STROKES)
        if not early.any():
            return x
        x = x.copy()
        x[early, _PARTIAL_COLUMN] = 0.0
        return x

    def push(self, x: np.ndarray) -> np.ndarray:
        x = self._simmer(x)
        t = x[_TIMING_COLUMNS]
        first = ~self._seen & (t != 0.0)
        if first.any():
            new = first & (np.abs(t) <= self._limit)
            for j in np.flatnonzero(new):
                self.found.append((_TIMING_NAMES[j], float(t[j])))
            self._masked |= new
            self._seen |= first
            self.partial_set_aside = bool((self._masked & _LRV_TIMING).any())
        if self._masked.any():
            x = x.copy()
            x[_TIMING_COLUMNS[self._masked]] = 0.0
            if self.partial_set_aside:
                x[_PARTIAL_COLUMN] = 0.0
        return x

    def apply(self, x: np.ndarray) -> np.ndarray:
        """:meth:`push` over every sample of a fresh run ``x (T, len(ALL_INPUTS))``: each
        stage's first nonzero sample decides it, so no loop over the samples."""
        self.reset()
        x = self._simmers(x)
        t = x[:, _TIMING_COLUMNS]
        nonzero = t != 0.0
        seen = nonzero.any(axis=0)
        k = nonzero.argmax(axis=0)  # the first nonzero sample of each stage
        first = t[k, np.arange(t.shape[1])]
        masked = seen & (np.abs(first) <= self._limit)
        for j in sorted(np.flatnonzero(masked), key=lambda j: (k[j], j)):
            self.found.append((_TIMING_NAMES[j], float(first[j])))
        self._seen, self._masked = seen, masked
        self.partial_set_aside = bool((masked & _LRV_TIMING).any())
        if not masked.any():
            return x
        x = x.copy()
        later = np.arange(t.shape[0])[:, None] >= k[None, :]
        cols = _TIMING_COLUMNS[masked]
        x[:, cols] = np.where(later[:, masked], 0.0, x[:, cols])
        if self.partial_set_aside:
            self._lrv_from = int(k[masked & _LRV_TIMING].min())
            x[self._lrv_from :, _PARTIAL_COLUMN] = 0.0
        return x

    def for_limits(self, x: np.ndarray) -> np.ndarray:
        """What the valve limit checks see of inputs :meth:`push` or :meth:`apply` returned
        (one sample, or the whole run): with the LRV's simmer set aside, no reseat shift."""
        if not self.partial_set_aside:
            return x
        x = x.copy()
        if x.ndim == 1:
            x[_RESEAT_COLUMN] = 0.0
        else:
            x[self._lrv_from :, _RESEAT_COLUMN] = 0.0
        return x


def mismatch_lines(found: Sequence[tuple[str, float]], reference: StrokeReference) -> list[str]:
    """What an operator reads of :attr:`ReferenceMismatch.found`: per valve and stroke, how
    long it took against the monitor's reference, and what to do."""
    out = []
    for name, excess in found:
        v, stage = TIMING_FEATURES[name]
        ref = reference.nominal_s[v][STAGES.index(stage)]
        lrv = (
            " (its partial strokes and reseats are not judged until then)"
            if catalog.VALVES[v] == "LRV"
            else ""
        )
        out.append(
            f"{catalog.VALVES[v]} {stage.replace('_', ' ')} takes {1e3 * (ref + excess):.0f} ms, "
            f"the monitor's reference is {1e3 * ref:.0f} ms: commission it on this vehicle's "
            f"nominal runs{lrv}"
        )
    return out


@dataclass
class Assessment:
    """The monitor's view of one run (T samples)."""

    trial_id: str
    state: np.ndarray  # (T,) int: 0 nominal, 1..24 class, -1 unknown anomaly, -2 sensor fault
    proba: np.ndarray  # (T, 25) class probabilities
    overall: np.ndarray  # (T,) causal alarm fraction, 1 = alarm level (detector, valve limits)
    alarm: np.ndarray  # (T,) bool, latched
    sensor_channel: np.ndarray | None = None  # (T,) latched faulty channel index, -1 none
    #: Stroke stages off the monitor's reference from their first stroke (another build of the
    #: valve: set aside, never a class), in operator's words (:func:`mismatch_lines`).
    vehicle_warnings: list[str] | None = None
    #: (T,) the probability that the reported class is right (the card's calibration,
    #: :mod:`propanom_classify.confidence`); NaN where no class is reported.
    confidence: np.ndarray | None = None
    #: (T,) why the alarm stands (:mod:`propanom_classify.reasons`): "" before the alarm, then
    #: the part that raised it and what it saw, a sensor check's once one fails.
    reason: np.ndarray | None = None
    #: (T,) the latched lying instrument (evidence.instrument_at; NO_INSTRUMENT none):
    #: :func:`propanom_classify.evidence.instrument_names` gives its valve and switch.
    instrument: np.ndarray | None = None

    @property
    def first_report(self) -> int:
        """Index of the first sample with a reported class, or -1."""
        hit = np.flatnonzero(self.state > 0)
        return int(hit[0]) if hit.size else -1

    @property
    def reported_class(self) -> int:
        """The first reported class (0 if none)."""
        k = self.first_report
        return int(self.state[k]) if k >= 0 else 0


def classifier_score(proba: np.ndarray) -> np.ndarray:
    """The classifier's alarm score: 2 (1 - P(nominal)), above 1 where a fault is likelier."""
    return 2.0 * (1.0 - np.asarray(proba, dtype=np.float64)[..., catalog.NOMINAL])


class StateMachine:
    """Latched alarm + debounced class -> operator state, one sample at a time.

    The alarm is raised by the rule on the causal fraction (the detector and valve checks,
    and the band check where there is one), or by the classifier's rule on
    :func:`classifier_score` (each calibrated to its share of the nominal budget). A class is
    reported only once the alarm stands without the band check too.
    """

    def __init__(
        self, rule: AlarmRule, debounce: int, classifier_rule: AlarmRule | None = None
    ) -> None:
        if debounce < 1:
            raise ValueError(f"debounce must be >= 1, got {debounce}")
        self.tracker = AlarmTracker(rule)
        #: The same rule on the fraction without the band check: the evidence a class needs.
        self.evidence_tracker = AlarmTracker(rule)
        self.classifier_tracker = AlarmTracker(classifier_rule) if classifier_rule else None
        self.debounce = int(debounce)
        self.reset()

    def reset(self) -> None:
        self.tracker.reset()
        self.evidence_tracker.reset()
        if self.classifier_tracker is not None:
            self.classifier_tracker.reset()
        self._run_class = -1
        self._run_length = 0
        self._reported = 0
        #: The latched faulty channel (index into catalog.CHANNELS), NO_CHANNEL if none.
        self.sensor_channel = NO_CHANNEL
        #: The latched lying instrument (evidence.instrument_at), NO_INSTRUMENT if none.
        self.instrument = NO_INSTRUMENT

    def step(
        self,
        fraction: float,
        proba: np.ndarray,
        sensor_channel: int = NO_CHANNEL,
        band_fraction: float = float("nan"),
        instrument: int = NO_INSTRUMENT,
        switch_pending: bool = False,
    ) -> tuple[int, bool]:
        """(state, alarm) after one sample with causal fraction ``fraction`` (without the band
        check), ``proba``, the channel failing its sensor checks at this sample (NO_CHANNEL:
        none), the band check's fraction (NaN: none), the instrument found lying here
        (NO_INSTRUMENT: none) and whether a switch disagreement waits for the pressures."""
        alarm = self.tracker.update(float(np.fmax(fraction, band_fraction)))
        evidence = self.evidence_tracker.update(float(fraction))
        if self.classifier_tracker is not None:
            score = float(classifier_score(proba))
            by_classifier = self.classifier_tracker.update(score)
            alarm, evidence = alarm or by_classifier, evidence or by_classifier
        if self.sensor_channel == NO_CHANNEL and sensor_channel != NO_CHANNEL:
            self.sensor_channel = int(sensor_channel)
        if self.sensor_channel != NO_CHANNEL:
            return SENSOR_FAULT, True
        if self.instrument == NO_INSTRUMENT and instrument != NO_INSTRUMENT:
            self.instrument = int(instrument)
        if self.instrument != NO_INSTRUMENT:
            return INSTRUMENT_FAULT, True
        cls = int(np.argmax(proba))
        if cls == self._run_class:
            self._run_length += 1
        else:
            self._run_class, self._run_length = cls, 1
        if not alarm:
            return catalog.NOMINAL, False
        if (
            evidence
            and cls != catalog.NOMINAL
            and self._run_length >= self.debounce
            and not switch_pending
        ):
            self._reported = cls
        return (self._reported if self._reported else UNKNOWN), True


@dataclass(frozen=True)
class StateRules:
    """What turns evidence and probabilities into the operator state: a card's alarm rule
    (its threshold is what the detector's fraction is over; the state machine takes the
    fraction at 1 = alarm level with its persistence), the classifier's rule, the debounce
    and the confidence calibration. All a monitor node loads of a card."""

    rule: AlarmRule
    classifier_rule: AlarmRule | None = None
    debounce: int = 3
    confidence: ConfidenceCalibration | None = None

    @classmethod
    def from_card(cls, card: dict) -> StateRules:
        """The rules of a card's JSON (KeyError, TypeError or ValueError where it has none)."""
        return cls(
            AlarmRule.from_dict(card["alarm"]),
            AlarmRule.from_dict(card["classifier_alarm"]) if "classifier_alarm" in card else None,
            int(card.get("debounce", 3)),
            ConfidenceCalibration.from_dict(card["confidence"]) if "confidence" in card else None,
        )

    def state_machine(self) -> StateMachine:
        level = AlarmRule(threshold=1.0, persistence=self.rule.persistence)
        return StateMachine(level, self.debounce, self.classifier_rule)


def read_card(card: str | os.PathLike[str]) -> tuple[Path, dict]:
    """(path, JSON) of the monitor card at ``card``; FileNotFoundError where there is none."""
    path = Path(card)
    if not path.is_file():
        raise FileNotFoundError(f"{path}: no monitor card")
    return path, json.loads(path.read_text())


def load_card_classifier(card: str | os.PathLike[str], device: str = "cpu"):
    """The classifier of the monitor card at ``card`` (nothing else is loaded)."""
    from propanom_classify.modelfile import load_model

    path, c = read_card(card)
    return load_model(path.parent / c["model"], device=device)


def load_state_rules(card: str | os.PathLike[str]) -> StateRules:
    """The :class:`StateRules` of the monitor card at ``card`` (nothing else is loaded)."""
    return StateRules.from_card(read_card(card)[1])


def hold_last_good(x: np.ndarray) -> np.ndarray:
    """``x (..., T, C)`` with each non-finite value replaced by the channel's last finite one
    (the first finite one before any): what a ground system shows for a dropped sensor."""
    x = np.asarray(x, dtype=np.float64)
    bad = ~np.isfinite(x)
    if not bad.any():
        return x
    t = np.arange(x.shape[-2])[:, None]
    last = np.maximum.accumulate(np.where(bad, -1, t), axis=-2)
    first = np.argmax(~bad, axis=-2)[..., None, :]
    idx = np.where(last < 0, first, last)
    return np.take_along_axis(x, idx, axis=-2)


def with_switch_checks(x: np.ndarray) -> np.ndarray:
    """Inputs ``x (..., len(MODEL_INPUTS) or len(ALL_INPUTS))`` with the switch checks'
    columns: inputs without them (a dataset's, which carries no limit switches' verdicts)
    read 0 there, so they never make an instrument state."""
    x = np.asarray(x, dtype=np.float64)
    if x.shape[-1] == len(ALL_INPUTS):
        return x
    if x.shape[-1] != len(MODEL_INPUTS):
        raise ValueError(
            f"inputs must have {len(ALL_INPUTS)} columns (monitor.ALL_INPUTS) or "
            f"{len(MODEL_INPUTS)} (without the switch checks), got {x.shape[-1]}"
        )
    return np.concatenate([x, np.zeros((*x.shape[:-1], len(catalog.SWITCH_CHECKS)))], axis=-1)


def run_inputs(run: Any, reference: StrokeReference | None = None) -> tuple[str, np.ndarray]:
    """(trial id, (T, len(ALL_INPUTS)) float64 inputs) of a Trial (its valve features measured
    against ``reference``, default the twin design's prior) or a (trial_id, array) pair (taken
    as it is: its valve features must have been measured against the monitor's reference)."""
    if isinstance(run, tuple) and len(run) == 2:
        trial_id, x = run
        x = np.asarray(x, dtype=np.float64)
        if x.ndim != 2 or x.shape[1] not in (len(MODEL_INPUTS), len(ALL_INPUTS)):
            raise ValueError(
                f"run {trial_id!r}: inputs must be (T, {len(ALL_INPUTS)}) (monitor.ALL_INPUTS) "
                f"or (T, {len(MODEL_INPUTS)}) without the switch checks, got {x.shape}"
            )
        return str(trial_id), with_switch_checks(x)
    if hasattr(run, "sensors") and hasattr(run, "events"):
        x = np.concatenate([run.sensors, trial_valve_features(run, reference, checks=True)], axis=1)
        seed = getattr(run.settings, "seed", None)
        return f"class{run.class_id:02d}-seed{seed}", x
    raise ValueError(
        f"a run must be a propanom_sim Trial or a (trial_id, inputs) pair, got {type(run).__name__}"
    )


class Monitor:
    """Detector + alarm rule + classifier -> the operator state (see the module docstring)."""

    def __init__(
        self,
        classifier,
        detector: MDistanceDetector,
        rule: AlarmRule,
        *,
        shift_bounds: list[list[float]] | None = None,
        slope_bounds: list | None = None,
        classifier_rule: AlarmRule | None = None,
        debounce: int = 3,
        sensor_checks: SensorChecks | None = None,
        band: Redlines | None = None,
        card: dict | None = None,
        design: PlantDesign | None = None,
        stroke_reference: StrokeReference | None = None,
        confidence: ConfidenceCalibration | None = None,
    ) -> None:
        self.classifier = classifier
        #: The classifier's probability of the reported class -> the probability that it is
        #: right (None: the probability itself, a card made before the calibration).
        self.confidence = confidence
        #: The build of the plant the monitor was made for (the twin's unless commissioned).
        self.design = DEFAULT_DESIGN if design is None else design
        #: What the valve features' strokes are measured against (the design's prior unless
        #: fitted on a nominal family: the shipped card's on the twin, a commissioned one's on
        #: the vehicle's own runs).
        self.stroke_reference = (
            StrokeReference.from_design(self.design)
            if stroke_reference is None
            else stroke_reference
        )
        self._feature_bands = feature_bands(self.stroke_reference)
        #: The vehicle runs a commissioned monitor was commissioned on (None: not one).
        self.commissioning_runs: list | None = None
        #: The folder of the card the monitor was loaded from (its model file is there).
        self.card_dir: Path | None = None
        #: None: no sensor validation (the state never names a sensor fault).
        self.sensor_checks = sensor_checks
        self.detector = detector
        self.rule = rule
        self.classifier_rule = classifier_rule
        #: None: no valve limit checks (the paper's mode: 7 channels only).
        self.shift_bounds = shift_bounds
        #: None: no isolated-volume slope limits (a card made before them).
        self.slope_bounds = slope_bounds
        self._slope_table = None if slope_bounds is None else slope_table(slope_bounds)
        #: None: no band redline on the sensors (the paper's mode, and cards before it).
        self.band = band
        self._band_cols = None if band is None else _columns(band.channels_)
        self.debounce = int(debounce)
        self.card = card or {}
        assert detector.channels is not None
        self._det_cols = _columns(detector.channels)
        self._clf_cols = _columns(classifier.inputs)

    def replace(self, **changes: Any) -> Monitor:
        """A monitor with these parts (the constructor's keywords) and this one's others."""
        parts = {
            "classifier": self.classifier,
            "detector": self.detector,
            "rule": self.rule,
            "shift_bounds": self.shift_bounds,
            "slope_bounds": self.slope_bounds,
            "classifier_rule": self.classifier_rule,
            "debounce": self.debounce,
            "sensor_checks": self.sensor_checks,
            "band": self.band,
            "card": self.card,
            "design": self.design,
            "stroke_reference": self.stroke_reference,
            "confidence": self.confidence,
        }
        unknown = sorted(set(changes) - set(parts))
        if unknown:
            raise TypeError(f"a monitor has no part {unknown}; its parts: {sorted(parts)}")
        out = Monitor(**(parts | changes))
        out.card_dir = self.card_dir  # where its model file lies, whatever part changed
        return out

    # ------------------------------------------------------------------ batch
    def causal_fraction(self, x: np.ndarray) -> np.ndarray:
        """(M, T) causal alarm fraction of inputs ``x (M, T, len(ALL_INPUTS))``, 1 = alarm level.

        The larger of :meth:`fraction_without_band` and the band check's fraction
        (:meth:`band_fraction`).
        """
        f = self.fraction_without_band(x)
        return f if self.band is None else np.fmax(f, self.band_fraction(x))

    def fraction_without_band(
        self, x: np.ndarray, limits_x: np.ndarray | None = None
    ) -> np.ndarray:
        """(M, T) the larger of the detector's causal fraction over the rule's calibrated
        threshold and the valve limit fractions (whose limits need no calibration) of
        ``limits_x`` (default ``x``: what :meth:`ReferenceMismatch.for_limits` gives)."""
        f = self.detector.causal_fractions(x[..., self._det_cols]) / self.rule.threshold
        if self.shift_bounds is not None:
            lim = x if limits_x is None else limits_x
            f = np.fmax(f, self.limit_fractions(lim).max(axis=-1))
        return f

    def band_fraction(self, x: np.ndarray) -> np.ndarray:
        """(M, T) the band redline's fraction of inputs ``x (M, T, len(ALL_INPUTS))``:
        ``(1 + e) / (1 + margin)``, ``e`` the largest excess of a band's channel over its band
        at the sample (in units of the band's width), so 1 is the widened band's edge. NaN past
        the samples the band covers. The alarm rule's persistence applies to it, not the
        band's own (``propanom-study --band`` fits it with persistence 1)."""
        assert self.band is not None
        band_n = self.band.n_samples_
        n = min(x.shape[1], band_n)
        sensors = x[:, :n][..., self._band_cols]
        if n < band_n:  # excess() takes whole runs: pad a shorter one to the band's length
            pad = np.zeros((x.shape[0], band_n - n, sensors.shape[2]))
            sensors = np.concatenate([sensors, pad], axis=1)
        out = np.full(x.shape[:2], np.nan)
        e = self.band.excess(sensors)[:, :n].max(axis=-1)
        out[:, :n] = (1.0 + e) / (1.0 + self.band.margin)
        return out

    def band_fraction_at(self, index: int, x: np.ndarray) -> float:
        """:meth:`band_fraction` of one sample ``x (len(ALL_INPUTS),)``, the run's ``index``."""
        assert self.band is not None
        if index >= self.band.n_samples_:
            return float("nan")
        e = self.band.excess_at(index, x[self._band_cols]).max()
        return float((1.0 + e) / (1.0 + self.band.margin))

    def limit_fractions(self, x: np.ndarray) -> np.ndarray:
        """(..., 31) valve-telemetry limit fractions of inputs ``x (..., len(ALL_INPUTS))``."""
        assert self.shift_bounds is not None
        return limit_fractions(
            x[..., VALVE_COLUMNS],
            self.shift_bounds,
            self._slope_table,
            self._feature_bands,
        )

    def sensor_faults(self, x: np.ndarray) -> np.ndarray:
        """(M, T) the channel failing its sensor checks at each sample (the lowest index when
        several do), NO_CHANNEL where none does or without checks."""
        n_sensors = len(catalog.CHANNELS)
        if self.sensor_checks is None:
            return np.full(x.shape[:2], NO_CHANNEL)
        flags = self.sensor_checks.flags(x[..., :n_sensors]) > 0
        return np.where(flags.any(axis=-1), flags.argmax(axis=-1), NO_CHANNEL)

    def assess_inputs(self, trial_ids: Sequence[str], x: np.ndarray) -> list[Assessment]:
        """Assess runs given as inputs ``x (M, T, len(ALL_INPUTS))`` (or without the switch
        checks: :func:`with_switch_checks`).

        Non-finite sensor values (a transducer dropout) fail the sensor checks; the detector
        and classifier see the channel's last good value in their place."""
        x = with_switch_checks(x)
        sensor = self.sensor_faults(x)
        instrument, pending = instruments_of(x[..., SWITCH_CHECK_COLUMNS])
        x = hold_last_good(x)
        warnings = []
        limits_x = x
        if self.shift_bounds is not None:  # valve features: build differences set aside
            mismatch = ReferenceMismatch(self.stroke_reference)
            runs, limit_runs = [], []
            for run in x:
                runs.append(mismatch.apply(run))
                limit_runs.append(mismatch.for_limits(runs[-1]))
                warnings.append(mismatch_lines(mismatch.found, self.stroke_reference))
            x, limits_x = np.stack(runs), np.stack(limit_runs)
        rest = self.fraction_without_band(x, limits_x)
        band = np.full(rest.shape, np.nan) if self.band is None else self.band_fraction(x)
        overall = np.fmax(rest, band)
        proba = self.classifier.predict_proba(x[..., self._clf_cols])
        score = classifier_score(proba)
        top = np.argmax(proba, axis=-1)
        clf_rule = self.classifier_rule
        states = [
            run_states(
                rest[i],
                band[i],
                score[i],
                top[i],
                sensor[i].astype(np.int64),
                instrument[i],
                pending[i],
                self.rule.persistence,
                clf_rule.threshold if clf_rule is not None else np.inf,
                clf_rule.persistence if clf_rule is not None else 0,
                self.debounce,
            )
            for i in range(len(trial_ids))
        ]
        reasons = self._reasons(x, limits_x, proba, states)
        return [
            Assessment(
                str(trial_id),
                state,
                proba[i],
                overall[i],
                alarm,
                channel,
                warnings[i] if warnings else [],
                state_confidence(state, proba[i], self.confidence),
                reasons[i],
                lying,
            )
            for i, (trial_id, (state, alarm, channel, lying)) in enumerate(
                zip(trial_ids, states, strict=True)
            )
        ]

    def _reasons(
        self, x: np.ndarray, limits_x: np.ndarray, proba: np.ndarray, states: list
    ) -> list[np.ndarray]:
        """(T,) reason per sample of each run (:attr:`Assessment.reason`): the detector's
        per-channel fractions taken in one pass over the alarmed runs."""
        out = [np.full(x.shape[1], "", dtype=object) for _ in states]
        alarmed = [i for i, (_, alarm, _, _) in enumerate(states) if alarm.any()]
        if alarmed:
            per_channel = self.detector.causal_channel_fractions(x[alarmed][..., self._det_cols])
            for j, i in enumerate(alarmed):
                k = int(np.argmax(states[i][1]))
                evidence = self.evidence_at(k, x[i, k], limits_x[i, k], np.nan, per_channel[j, k])
                out[i][k:] = evidence.reason(proba[i, k], self.rule.threshold)
        for i, (state, _, channel, lying) in enumerate(states):
            faulty = np.flatnonzero(state == SENSOR_FAULT)
            if faulty.size:
                out[i][faulty[0] :] = sensor_reason(int(channel[faulty[0]]))
            faulty = np.flatnonzero(state == INSTRUMENT_FAULT)
            if faulty.size:
                out[i][faulty[0] :] = instrument_reason(int(lying[faulty[0]]))
        return out

    def evidence_at(
        self,
        index: int,
        x: np.ndarray,
        limits_x: np.ndarray,
        detector_overall: float,
        detector_per_channel: np.ndarray,
        sensor_channel: int = NO_CHANNEL,
        detection: Any = None,
    ) -> Evidence:
        """What the checks see at sample ``index`` of a run: ``x (len(ALL_INPUTS),)`` its
        inputs as the monitor saw them (build differences set aside; ``limits_x``: as its
        valve checks saw them), the detector's causal fractions there (overall and per
        channel, over its cutoff), the channel failing its sensor checks, and the
        detector's one-sample StreamFractions (``detection``, kept for its node)."""
        assert self.detector.channels is not None
        fraction = float(detector_overall) / self.rule.threshold
        valve = valve_x = None
        if self.shift_bounds is not None:
            valve = self.limit_fractions(limits_x)
            valve_x = limits_x[VALVE_COLUMNS]
            fraction = float(np.fmax(fraction, valve.max()))
        band, band_channels = float("nan"), None
        if self.band is not None and index < self.band.n_samples_:
            e = self.band.excess_at(index, x[self._band_cols])
            band_channels = (1.0 + e) / (1.0 + self.band.margin)
            band = float(band_channels.max())
        instrument, pending = instrument_at(x[SWITCH_CHECK_COLUMNS])
        return Evidence(
            fraction,
            band,
            int(sensor_channel),
            tuple(self.detector.channels),
            np.asarray(detector_per_channel),
            valve,
            valve_x,
            () if self.band is None else tuple(self.band.channels_),
            band_channels,
            detection,
            instrument,
            pending,
        )

    def assess(self, runs: Sequence[Any]) -> list[Assessment]:
        """Assess simulated Trials (or (trial_id, inputs) pairs); one Assessment per run."""
        pairs = [run_inputs(r, self.stroke_reference) for r in runs]
        lengths = {x.shape[0] for _, x in pairs}
        if len(lengths) > 1:  # runs of different lengths: one batch each
            return [a for p in pairs for a in self.assess_inputs([p[0]], p[1][None])]
        return self.assess_inputs([p[0] for p in pairs], np.stack([x for _, x in pairs]))

    @property
    def state_rules(self) -> StateRules:
        """The rules that turn this monitor's evidence and probabilities into the state."""
        return StateRules(self.rule, self.classifier_rule, self.debounce, self.confidence)

    def state_machine(self) -> StateMachine:
        return self.state_rules.state_machine()


def _columns(names: Sequence[str]) -> np.ndarray:
    missing = [n for n in names if n not in ALL_INPUTS]
    if missing:
        raise ValueError(f"inputs {missing} are not monitor inputs (catalog.INPUT_SETS)")
    return np.array([ALL_INPUTS.index(n) for n in names])


# ---------------------------------------------------------------------- the shipped monitor
#: The shipped monitor's card: model file, detector recipe and alarm rule.
DEFAULT_CARD = Path(__file__).resolve().parents[2] / "models" / "propanom-monitor.json"


#: The twin's version in a cached detector's key: a twin whose nominal runs changed (issue 20:
#: the valves' run-to-run stroke scatter) must not reuse a detector fitted on the old ones.
TWIN_VERSION = 2


def cache_dir() -> Path:
    """Where refitted detectors are cached ($PROPANOM_CACHE, else ~/.cache/propanom)."""
    return Path(os.environ.get("PROPANOM_CACHE", Path.home() / ".cache" / "propanom"))


def load_monitor(card: str | os.PathLike[str] | None = None, *, say=print) -> Monitor:
    """The monitor a card describes (default: the shipped one).

    The detector is too large for git (hundreds of MB): the card names the nominal twin
    seeds and settings it was fitted with, and it is refitted from the twin on first use
    (about a minute) and cached under :func:`cache_dir`, keyed by its recipe. A card may
    instead name a fitted detector file (``"detector_file"``, relative to the card). Its band
    redline (``"band"``) is a file beside it.
    """
    from propanom_classify.modelfile import load_model

    path = Path(card) if card is not None else DEFAULT_CARD
    detector = MDistanceDetector.load(card_detector_file(path, say=say))
    c = json.loads(path.read_text())
    model = load_model(path.parent / c["model"])
    rule = AlarmRule.from_dict(c["alarm"])
    m = Monitor(
        model,
        detector,
        rule,
        shift_bounds=c.get("shift_bounds"),
        slope_bounds=c.get("slope_bounds"),
        classifier_rule=AlarmRule.from_dict(c["classifier_alarm"])
        if "classifier_alarm" in c
        else None,
        debounce=int(c.get("debounce", 3)),
        sensor_checks=SensorChecks.from_dict(c["sensor_checks"]) if "sensor_checks" in c else None,
        band=Redlines.load(path.parent / c["band"]["file"]) if "band" in c else None,
        card=c,
        design=PlantDesign.from_dict(c["design"]) if "design" in c else None,
        stroke_reference=StrokeReference.from_dict(c["stroke_reference"])
        if "stroke_reference" in c
        else None,
        confidence=ConfidenceCalibration.from_dict(c["confidence"]) if "confidence" in c else None,
    )
    m.card_dir = path.parent
    runs_file = c.get("commissioning", {}).get("runs_file")
    if runs_file is not None:
        from propanom_classify.vehicle_runs import load_runs

        m.commissioning_runs = load_runs(path.parent / runs_file)
    return m


def fitted_detector(recipe: dict, *, say=print) -> MDistanceDetector:
    """The detector of ``recipe`` (settings, channels, nominal seeds), cached on disk."""
    return MDistanceDetector.load(fitted_detector_file(recipe, say=say))


def detector_cache_file(recipe: dict) -> Path:
    """Where the detector of ``recipe`` is cached (keyed by the recipe and the twin's version)."""
    import hashlib

    keyed = {"twin": TWIN_VERSION, **recipe}
    key = hashlib.sha256(json.dumps(keyed, sort_keys=True).encode()).hexdigest()[:16]
    return cache_dir() / f"detector-{key}.npz"


def cache_detector(detector: MDistanceDetector, recipe: dict) -> Path:
    """Save a detector fitted elsewhere (commissioning) where ``recipe``'s is looked for."""
    path = detector_cache_file(recipe)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_suffix(".tmp.npz")
    detector.save(tmp)
    os.replace(tmp, path)
    return path


def fitted_detector_file(recipe: dict, *, say=print) -> Path:
    """The cached file of the detector of ``recipe``, fitted from the twin if not there yet."""
    path = detector_cache_file(recipe)
    if path.is_file():
        return path
    seeds = [int(s) for s in recipe["nominal_seeds"]]
    say(
        f"fitting the monitor's detector on {len(seeds)} nominal twin runs (once; cached at {path})"
    )
    design = PlantDesign.from_dict(recipe["design"]) if "design" in recipe else None
    x = nominal_inputs(seeds, recipe["channels"], design)
    return cache_detector(
        MDistanceDetector(**recipe["settings"]).fit(x, channels=recipe["channels"]), recipe
    )


def card_detector_file(card: str | os.PathLike[str] | None = None, *, say=print) -> Path:
    """The detector file of a monitor card (default: the shipped one), fitted if needed."""
    path, c = read_card(card if card is not None else DEFAULT_CARD)
    if "detector_file" in c:
        return path.parent / c["detector_file"]
    return fitted_detector_file(c["detector"], say=say)


def nominal_inputs(
    seeds: Sequence[int],
    channels: Sequence[str],
    design: PlantDesign | None = None,
    reference: StrokeReference | None = None,
) -> np.ndarray:
    """(N, T, len(channels)) inputs of the nominal twin runs of ``seeds`` on ``design``
    (default the twin's), valve features measured against ``reference``."""
    from propanom_sim.twin.settings import nominal_settings
    from propanom_sim.twin.simulate import simulate

    cols = _columns(channels)
    out = []
    for s in seeds:
        _, x = run_inputs(simulate(nominal_settings(int(s), design)), reference)
        out.append(x[:, cols])
    return np.stack(out)


def assess(runs: Sequence[Any], monitor: Monitor | None = None) -> list[Assessment]:
    """The operator state of each run by ``monitor`` (default: the shipped monitor)."""
    return (monitor or _default()).assess(runs)


_DEFAULT: Monitor | None = None


def _default() -> Monitor:
    global _DEFAULT
    if _DEFAULT is None:
        _DEFAULT = load_monitor()
    return _DEFAULT
