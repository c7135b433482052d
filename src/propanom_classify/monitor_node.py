"""propanom-monitor: the operator state of every sample, live.

Subscribes the sensor frames, the valve states and the trial info, and publishes one
OperatorState per sample on /propanom/state: a thin adapter around
:class:`propanom_classify.monitor.LiveMonitor`, so the published states are those of
``Monitor.assess`` on the same run (tested).

A sample's inputs are its SensorFrame (channels matched by name onto ``catalog.CHANNELS``)
and the valve features of its ValveStates (``telemetry.ValveFeatureStream``). The two are
paired by (trial id, sample index), whichever arrives first, in a bounded buffer. A new trial
id starts a new run. Bad input (NaN/inf, a channel list that is not the catalog's, valve
states without limit-switch telemetry, a gap, a repeated sample) gives an ERROR on
/diagnostics naming the trial and sample and no state for that sample; the node goes on
(the detector sees the skipped samples as unavailable, the classifier's window restarts, a
latched alarm stays). A monitor card that cannot be loaded leaves the node in ERROR.
"""

from __future__ import annotations

import math
import time
from collections.abc import Sequence

import numpy as np
from rclpy.node import Node

from propanom_sim import catalog, interfaces, rosnode, telemetry

#: Sensor frames or valve states waiting for their other half, at most (each side): the
#: per-sample topics' queue depth.
MAX_PENDING = interfaces.SAMPLE_QOS.depth
UNKNOWN_NAME = "unknown anomaly"
_ULLAGE = catalog.CHANNELS.index("ullage_pressure")


def state_name(state: int) -> str:
    """The name an operator reads for ``state``: a catalog class, or "unknown anomaly"."""
    return UNKNOWN_NAME if state < 0 else catalog.CLASSES[state]


class MonitorNode(Node):
    """Thin adapter from SensorFrame + ValveStates to OperatorState around a LiveMonitor."""

    def __init__(self, **kwargs) -> None:
        from propanom_classify import monitor

        super().__init__("propanom_monitor", **kwargs)
        self.monitor_card = rosnode.declare(
            self,
            "monitor_card",
            str(monitor.DEFAULT_CARD),
            rosnode.str_param("monitor card (JSON: model, detector, alarm rules)", read_only=True),
        )
        self.threads = rosnode.declare(
            self,
            "threads",
            1,
            rosnode.int_param("torch CPU threads (1 keeps per-sample latency steady)", 1, 256),
        )
        self.stall_periods = rosnode.declare(
            self,
            "stall_periods",
            10,
            rosnode.int_param(
                "WARN after this many sample periods without a sensor frame", 1, 10**6
            ),
        )
        self.diagnostics = rosnode.Diagnostics(self, "monitor")
        self.monitor = None
        self.live = None
        try:
            import torch

            torch.set_num_threads(self.threads)
            if not self.monitor_card:
                raise ValueError("parameter monitor_card is not set")
            self.monitor = monitor.load_monitor(
                self.monitor_card, say=lambda text: self.get_logger().info(text)
            )
            self.live = self.monitor.live(catalog.N_SAMPLES)
        except (OSError, ValueError, RuntimeError, KeyError, TypeError) as exc:
            self.monitor = None
            self.diagnostics.update(rosnode.ERROR, f"no monitor loaded: {exc}")

        topic = interfaces.STATE
        self._msg_class = topic.msg_class()
        self._pub = self.create_publisher(self._msg_class, topic.name, topic.qos.to_rclpy())
        for source, callback in (
            (interfaces.SENSORS, self._on_sensors),
            (interfaces.VALVES, self._on_valves),
            (interfaces.TRIAL, self._on_trial),
        ):
            self.create_subscription(
                source.msg_class(), source.name, callback, source.qos.to_rclpy()
            )
        self._expected: dict[str, int] = {}
        self._sensors: dict[tuple[str, int], object] = {}
        self._valves: dict[tuple[str, int], object] = {}
        self._features = telemetry.ValveFeatureStream()
        self._trial_id: str | None = None
        self._next = 0
        self._first_alarm = math.nan
        self._first_class = 0
        self._first_report = math.nan
        self._order: np.ndarray | None = None
        self._order_for: tuple[str, ...] = ()
        self.frames_received = 0
        self.valves_received = 0
        self.published = 0
        self._cost_s: list[float] = []
        self.health = None
        if self.monitor is not None:
            self.health = rosnode.InputMonitor(self, self.diagnostics, self.stall_periods)
            self.diagnostics.update(
                rosnode.OK,
                "waiting for sensor frames and valve states",
                monitor_card=self.monitor_card,
                threads=self.threads,
                inputs=len(monitor.ALL_INPUTS),
            )

    def exit_counts(self) -> str:
        """Messages received and states published (logged when the node exits)."""
        return (
            f"{self.frames_received} sensor frames and {self.valves_received} valve states"
            f" received, {self.published} states published"
        )

    # -- callbacks ------------------------------------------------------------------------
    def _on_trial(self, info) -> None:
        self._expected[info.trial_id] = int(info.n_samples)
        if info.sample_period > 0 and self.health is not None:
            self.health.period = float(info.sample_period)

    def _on_sensors(self, frame) -> None:
        self.frames_received += 1
        if self.live is None:
            return
        self.health.frame()
        self._arrive(frame, self._sensors, self._valves, sensors_first=True)

    def _on_valves(self, msg) -> None:
        self.valves_received += 1
        if self.live is None:
            return
        self._arrive(msg, self._valves, self._sensors, sensors_first=False)

    def _arrive(self, msg, mine: dict, other: dict, *, sensors_first: bool) -> None:
        """Pair a message with its other half by (trial id, sample index), or keep it."""
        key = (msg.trial_id, int(msg.sample_index))
        if msg.trial_id == self._trial_id and key[1] < self._next:
            self._error(key, "repeated or out-of-order sample; ignored")
            return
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
        if trial_id != self._trial_id:
            self._start_trial(trial_id, i)
        if i > self._next:
            self._error(
                (trial_id, i), f"gap: samples {self._missing(trial_id, i)}, no state for them"
            )
        self._next = i + 1
        x, why = self._inputs(frame, valves)
        if x is None:
            self._error((trial_id, i), f"{why}; no state")
            return
        try:
            state, proba, fraction, alarm = self.live.push(i, x)
        except ValueError as exc:
            self._error((trial_id, i), f"{exc}; no state")
            return
        self._publish(frame, state, proba, fraction, alarm)
        if i == self._expected.get(trial_id, -1) - 1:
            self.health.active = False  # the run is over: silence is not a stall
        self._cost_s.append(time.perf_counter() - start)
        if len(self._cost_s) >= 200:
            cost = np.array(self._cost_s) * 1e3
            self.diagnostics.set_values(
                cost_p50_ms=f"{np.percentile(cost, 50):.2f}",
                cost_p99_ms=f"{np.percentile(cost, 99):.2f}",
                frames_received=self.frames_received,
                valves_received=self.valves_received,
                published=self.published,
                trial_id=trial_id,
                state=state_name(state),
            )
            self._cost_s.clear()

    def _start_trial(self, trial_id: str, first: int) -> None:
        """A new run from sample ``first``: fresh streams; what was pending for others dropped.

        A node that joins a run late starts at its first sample (the detector sees the
        earlier ones as unavailable), as the classifier node does.
        """
        for pending in (self._sensors, self._valves):
            for key in [k for k in pending if k[0] != trial_id]:
                del pending[key]
        self._trial_id = trial_id
        self.live = self.monitor.live(self._expected.get(trial_id, catalog.N_SAMPLES))
        self._features.reset()
        self._next = first
        self._first_alarm = math.nan
        self._first_class = 0
        self._first_report = math.nan
        self.health.active = True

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

    def _channel_order(self, names: Sequence[str]) -> np.ndarray | None:
        """Column order that maps a frame's channels onto catalog.CHANNELS (None: mismatch)."""
        names = tuple(names)
        if names != self._order_for:
            self._order_for = names
            if sorted(names) == sorted(catalog.CHANNELS) and len(set(names)) == len(names):
                self._order = np.array([names.index(c) for c in catalog.CHANNELS])
            else:
                self._order = None
        return self._order

    def _inputs(self, frame, valves) -> tuple[np.ndarray | None, str]:
        """The (33,) monitor inputs of a sample, or None and why not."""
        order = self._channel_order(frame.channel_names)
        if order is None:
            missing = sorted(set(catalog.CHANNELS) - set(frame.channel_names))
            return None, (
                f"channels {list(frame.channel_names)} are not {list(catalog.CHANNELS)}"
                f" (missing {missing})"
            )
        values = np.asarray(frame.values, dtype=np.float64)
        if len(values) != len(order):
            return None, f"{len(values)} values for {len(order)} channels"
        sensors = values[order]
        if tuple(valves.valve_names) != catalog.VALVES:
            return None, f"valves {list(valves.valve_names)} are not {list(catalog.VALVES)}"
        features = None
        if np.isfinite(sensors[_ULLAGE]):  # the valve history goes on past other bad channels
            features = self._features.push(valves, float(sensors[_ULLAGE]))
            if features is None:
                return None, "valve states without limit-switch telemetry"
        if not np.isfinite(sensors).all():
            bad = [c for c, v in zip(catalog.CHANNELS, sensors, strict=True) if not np.isfinite(v)]
            return None, f"non-finite values in {bad}"
        return np.concatenate([sensors, features]), ""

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
        msg.state_name = state_name(int(state))
        msg.alarm = bool(alarm)
        msg.alarm_fraction = float(fraction)
        msg.first_alarm_elapsed = self._first_alarm
        msg.first_reported_class = self._first_class
        msg.first_report_elapsed = self._first_report
        msg.confidence = float(proba[state] if state > 0 else proba.max())
        self._pub.publish(msg)
        self.published += 1

    def _error(self, key: tuple[str, int], text: str) -> None:
        self.health.error(f"trial {key[0]} sample {key[1]}: {text}")


def _span(indices: list[int]) -> str:
    return str(indices[0]) if len(indices) == 1 else f"{indices[0]}..{indices[-1]}"


def main(args: Sequence[str] | None = None) -> int:
    """Console entry point: ``propanom-monitor --ros-args -p monitor_card:=PATH``."""
    return rosnode.spin(MonitorNode, args)
