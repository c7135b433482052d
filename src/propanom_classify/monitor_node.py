"""propanom-monitor: the operator state of every sample, live.

Subscribes the sensor frames, the valve states and the trial info, and publishes one
OperatorState per sample on /propanom/state: a thin adapter around
:class:`propanom_classify.monitor.LiveMonitor`, so the published states are those of
``Monitor.assess`` on the same run (tested).

A sample's inputs are its SensorFrame (channels matched by name onto ``catalog.CHANNELS``)
and the valve features of its ValveStates (``telemetry.ValveFeatureStream``). The two are
paired by (trial id, sample index), whichever arrives first, in a bounded buffer. A new trial
id starts a new run. A non-finite sensor value, with a card that has sensor checks (the
shipped one), is a transducer dropout: the state names it (SENSOR_FAULT, ``sensor_channel``).
Bad input (NaN/inf without sensor checks, a channel list that is not the catalog's, valve
states without limit-switch telemetry or with malformed events, a gap, a repeated sample) is
counted and reported on /diagnostics (WARN, ``last_error``) naming the trial and sample, and
gives no state for that sample; the node goes on (the detector sees the skipped samples as
unavailable, the classifier's window restarts, a latched alarm stays). A monitor card that
cannot be loaded leaves the node in ERROR, saying why, until ``monitor_card`` is set at run
time to one that loads.
"""

from __future__ import annotations

import math
import time
from collections.abc import Sequence

import numpy as np

from propanom_sim import catalog
from propanom_sim.bag import telemetry
from propanom_sim.ros import interfaces, rosnode

#: Sensor frames or valve states waiting for their other half, at most (each side): the
#: per-sample topics' queue depth.
MAX_PENDING = interfaces.SAMPLE_QOS.depth
UNKNOWN_NAME = "unknown anomaly"
_ULLAGE = catalog.CHANNELS.index("ullage_pressure")
_EVENT_KINDS = {int(kind) for kind in catalog.ValveEvent}


def state_name(state: int, sensor_channel: str = "") -> str:
    """The name an operator reads for ``state``: a catalog class, "unknown anomaly", or
    "sensor fault on CHANNEL"."""
    from propanom_classify.monitor import SENSOR_FAULT

    if state == SENSOR_FAULT:
        return f"sensor fault on {sensor_channel or 'a channel'}"
    return UNKNOWN_NAME if state < 0 else catalog.CLASSES[state]


class MonitorNode(rosnode.SensorNode):
    """Thin adapter from SensorFrame + ValveStates to OperatorState around a LiveMonitor."""

    #: A sample's cost is that of ``_process``, whichever of its two messages completes it.
    time_frames = False

    def __init__(self, **kwargs) -> None:
        from propanom_classify import monitor

        super().__init__("propanom_monitor", "monitor", **kwargs)
        self.threads = rosnode.declare(
            self,
            "threads",
            1,
            rosnode.int_param(
                "torch CPU threads (1 keeps per-sample latency steady)", 1, 256, read_only=True
            ),
        )
        self.monitor = None
        self.live = None
        topic = interfaces.STATE
        self._msg_class = topic.msg_class()
        self._pub = self.create_publisher(self._msg_class, topic.name, topic.qos.to_rclpy())
        self._sensors: dict[tuple[str, int], object] = {}
        self._valves: dict[tuple[str, int], object] = {}
        self._features = telemetry.ValveFeatureStream()
        self._vehicle_said = 0
        self._next = 0
        self._first_alarm = math.nan
        self._first_class = 0
        self._first_report = math.nan
        self._order = telemetry.ChannelOrder(catalog.CHANNELS)
        self._last_ullage = math.nan
        self._state = 0
        self.valves_received = 0
        self.file_parameter(
            "monitor_card",
            "monitor card (JSON: model, detector, alarm rules)",
            "monitor",
            self._load_card,
            self._install_card,
            default=str(monitor.DEFAULT_CARD),
            ready="waiting for sensor frames and valve states",
        )
        # Subscribed once the card is loaded: a first-use detector refit delays the run.
        self.subscribe_inputs((interfaces.VALVES, self._on_valves))

    def _load_card(self, path: str):
        import torch

        from propanom_classify import monitor

        torch.set_num_threads(self.threads)
        try:
            return monitor.load_monitor(path, say=lambda text: self.get_logger().info(text))
        except (KeyError, TypeError) as exc:  # JSON, but not a card
            raise ValueError(f"{path}: not a monitor card ({type(exc).__name__}: {exc})") from None

    def _install_card(self, loaded) -> dict:
        from propanom_classify import monitor

        self.monitor = loaded
        self.live = self.monitor.live(catalog.N_SAMPLES)
        self._features = telemetry.ValveFeatureStream(loaded.stroke_reference)
        self.trial_id = None  # the next sample starts a run with this card
        return {"threads": self.threads, "inputs": len(monitor.ALL_INPUTS)}

    def exit_counts(self) -> str:
        """Messages received and states published (logged when the node exits)."""
        return (
            f"{self.frames_received} sensor frames and {self.valves_received} valve states"
            f" received, {self.published} states published"
        )

    # -- callbacks ------------------------------------------------------------------------
    def on_frame(self, frame) -> None:
        self._arrive(frame, self._sensors, self._valves, sensors_first=True)

    def _on_valves(self, msg) -> None:
        self.valves_received += 1
        if self.loaded:
            check_valves(msg)
            self._arrive(msg, self._valves, self._sensors, sensors_first=False)

    def _arrive(self, msg, mine: dict, other: dict, *, sensors_first: bool) -> None:
        """Pair a message with its other half by (trial id, sample index), or keep it."""
        key = (msg.trial_id, int(msg.sample_index))
        if msg.trial_id == self.trial_id and key[1] < self._next:
            raise ValueError("repeated or out-of-order sample; ignored")
        if key in mine:
            raise ValueError("repeated sample; ignored")
        half = other.pop(key, None)
        if half is None:
            mine[key] = msg
            if len(mine) > MAX_PENDING:  # the other topic is silent: drop the oldest
                old = next(iter(mine))
                del mine[old]
                what = "valve states" if sensors_first else "sensor frame"
                self._error(old, f"no {what} within {MAX_PENDING} samples; no state")
            return
        frame, valves = (msg, half) if sensors_first else (half, msg)
        self._process(frame, valves)

    # -- one sample -----------------------------------------------------------------------
    def _process(self, frame, valves) -> None:
        start = time.perf_counter()
        trial_id, i = frame.trial_id, int(frame.sample_index)
        if trial_id != self.trial_id:
            self._start_trial(trial_id, i)
        if i >= self.live.end:
            raise ValueError(f"past the run's {self.live.end} samples; no state")
        if i > self._next:
            self._error(
                (trial_id, i), f"gap: samples {self._missing(trial_id, i)}, no state for them"
            )
        self._next = i + 1
        x = self._inputs(frame, valves)
        state, proba, fraction, alarm = self.live.push(i, x)
        self._say_vehicle(trial_id)
        self._publish(frame, state, proba, fraction, alarm)
        if self.is_last(trial_id, i):
            self.end_run()
        self._state = state
        self.record_cost(time.perf_counter() - start)

    def count_values(self) -> dict:
        return {
            "valves_received": self.valves_received,
            **super().count_values(),
            "state": state_name(self._state, self._sensor_channel_name()),
        }

    def _sensor_channel_name(self) -> str:
        channel = self.live.sensor_channel if self.live is not None else -1
        return catalog.CHANNELS[channel] if channel >= 0 else ""

    def _start_trial(self, trial_id: str, first: int) -> None:
        """A new run from sample ``first``: fresh streams; the last run's unpaired halves dropped.

        Halves of other runs stay: on the other topic they may have overtaken the end of the
        last run. A node that joins a run late starts at its first sample (the detector sees
        the earlier ones as unavailable), as the classifier node does.
        """
        old = self.trial_id
        lost = sorted({k[1] for p in (self._sensors, self._valves) for k in p if k[0] == old})
        for pending in (self._sensors, self._valves):
            for key in [k for k in pending if k[0] == old]:
                del pending[key]
        if lost:
            self._error((old, lost[0]), f"{len(lost)} sample(s) never paired; no state for them")
        self.start_run(trial_id)
        self.live = self.monitor.live(self.expected.get(trial_id, catalog.N_SAMPLES))
        self._features.reset()
        self._vehicle_said = 0
        self._last_ullage = math.nan
        self._next = first
        self._first_alarm = math.nan
        self._first_class = 0
        self._first_report = math.nan

    def _missing(self, trial_id: str, i: int) -> str:
        """Describe samples self._next..i-1 (never paired) and drop their pending halves."""
        lacks: dict[str, list[int]] = {"valve states": [], "sensor frame": [], "both": []}
        for j in range(self._next, i):
            key = (trial_id, j)
            if self._sensors.pop(key, None) is not None:
                lacks["valve states"].append(j)
            elif self._valves.pop(key, None) is not None:
                lacks["sensor frame"].append(j)
            else:
                lacks["both"].append(j)
        parts = [
            f"no {what} for {_span(js)}" for what, js in lacks.items() if js and what != "both"
        ]
        if lacks["both"]:
            parts.append(f"nothing for {_span(lacks['both'])}")
        return f"{self._next}..{i - 1} missing ({', '.join(parts)})"

    def _inputs(self, frame, valves) -> np.ndarray:
        """The monitor inputs of a sample (ALL_INPUTS); ValueError saying why there are none."""
        order = self._order(frame.channel_names)
        values = np.asarray(frame.values, dtype=np.float64)
        if len(values) != len(order):
            raise ValueError(f"{len(values)} values for {len(order)} channels; no state")
        sensors = values[order]
        finite = np.isfinite(sensors)
        # With sensor checks a non-finite value is a dropout the monitor names (state -2);
        # without, it is bad input.
        dropouts = self.monitor.sensor_checks is not None
        if not finite.all() and not dropouts:
            bad = [c for c, ok in zip(catalog.CHANNELS, finite, strict=True) if not ok]
            raise ValueError(f"non-finite values in {bad}; no state")
        # The valve history goes on past other bad channels, and past an ullage dropout
        # with the last good ullage pressure.
        ullage = float(sensors[_ULLAGE]) if finite[_ULLAGE] else self._last_ullage
        if not np.isfinite(ullage):
            raise ValueError("no ullage pressure yet for the LRV shifts; no state")
        held = sensors.copy()
        held[_ULLAGE] = ullage
        features = self._features.push(valves, held)
        if features is None:
            raise ValueError("valve states without limit-switch telemetry; no state")
        self._last_ullage = ullage
        return np.concatenate([sensors, features])

    # -- output ---------------------------------------------------------------------------
    def _publish(self, frame, state: int, proba: np.ndarray, fraction: float, alarm: bool) -> None:
        if alarm and math.isnan(self._first_alarm):
            self._first_alarm = float(frame.elapsed)
        if state > 0 and not self._first_class:
            self._first_class = int(state)
            self._first_report = float(frame.elapsed)
        msg = self._msg_class()
        msg.header = frame.header
        msg.trial_id = frame.trial_id
        msg.sample_index = frame.sample_index
        msg.elapsed = frame.elapsed
        msg.state = int(state)
        msg.sensor_channel = self._sensor_channel_name()
        msg.state_name = state_name(int(state), msg.sensor_channel)
        msg.alarm = bool(alarm)
        msg.alarm_fraction = float(fraction)
        msg.first_alarm_elapsed = self._first_alarm
        msg.first_reported_class = self._first_class
        msg.first_report_elapsed = self._first_report
        msg.confidence = self.live.confidence
        msg.reason = self.live.reason
        self._pub.publish(msg)
        self.published += 1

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

    def _error(self, key: tuple[str, int], text: str) -> None:
        self.health.bad_input(f"trial {key[0]} sample {key[1]}: {text}")


def check_valves(msg) -> None:
    """ValueError unless a ValveStates message has the catalog's valves and sound events."""
    n = len(catalog.VALVES)
    if tuple(msg.valve_names) != catalog.VALVES:
        raise ValueError(f"valves {list(msg.valve_names)} are not {list(catalog.VALVES)}")
    if len(msg.commanded_open) != n:
        raise ValueError(f"{len(msg.commanded_open)} commanded states for {n} valves")
    if not math.isfinite(msg.elapsed):
        raise ValueError(f"elapsed is {msg.elapsed}")
    events = (len(msg.event_elapsed), len(msg.event_valve), len(msg.event_kind))
    if len(set(events)) > 1:
        raise ValueError(f"event fields of different lengths {events}")
    if not np.isfinite(np.asarray(msg.event_elapsed, dtype=np.float64)).all():
        raise ValueError("non-finite event times")
    if any(v >= n for v in msg.event_valve):
        raise ValueError(f"event valve index past the {n} valves: {list(msg.event_valve)}")
    if not set(msg.event_kind) <= _EVENT_KINDS:
        raise ValueError(f"unknown event kinds in {list(msg.event_kind)}")


def _span(indices: list[int]) -> str:
    return str(indices[0]) if len(indices) == 1 else f"{indices[0]}..{indices[-1]}"


def main(args: Sequence[str] | None = None) -> int:
    """Console entry point: ``propanom-monitor --ros-args -p monitor_card:=PATH``."""
    return rosnode.spin(MonitorNode, args)
