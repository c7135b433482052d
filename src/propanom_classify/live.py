"""The monitor live, in the parts the graph's nodes run, one sample at a time.

A monitor card's graph is three nodes, each one part of :class:`propanom_classify.monitor.
Monitor`, so that every topic a ROS engineer records is the data the operator state was
made from:

- :class:`LiveEvidence` (the detector node): a sample's raw inputs are checked and
  conditioned (:class:`LiveInputs`: a dropped transducer held at its last good value,
  another build's stroke stages and an LRV simmer set aside), then judged by the detector's
  causal fraction, the valve limit checks, the band check and the sensor checks
  (:class:`Evidence`);
- :class:`LiveClassifier` (the classifier node): the card's classifier on the conditioned
  inputs;
- :class:`LiveState` (the monitor node): evidence and probabilities to the operator state,
  its calibrated confidence and the reason for its alarm.

:class:`LiveMonitor` is the three in one, as the batch ``Monitor.assess`` is: the same numbers
(tests/test_monitor.py), so ``assess`` is what the graph publishes.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from propanom_classify.confidence import state_confidence
from propanom_classify.evidence import Evidence
from propanom_classify.metrics import INSTRUMENT_FAULT, SENSOR_FAULT
from propanom_classify.monitor import (
    ALL_INPUTS,
    NO_CHANNEL,
    Monitor,
    ReferenceMismatch,
    StateRules,
    mismatch_lines,
)
from propanom_classify.reasons import instrument_reason, sensor_reason
from propanom_sim import catalog

_N_SENSORS = len(catalog.CHANNELS)


@dataclass
class Conditioned:
    """One sample's inputs as the monitor's parts see them."""

    x: np.ndarray  # (len(ALL_INPUTS),) float64: dropouts held, build differences set aside
    raw_sensors: np.ndarray  # (7,) what the transducers read (NaN: a dropout)
    limits_x: np.ndarray  # what the valve limit checks see (ReferenceMismatch.for_limits)
    gap: bool  # samples were skipped before this one


class LiveInputs:
    """A run's raw inputs, checked and conditioned one sample at a time (see the module)."""

    def __init__(self, monitor: Monitor, n_samples: int) -> None:
        self.monitor = monitor
        #: One past the last sample index of the run (its length, or the detector's horizon).
        self.end = min(int(n_samples), monitor.detector.n_samples)
        self.mismatch = ReferenceMismatch(monitor.stroke_reference)
        self._last_good: np.ndarray | None = None
        self.next_index = 0

    def push(self, sample_index: int, inputs: np.ndarray) -> Conditioned:
        """The conditioned inputs of sample ``sample_index``; ValueError, with nothing
        changed, for non-finite inputs other than a held dropout, classifier inputs beyond
        float32, or a sample out of order or past the run."""
        m = self.monitor
        i = int(sample_index)
        x = np.asarray(inputs, dtype=np.float64)
        if x.shape != (len(ALL_INPUTS),):
            raise ValueError(f"sample {i}: inputs must be {len(ALL_INPUTS)} values, got {x.shape}")
        raw = x[:_N_SENSORS]  # what the transducers read, before a dropout is held
        dropped = ~np.isfinite(raw)
        held = m.sensor_checks is not None and self._last_good is not None
        if not np.isfinite(x[_N_SENSORS:]).all() or (dropped.any() and not held):
            raise ValueError(f"sample {i}: inputs must be {len(ALL_INPUTS)} finite values")
        if dropped.any():  # a sensor dropout: its last good value for detector and classifier
            x = x.copy()
            x[:_N_SENSORS][dropped] = self._last_good[dropped]
        with np.errstate(over="ignore"):
            clf = x[m._clf_cols].astype(np.float32)  # what the classifier computes in
        if not np.isfinite(clf).all():
            raise ValueError(f"sample {i}: classifier inputs beyond float32 range")
        if i < self.next_index or i >= self.end:
            raise ValueError(f"sample {i}: expected {self.next_index} or later, before {self.end}")
        if m.shift_bounds is not None:  # valve features: build differences set aside
            x = self.mismatch.push(x)
        gap = i != self.next_index
        self.next_index = i + 1
        self._last_good = x[:_N_SENSORS].copy()
        return Conditioned(x, raw, self.mismatch.for_limits(x), gap)


class LiveEvidence:
    """The detector node of a card: a run's raw inputs to :class:`Evidence`, sample by sample.

    ``push`` returns the conditioned inputs, the evidence, and the detector's finals that the
    sample completed (its forward windows: the paper's fraction, Eqs. 2-4).
    """

    def __init__(self, monitor: Monitor, n_samples: int = catalog.N_SAMPLES) -> None:
        self.monitor = m = monitor
        self.inputs = LiveInputs(m, n_samples)
        self.stream = m.detector.stream()
        self._sensors = m.sensor_checks.stream() if m.sensor_checks is not None else None

    @property
    def end(self) -> int:
        return self.inputs.end

    @property
    def vehicle_warnings(self) -> list[str]:
        """The run's stroke stages off the monitor's reference so far (see Assessment)."""
        return mismatch_lines(self.inputs.mismatch.found, self.monitor.stroke_reference)

    @property
    def n_vehicle_warnings(self) -> int:
        """How many :attr:`vehicle_warnings` there are (without writing them)."""
        return len(self.inputs.mismatch.found)

    def push(self, sample_index: int, inputs: np.ndarray) -> tuple[Conditioned, Evidence, Any]:
        """(conditioned inputs, evidence, the detector's finals) of one sample; ValueError as
        :meth:`LiveInputs.push`. Skipped samples are unavailable to the detector (its windows
        touching them are NaN) and restart the sensor checks."""
        from propanom_detect.errors import SampleGapError

        m = self.monitor
        i = int(sample_index)
        c = self.inputs.push(i, inputs)
        try:
            provisional, finals = self.stream.push(i, c.x[m._det_cols])
        except SampleGapError as exc:  # the skipped samples are recorded as unavailable
            provisional, finals = exc.result
        sensor = NO_CHANNEL
        if self._sensors is not None:
            if c.gap:  # differences across a gap say nothing of a sensor
                self._sensors = m.sensor_checks.stream()
            flags = self._sensors.push(c.raw_sensors) > 0
            sensor = int(flags.argmax()) if flags.any() else NO_CHANNEL
        evidence = m.evidence_at(
            i,
            c.x,
            c.limits_x,
            provisional.overall[-1],
            provisional.per_channel[-1],
            sensor,
            provisional,
        )
        return c, evidence, finals

    def flush(self) -> Any:
        """The finals still due at the run's end (the detector's last forward windows)."""
        return self.stream.flush()


class LiveClassifier:
    """The classifier node of a card: the classifier's probabilities of conditioned inputs,
    its window restarted at the sample after a gap."""

    def __init__(self, classifier: Any, n_samples: int = catalog.N_SAMPLES) -> None:
        self.classifier = classifier
        self.n_samples = int(n_samples)
        self.columns = np.array([ALL_INPUTS.index(n) for n in classifier.inputs])
        self._stream = classifier.window_stream(self.n_samples)

    @property
    def context_samples(self) -> int:
        """How many samples of history the model saw for the last probabilities."""
        return len(self._stream)

    def push(self, sample_index: int, x: np.ndarray) -> np.ndarray:
        """(25,) probabilities of sample ``sample_index`` with inputs ``x (len(ALL_INPUTS),)``."""
        i = int(sample_index)
        if i != self._stream.next_index:
            self._stream = self.classifier.window_stream(self.n_samples, i)
        clf = np.asarray(x, dtype=np.float64)[self.columns].astype(np.float32)
        return self._stream.push(clf, i)


class LiveState:
    """The monitor node: evidence and probabilities to the operator state, one sample at a
    time. A skipped sample is no step (a latched alarm and a reported class stay)."""

    def __init__(self, rules: StateRules) -> None:
        self.rules = rules
        self._states = rules.state_machine()
        #: The last pushed sample's confidence (see Assessment.confidence).
        self.confidence = float("nan")
        #: Why the alarm stands (see Assessment.reason); "" before it.
        self.reason = ""
        self._fault_said = False

    @property
    def sensor_channel(self) -> int:
        """The latched faulty channel (index into catalog.CHANNELS), NO_CHANNEL if none."""
        return self._states.sensor_channel

    @property
    def instrument(self) -> int:
        """The latched lying instrument (evidence.instrument_at), NO_INSTRUMENT if none."""
        return self._states.instrument

    def push(self, evidence: Evidence, proba: np.ndarray) -> tuple[int, bool]:
        """(state, alarm) after one sample."""
        state, alarm = self._states.step(
            evidence.fraction,
            proba,
            evidence.sensor_channel,
            evidence.band_fraction,
            evidence.instrument,
            evidence.switch_pending,
        )
        self.confidence = float(state_confidence(state, proba, self.rules.confidence))
        if state == SENSOR_FAULT and not self._fault_said:
            self.reason = sensor_reason(self._states.sensor_channel)
            self._fault_said = True
        elif state == INSTRUMENT_FAULT and not self._fault_said:
            self.reason = instrument_reason(self._states.instrument)
            self._fault_said = True
        elif alarm and not self.reason:
            self.reason = evidence.reason(proba, self.rules.rule.threshold)
        return state, alarm


class LiveMonitor:
    """The three parts in one process: what ``assess`` computes, one sample at a time."""

    def __init__(self, monitor: Monitor, n_samples: int = catalog.N_SAMPLES) -> None:
        self.monitor = monitor
        self.evidence = LiveEvidence(monitor, n_samples)
        self.classifier = LiveClassifier(monitor.classifier, n_samples)
        self.state = LiveState(monitor.state_rules)

    @property
    def vehicle_warnings(self) -> list[str]:
        return self.evidence.vehicle_warnings

    @property
    def sensor_channel(self) -> int:
        return self.state.sensor_channel

    @property
    def instrument(self) -> int:
        return self.state.instrument

    @property
    def confidence(self) -> float:
        return self.state.confidence

    @property
    def reason(self) -> str:
        return self.state.reason

    def push(self, sample_index: int, inputs: np.ndarray) -> tuple[int, np.ndarray, float, bool]:
        """(state, proba, causal fraction, alarm) of sample ``sample_index``.

        Samples come in order. Skipped samples (a gap, or bad samples the caller dropped) are
        unavailable to the detector (its windows touching them are NaN), restart the
        classifier's window at this sample, and are no steps of the state machine (a latched
        alarm and a reported class stay). With sensor checks, a non-finite sensor value is a
        dropout: it fails the checks and the channel's last good value stands in for it.
        ValueError, with nothing changed, for other non-finite inputs (or classifier inputs
        beyond float32), a sample out of order or past the run.
        """
        c, evidence, _ = self.evidence.push(sample_index, inputs)
        proba = self.classifier.push(sample_index, c.x)
        state, alarm = self.state.push(evidence, proba)
        return state, proba, evidence.overall, alarm
