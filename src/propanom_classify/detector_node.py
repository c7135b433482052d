"""propanom-detect: the detection fractions and, with a monitor card, the monitor's evidence.

With ``detector_file`` the node is :class:`propanom_detect.node.DetectorNode`: the paper's
fractions of the sensor frames alone. With ``monitor_card`` it runs the card's detector as
the monitor does (:class:`propanom_classify.live.LiveEvidence`): it subscribes the valve
states too, pairs them with the sensor frames by (trial id, sample index), whichever comes
first, conditions the inputs (a dropped transducer held at its last good value, another
build's strokes and an LRV simmer set aside), and publishes for every sample

- /propanom/inputs (MonitorInputs): the conditioned inputs, what the card's classifier node
  sees;
- /propanom/detection/provisional (DetectionFractions with its evidence fields): the
  monitor's causal alarm fraction and its parts (the detector per channel, each valve check
  and the feature it judged, the band check per channel, a channel failing its sensor
  checks), what the monitor node makes the state of;
- /propanom/detection: the finals, the paper's forward-backward fractions of the card's
  detector (Eqs. 2-4), for analysis.

``publish_provisional`` does not apply to a card: its evidence is what the monitor node reads.
Bad input (a channel list that is not the catalog's, NaN without sensor checks, valve states
without limit-switch telemetry or with malformed events, a gap, a repeated sample) is counted
and reported on /diagnostics (WARN) naming the trial and sample and gives no output for that
sample; the node goes on. A stroke stage of another build of a valve is said once per run
(WARN, the ``vehicle`` value).
"""

from __future__ import annotations

import time
from collections.abc import Sequence

import numpy as np

from propanom_classify.evidence import fill_message
from propanom_detect import node as detect_node
from propanom_sim import catalog
from propanom_sim.ros import interfaces, rosnode
from propanom_sim.ros.pairing import Pairing

#: What a sample whose inputs are refused lacks.
_NO_OUTPUT = "no detection"


class DetectorNode(detect_node.DetectorNode):
    """The detector node, with the monitor card's evidence path (see the module docstring)."""

    detector_optional = True

    def __init__(self, **kwargs) -> None:
        from propanom_classify import monitor

        self.monitor = None
        self.live = None  # the card's LiveEvidence of the run under way (None: detector_file)
        self._valves_subscribed = False
        self.valves_received = 0
        super().__init__(**kwargs)
        self._inputs_msg = interfaces.INPUTS.msg_class()
        self._pub_inputs = self._publisher(interfaces.INPUTS)
        self._input_names = list(monitor.ALL_INPUTS)
        self._pairing = Pairing(("sensor frame", "valve states"), self.bad_sample, _NO_OUTPUT)
        self._next = 0
        self._vehicle_said = 0
        self._valves_lost_from: int | None = None
        self.file_parameter(
            "monitor_card",
            "monitor card: run its detector, valve, band and sensor checks (the monitor's "
            "evidence) instead of detector_file alone",
            "monitor",
            self._load_card,
            self._install_card,
            ready="waiting for sensor frames and valve states",
            optional=True,
        )
        self.require_file("detector", ("detector_file", "monitor_card"))

    # -- what the node loads --------------------------------------------------------------
    def _load_card(self, path: str):
        from propanom_classify import monitor

        try:
            return monitor.load_monitor(path, say=lambda text: self.get_logger().info(text))
        except (KeyError, TypeError) as exc:  # JSON, but not a card
            raise ValueError(f"{path}: not a monitor card ({type(exc).__name__}: {exc})") from None

    def _install_detector(self, detector) -> dict:
        self.live = self.monitor = None
        self.time_frames = True
        return super()._install_detector(detector)

    def _install_card(self, loaded) -> dict:
        from propanom_classify.live import LiveEvidence
        from propanom_classify.telemetry_inputs import TelemetryInputs

        values = super()._install_detector(loaded.detector)
        self.monitor = loaded
        self.live = LiveEvidence(loaded)
        self.stream = self.live.stream
        self._telemetry = TelemetryInputs(loaded.stroke_reference, loaded.sensor_checks is not None)
        self.time_frames = False  # a sample's cost is its pair's
        if not self._valves_subscribed:
            self.subscribe(interfaces.VALVES, self._on_valves)
            self._valves_subscribed = True
        return {**values, "inputs": len(self._input_names)}

    def exit_counts(self) -> str:
        valves = f", {self.valves_received} valve states" if self._valves_subscribed else ""
        return super().exit_counts().replace(" received", f"{valves} received", 1)

    # -- callbacks ------------------------------------------------------------------------
    def on_frame(self, frame) -> None:
        if self.live is None:
            super().on_frame(frame)
            return
        pair = self._pairing.arrive(0, frame, self.trial_id, self._next)
        if pair is not None:
            self._process(*pair)

    def _on_valves(self, msg) -> None:
        from propanom_classify.telemetry_inputs import check_valves

        self.valves_received += 1
        if self.loaded and self.live is not None:
            check_valves(msg)
            pair = self._pairing.arrive(1, msg, self.trial_id, self._next)
            if pair is not None:
                self._process(*pair)

    # -- one sample -----------------------------------------------------------------------
    def _process(self, frame, valves) -> None:
        trial_id, i = frame.trial_id, int(frame.sample_index)
        if trial_id != self.trial_id:
            if trial_id == self._ended and i > 0:  # 0: a run anew
                raise ValueError("its trial ended (all finals published); sample ignored")
            self._start_trial(trial_id, i)
        if i >= self.live.end:
            raise ValueError(f"past the run's {self.live.end} samples; {_NO_OUTPUT}")
        # Sensor frames before this pair whose valve states never came: lost valve telemetry
        # (the monitor's instrument state), judged on the frame alone.
        while self._next < i:
            lone = self._pairing.pending[0].pop((trial_id, self._next), None)
            if lone is None:
                break
            self._sample(lone, None)
        if i > self._next:
            gap = self._pairing.missing(trial_id, self._next, i)
            self.bad_sample((trial_id, i), f"gap: samples {gap}, {_NO_OUTPUT} for them")
        self._sample(frame, valves)

    def _sample(self, frame, valves) -> None:
        """One sample's inputs, evidence and finals (``valves`` None: its ValveStates lost)."""
        start = time.perf_counter()
        trial_id, i = frame.trial_id, int(frame.sample_index)
        self._next = i + 1
        self._stamp[i] = frame.header.stamp.sec * 1_000_000_000 + frame.header.stamp.nanosec
        self._elapsed[i] = frame.elapsed
        self._say_valves_lost(trial_id, i, valves is None)
        try:
            x = self._telemetry.push(frame, valves)
            conditioned, evidence, finals = self.live.push(i, x)
        except ValueError as exc:
            raise ValueError(f"{exc}; {_NO_OUTPUT}") from None
        self._publish_inputs(frame, conditioned.x)
        self._pub_provisional.publish(self._evidence_message(evidence))
        self._publish(self._pub_final, finals, final=True)
        self._say_vehicle(trial_id)
        if self.sample_done(trial_id, i):
            self._finish_trial()
            self._pairing.drop_trial(trial_id)
            self._ended = trial_id
        self.record_cost(time.perf_counter() - start)

    def _say_valves_lost(self, trial_id: str, i: int, lost: bool) -> None:
        """A WARN where a span of lost valve telemetry starts, and where it ends (how long)."""
        if lost and self._valves_lost_from is None:
            self._valves_lost_from = i
            self.health.diagnostics.update(
                rosnode.WARN,
                f"trial {trial_id}: no valve states from sample {i} on (valve telemetry "
                "lost: the valve checks hold, the state says instrument fault)",
            )
        elif not lost and self._valves_lost_from is not None:
            n = i - self._valves_lost_from
            self.health.diagnostics.update(
                rosnode.WARN,
                f"trial {trial_id}: valve states back at sample {i} after {n} sample(s) lost",
            )
            self.health.diagnostics.set_values(valve_samples_lost=n)
            self._valves_lost_from = None

    def _start_trial(self, trial_id: str, first: int) -> None:
        """A new run from sample ``first``: fresh streams; the last run's finals flushed and
        its unpaired halves dropped (halves of other runs stay: on the other topic they may
        have overtaken the end of the last run)."""
        from propanom_classify.live import LiveEvidence

        old = self.trial_id
        self._finish_trial()
        self._pairing.drop_trial(old)
        self.start_run(trial_id, first)
        self._ended = None
        self.live = LiveEvidence(self.monitor, self.expected.get(trial_id, catalog.N_SAMPLES))
        self.stream = self.live.stream
        self._telemetry.reset()
        self._vehicle_said = 0
        self._valves_lost_from = None
        self._next = first

    # -- output ---------------------------------------------------------------------------
    def _publish_inputs(self, frame, x: np.ndarray) -> None:
        msg = self._inputs_msg()
        msg.header = frame.header
        msg.trial_id = frame.trial_id
        msg.sample_index = frame.sample_index
        msg.elapsed = frame.elapsed
        msg.input_names = self._input_names
        msg.values = x.tolist()
        self._pub_inputs.publish(msg)

    def _evidence_message(self, evidence):
        """The provisional DetectionFractions of a sample, with the monitor's evidence."""
        detection = evidence.detection  # after a gap: the skipped samples' rows first
        msg = self._message(detection, len(detection.sample_index) - 1, final=False)
        return fill_message(msg, evidence, self.monitor.rule.threshold)

    def _say_vehicle(self, trial_id: str) -> None:
        """A WARN, once per valve stroke and run, where the vehicle's strokes are not the
        monitor's reference (kept in the ``vehicle`` value of /diagnostics)."""
        if self.live.n_vehicle_warnings == self._vehicle_said:  # every sample: no text
            return
        lines = self.live.vehicle_warnings
        for line in lines[self._vehicle_said :]:
            self.health.diagnostics.update(rosnode.WARN, f"trial {trial_id}: {line}")
        self._vehicle_said = len(lines)
        self.health.diagnostics.set_values(vehicle="; ".join(lines))


def main(args: Sequence[str] | None = None) -> int:
    """Console entry point: ``propanom-detect --ros-args -p monitor_card:=PATH`` (or
    ``-p detector_file:=PATH``, the paper's fractions alone)."""
    return rosnode.spin(DetectorNode, args)
