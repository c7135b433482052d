"""propanom-monitor: the operator state of every sample, live, from the graph's topics.

A monitor card's graph is three nodes: the detector node (``propanom-detect -p
monitor_card:=CARD``) publishes the monitor's evidence on /propanom/detection/provisional,
the classifier node (``propanom-classify -p monitor_card:=CARD``) the card's probabilities on
/propanom/classification; this node pairs the two by (trial id, sample index), whichever
comes first, and turns them into one OperatorState per sample on /propanom/state
(:class:`propanom_classify.live.LiveState`): the latched alarm, the reported class, its
calibrated confidence and the alarm's reason. It runs no detector and no model, and loads of
the card only its state rules (:class:`propanom_classify.monitor.StateRules`), so it is ready
at once. The states are those of ``Monitor.assess`` on the same run (tested).

Bad input (detection fractions without the monitor's evidence, a detector_file's alone;
probabilities of another class list; a gap, a repeated sample) is counted and reported on
/diagnostics (WARN, ``last_error``) naming the trial and sample, and gives no state for that
sample; the node goes on (a latched alarm and a reported class stay). A card that cannot be
loaded leaves the node in ERROR, saying why, until ``monitor_card`` is set at run time to
one that loads.
"""

from __future__ import annotations

import math
import time
from collections.abc import Sequence

import numpy as np

from propanom_classify.evidence import evidence_of
from propanom_sim import catalog
from propanom_sim.ros import interfaces, rosnode
from propanom_sim.ros.pairing import Pairing

UNKNOWN_NAME = "unknown anomaly"


def state_name(state: int, sensor_channel: str = "", instrument: tuple[str, str] = ("", "")) -> str:
    """The name an operator reads for ``state``: a catalog class, "unknown anomaly",
    "sensor fault on CHANNEL" or "instrument fault: VALVE SWITCH limit switch"
    (``instrument``: the (valve, switch) names, evidence.instrument_names)."""
    from propanom_classify.monitor import INSTRUMENT_FAULT, SENSOR_FAULT

    if state == SENSOR_FAULT:
        return f"sensor fault on {sensor_channel or 'a channel'}"
    if state == INSTRUMENT_FAULT:
        valve, switch = instrument
        if not switch:
            return f"instrument fault: {valve or 'a valve instrument'}"
        return f"instrument fault: {valve} {switch} limit switch"
    return UNKNOWN_NAME if state < 0 else catalog.CLASSES[state]


def probabilities_of(msg) -> np.ndarray:
    """The (25,) probabilities of a ClassProbabilities; ValueError for another class list."""
    if tuple(msg.class_names) != catalog.CLASSES:
        raise ValueError(f"classes {list(msg.class_names)[:3]}... are not the catalog's")
    p = np.asarray(msg.probabilities, dtype=np.float32)
    if p.shape != (len(catalog.CLASSES),) or not np.isfinite(p).all():
        raise ValueError(f"probabilities must be {len(catalog.CLASSES)} finite values")
    return p


class MonitorNode(rosnode.SensorNode):
    """Thin adapter from the evidence and probability topics to OperatorState."""

    #: A sample's cost is that of ``_process``, whichever of its two messages completes it.
    time_frames = False

    def __init__(self, **kwargs) -> None:
        from propanom_classify import monitor

        super().__init__("propanom_monitor", "monitor", **kwargs)
        self.rules = None
        self.live = None
        topic = interfaces.STATE
        self._msg_class = topic.msg_class()
        self._pub = self.create_publisher(self._msg_class, topic.name, topic.qos.to_rclpy())
        halves = ("detection evidence", "class probabilities")
        self._pairing = Pairing(halves, self.bad_sample, "no state")
        self._next = 0
        self._first_alarm = math.nan
        self._first_class = 0
        self._first_report = math.nan
        self._state = 0
        self.evidence_received = 0
        self.health.input_name = "detection evidence"
        self.file_parameter(
            "monitor_card",
            "monitor card (JSON: the alarm rules, debounce and confidence of the state)",
            "monitor",
            self._load_card,
            self._install_card,
            default=str(monitor.DEFAULT_CARD),
            ready="waiting for detection evidence and class probabilities",
        )
        self.subscribe_inputs(
            (interfaces.DETECTION_PROVISIONAL, self._on_evidence),
            (interfaces.CLASSIFICATION, self._on_probabilities),
            sensors=False,
        )

    def _load_card(self, path: str):
        from propanom_classify import monitor

        try:
            return monitor.load_state_rules(path)
        except (KeyError, TypeError) as exc:  # JSON, but not a card
            raise ValueError(f"{path}: not a monitor card ({type(exc).__name__}: {exc})") from None

    def _install_card(self, rules) -> dict:
        from propanom_classify.live import LiveState

        self.rules = rules
        self.live = LiveState(rules)
        self.trial_id = None  # the next sample starts a run with this card
        return {"debounce": rules.debounce}

    def exit_counts(self) -> str:
        """Messages received and states published (logged when the node exits)."""
        return (
            f"{self.evidence_received} detection evidence and {self.frames_received} class "
            f"probabilities received, {self.published} states published"
        )

    # -- callbacks ------------------------------------------------------------------------
    def _on_evidence(self, msg) -> None:
        self.evidence_received += 1
        self.health.frame()
        if self.loaded:
            self._arrive(0, msg)

    def _on_probabilities(self, msg) -> None:
        self.frames_received += 1
        if self.loaded:
            self._arrive(1, msg)

    def _arrive(self, side: int, msg) -> None:
        pair = self._pairing.arrive(side, msg, self.trial_id, self._next)
        if pair is not None:
            self._process(*pair)

    # -- one sample -----------------------------------------------------------------------
    def _process(self, detection, classification) -> None:
        start = time.perf_counter()
        trial_id, i = detection.trial_id, int(detection.sample_index)
        if trial_id != self.trial_id:
            self._start_trial(trial_id, i)
        if i > self._next:
            gap = self._pairing.missing(trial_id, self._next, i)
            self.bad_sample((trial_id, i), f"gap: samples {gap}, no state for them")
        self._next = i + 1
        try:
            evidence = evidence_of(detection)
            proba = probabilities_of(classification)
        except ValueError as exc:
            raise ValueError(f"{exc}; no state") from None
        state, alarm = self.live.push(evidence, proba)
        self._publish(detection, state, evidence.overall, alarm)
        if self.sample_done(trial_id, i):
            self.end_run()
        self._state = state
        self.record_cost(time.perf_counter() - start)

    def count_values(self) -> dict:
        return {
            "evidence_received": self.evidence_received,
            **super().count_values(),
            "state": state_name(self._state, self._sensor_channel_name(), self._instrument()),
        }

    def _instrument(self) -> tuple[str, str]:
        from propanom_classify.instrument_faults import NO_INSTRUMENT, instrument_names

        return instrument_names(self.live.instrument if self.live is not None else NO_INSTRUMENT)

    def _sensor_channel_name(self) -> str:
        channel = self.live.sensor_channel if self.live is not None else -1
        return catalog.CHANNELS[channel] if channel >= 0 else ""

    def _start_trial(self, trial_id: str, first: int) -> None:
        """A new run from sample ``first``: a fresh state; the last run's unpaired halves
        dropped. A node that joins a run late starts at the first sample it gets."""
        from propanom_classify.live import LiveState

        self._pairing.drop_trial(self.trial_id)
        self.start_run(trial_id, first)
        self.live = LiveState(self.rules)
        self._next = first
        self._first_alarm = math.nan
        self._first_class = 0
        self._first_report = math.nan

    # -- output ---------------------------------------------------------------------------
    def _publish(self, detection, state: int, fraction: float, alarm: bool) -> None:
        if alarm and math.isnan(self._first_alarm):
            self._first_alarm = float(detection.elapsed)
        if state > 0 and not self._first_class:
            self._first_class = int(state)
            self._first_report = float(detection.elapsed)
        msg = self._msg_class()
        msg.header = detection.header
        msg.trial_id = detection.trial_id
        msg.sample_index = detection.sample_index
        msg.elapsed = detection.elapsed
        msg.state = int(state)
        msg.sensor_channel = self._sensor_channel_name()
        msg.instrument_valve, msg.instrument_switch = self._instrument()
        msg.state_name = state_name(
            int(state), msg.sensor_channel, (msg.instrument_valve, msg.instrument_switch)
        )
        msg.alarm = bool(alarm)
        msg.alarm_fraction = float(fraction)
        msg.first_alarm_elapsed = self._first_alarm
        msg.first_reported_class = self._first_class
        msg.first_report_elapsed = self._first_report
        msg.confidence = self.live.confidence
        msg.reason = self.live.reason
        self._pub.publish(msg)
        self.published += 1


def main(args: Sequence[str] | None = None) -> int:
    """Console entry point: ``propanom-monitor --ros-args -p monitor_card:=PATH``."""
    return rosnode.spin(MonitorNode, args)
