"""propanom-pipeline: the ground-station graph in one process.

sim (or replay of a bag), detector, classifier, the monitor (the operator state, when a
monitor card is given) and optionally the recorder run as nodes on one executor. A collector
node keeps what the output topics carry; a console view shows the phase, sample, F_ovr, top
class, operator state and alarms while it runs; at the end the Fig. 8-style figure and a
summary (first alarm, first reported class, detection delay, per-trial scores against the
truth topic, the operator state's first alarm, first report and final state) are written.
``--rate 0`` runs as fast as the graph allows without dropping a message: every node consumes
each sample before the source publishes the next.
"""

from __future__ import annotations

import json
import signal
import sys
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from rclpy.executors import SingleThreadedExecutor
from rclpy.node import Node
from rclpy.parameter import Parameter

from propanom_sim import catalog
from propanom_sim.cli import Parser, run_main
from propanom_sim.ros import interfaces

DEFAULT_MODEL = Path("models") / "propanom-lstm.pt"
#: Collector value of a sample with no OperatorState (the operator states are -3..24).
NO_STATE = -99


@dataclass
class PipelineResult:
    """What the graph produced for one trial, per sample (NaN where a message is missing)."""

    trial_id: str
    info: object
    elapsed: np.ndarray  # (n,) s
    sensors: np.ndarray  # (n, 7)
    truth: np.ndarray  # (n,) class id, -1 where no truth message arrived
    overall: np.ndarray  # (n,) final F_ovr
    forward_backward: np.ndarray | None  # (n, n_windows)
    probabilities: np.ndarray | None  # (n, 25) or None without a classifier
    counts: dict[str, int] = field(default_factory=dict)
    wall_s: float = 0.0  # the whole run, start-up (discovery, subscribers) included
    stream_s: float = float("nan")  # first sensor frame received to the graph complete
    latency_s: np.ndarray | None = None  # sensor frame to classification, both as received
    stamp_latency_s: np.ndarray | None = None  # sensor stamp to classification received
    state: np.ndarray | None = None  # (n,) operator state; NO_STATE where none arrived
    state_alarm: np.ndarray | None = None  # (n,) bool, the operator alarm (latched)
    state_fraction: np.ndarray | None = None  # (n,) causal alarm fraction, 1 = alarm level
    sensor_channel: str = ""  # the channel a sensor-fault state named ("" none)
    #: (valve, switch) an instrument-fault state named (("", "") none)
    instrument: tuple[str, str] = ("", "")
    state_confidence: np.ndarray | None = None  # (n,) P(reported class right); NaN none
    reason: str = ""  # why the operator alarm stands (the last state's reason; "" none)
    #: What the final F_ovr is judged against: 1 (its cutoff), or a card's alarm threshold
    #: (a card's detector is calibrated to its alarm rule, not to the cutoff).
    alarm_level: float = 1.0

    @property
    def n_samples(self) -> int:
        return len(self.elapsed)


class Collector(Node):
    """Subscribes the output topics and keeps the messages of one trial by sample index."""

    def __init__(self, n_samples: int = catalog.N_SAMPLES, **kwargs) -> None:
        super().__init__("propanom_collector", **kwargs)
        self.n = n_samples
        self.info = None
        self.sensors = np.full((n_samples, len(catalog.CHANNELS)), np.nan)
        self.elapsed = np.full(n_samples, np.nan)
        self.truth = np.full(n_samples, -1, dtype=int)
        self.overall = np.full(n_samples, np.nan)
        self.forward_backward: np.ndarray | None = None
        self.probabilities = np.full((n_samples, catalog.N_CLASSES), np.nan)
        self.state = np.full(n_samples, NO_STATE, dtype=int)
        self.state_alarm = np.zeros(n_samples, dtype=bool)
        self.state_fraction = np.full(n_samples, np.nan)
        self.state_confidence = np.full(n_samples, np.nan)
        self.sensor_channel = ""
        self.instrument = ("", "")
        self.reason = ""
        self.sent_at = np.full(n_samples, np.nan)  # wall time a sensor frame was seen
        self.latency = np.full(n_samples, np.nan)
        # System time at receipt minus the sensor stamp: end-to-end latency when the source
        # stamps samples with the wall clock (the sim node at real-time factor 1).
        self.stamp_latency = np.full(n_samples, np.nan)
        self.counts = {t.name: 0 for t in interfaces.TOPICS}
        self.last = {
            "sample": -1,
            "overall": np.nan,
            "top": 0,
            "confidence": np.nan,
            "state": None,
        }
        self.alarms = 0
        topics = {
            interfaces.TRIAL: self._on_trial,
            interfaces.SENSORS: self._on_sensors,
            interfaces.TRUTH: self._on_truth,
            interfaces.DETECTION: self._on_detection,
            interfaces.CLASSIFICATION: self._on_classification,
            interfaces.STATE: self._on_state,
            interfaces.VALVES: lambda msg: None,  # counted, so the recording can be checked
        }
        for topic, callback in topics.items():
            self.create_subscription(
                topic.msg_class(),
                topic.name,
                self._counting(topic, callback),
                topic.qos.subscription_profile(),
            )

    def _counting(self, topic, callback):
        def wrapped(msg):
            self.counts[topic.name] += 1
            callback(msg)

        return wrapped

    def _on_trial(self, msg) -> None:
        self.info = msg

    def _on_sensors(self, msg) -> None:
        i = msg.sample_index
        if i < self.n:
            self.sensors[i] = msg.values
            self.elapsed[i] = msg.elapsed
            self.sent_at[i] = time.perf_counter()
            self.last["sample"] = i

    def _on_truth(self, msg) -> None:
        if msg.sample_index < self.n:
            self.truth[msg.sample_index] = msg.class_id

    def _on_detection(self, msg) -> None:
        if msg.sample_index >= self.n:
            return
        if self.forward_backward is None:
            self.forward_backward = np.full((self.n, len(msg.window_sizes)), np.nan)
        self.overall[msg.sample_index] = msg.overall
        self.forward_backward[msg.sample_index] = msg.forward_backward
        self.last["overall"] = msg.overall
        self.alarms += bool(msg.anomalous)

    def _on_classification(self, msg) -> None:
        i = msg.sample_index
        if i < self.n:
            self.probabilities[i] = msg.probabilities
            self.latency[i] = time.perf_counter() - self.sent_at[i]
            stamp = msg.header.stamp.sec * 1_000_000_000 + msg.header.stamp.nanosec
            self.stamp_latency[i] = (time.time_ns() - stamp) / 1e9
            self.last["top"] = msg.predicted_class
            self.last["confidence"] = msg.confidence

    def _on_state(self, msg) -> None:
        i = msg.sample_index
        if i < self.n:
            self.state[i] = msg.state
            self.state_alarm[i] = msg.alarm
            self.state_fraction[i] = msg.alarm_fraction
            self.state_confidence[i] = msg.confidence
            self.sensor_channel = msg.sensor_channel or self.sensor_channel
            if msg.instrument_valve:
                self.instrument = (msg.instrument_valve, msg.instrument_switch)
            self.reason = getattr(msg, "reason", "") or self.reason
            self.last["state"] = msg


class Pipeline:
    """source (sim or replay) -> detector (-> classifier, monitor, recorder) -> collector."""

    def __init__(
        self,
        context,
        *,
        detector_file: Path | None = None,
        model_file: Path | None = None,
        monitor_card: Path | None = None,
        anomaly_class: int = 0,
        seed: int = 0,
        real_time_factor: float = 0.0,
        trial_id: str = "",
        replay: Path | None = None,
        map_file: Path | None = None,
        record: Path | None = None,
        record_compression: str | None = None,
    ) -> None:
        """With ``monitor_card`` the graph is the card's: its detector, classifier and
        monitor nodes (``detector_file`` and ``model_file`` are not used); without, the
        detector of ``detector_file`` and the classifier of ``model_file`` alone, no state."""
        from propanom_classify.detector_node import DetectorNode
        from propanom_classify.node import ClassifierNode

        self.context = context
        self.executor = SingleThreadedExecutor(context=context)
        self.collector = Collector(catalog.N_SAMPLES, context=context)
        self.classifier = None
        self.monitor = None
        made: list[Node] = []

        def make(cls, role: str, **parameters):
            node = cls(
                context=context,
                parameter_overrides=[Parameter(k, value=str(v)) for k, v in parameters.items()],
            )
            made.append(node)
            if not node.loaded:
                message = node.diagnostics.message
                for n in made:
                    n.destroy_node()
                raise ValueError(f"{role}: {message}")
            return node

        if monitor_card is not None:
            from propanom_classify.monitor_node import MonitorNode

            self.detector = make(DetectorNode, "detector", monitor_card=monitor_card)
            self.classifier = make(ClassifierNode, "classifier", monitor_card=monitor_card)
            self.monitor = make(MonitorNode, "monitor", monitor_card=monitor_card)
        else:
            if detector_file is None:
                raise ValueError("a monitor card or a detector file is needed")
            self.detector = make(DetectorNode, "detector", detector_file=detector_file)
            if model_file is not None:
                self.classifier = make(ClassifierNode, "classifier", model_file=model_file)
        self.recorder = None
        self.writer = None
        if record is not None:
            from propanom_sim.bag import bagwriter
            from propanom_sim.ros.record import RecorderNode

            self.writer = bagwriter.BagWriter(record, compression=record_compression)
        # Every sensor subscriber of the graph is in this process: the source starts once
        # they have all matched, with no settle (a card's classifier and monitor read the
        # detector's topics, matched before the source exists).
        subscribers = 2 + (self.classifier is not None and monitor_card is None)
        subscribers += record is not None
        self._wait_matched()
        if replay is not None:
            from propanom_sim.ros.replay import ReplayNode

            # Replay the telemetry only: the graph computes its outputs anew.
            outputs = {t.name for t in interfaces.TOPICS} - {
                t.name for t in interfaces.TELEMETRY_TOPICS
            }
            self.source = ReplayNode(
                replay,
                rate=real_time_factor,
                exclude=sorted(outputs),
                map_file=map_file,
                wait_for_subscribers=subscribers,
                settle_s=0.0,
                context=context,
            )
        else:
            from propanom_sim.ros.sim_node import SimNode

            self.source = SimNode(
                context=context,
                parameter_overrides=[
                    Parameter("anomaly_class", value=int(anomaly_class)),
                    Parameter("seed", value=int(seed)),
                    Parameter("real_time_factor", value=float(real_time_factor)),
                    Parameter("wait_for_subscribers", value=subscribers),
                    Parameter("settle_s", value=0.0),
                    Parameter("trial_id", value=trial_id),
                ],
            )
        if self.writer is not None:
            # The source exists, so the recorder discovers its topics at once.
            self.recorder = RecorderNode(self.writer, context=context)
        self.nodes = [
            n
            for n in (
                self.collector,
                self.detector,
                self.classifier,
                self.monitor,
                self.recorder,
                self.source,
            )
            if n is not None
        ]
        for node in self.nodes:
            self.executor.add_node(node)
        self._closers: list[Callable[[], object]] = []

    def _wait_matched(self, timeout_s: float = 10.0) -> None:
        """Until the graph's own edges are matched (a card's detector to its classifier and
        monitor, the classifier to the monitor), so that no sample goes out before its
        consumers listen. TimeoutError naming the edge past ``timeout_s``."""
        if self.monitor is None:
            return
        edges = {
            "detector inputs -> classifier": (self.detector._pub_inputs, 1),
            "detector evidence -> monitor": (self.detector._pub_provisional, 1),
            "classifier -> monitor and collector": (self.classifier._pub, 2),
        }
        deadline = time.monotonic() + timeout_s
        while True:
            waiting = [k for k, (pub, n) in edges.items() if pub.get_subscription_count() < n]
            if not waiting:
                return
            if time.monotonic() > deadline:
                raise TimeoutError(f"graph not connected after {timeout_s:.0f} s: {waiting}")
            time.sleep(0.01)

    def expect_subscriber(self) -> None:
        """One more sensor subscriber (a console beside the graph) the source must wait for:
        else one that matched first would stand in for a node that has not yet."""
        self.source.expect_subscribers(1)

    def close_with(self, close: Callable[[], object]) -> None:
        """Call ``close`` (a companion process's) when the pipeline closes, before its nodes."""
        self._closers.append(close)

    @property
    def n_expected(self) -> int:
        info = self.collector.info
        return int(info.n_samples) if info is not None else catalog.N_SAMPLES

    def complete(self) -> bool:
        c = self.collector
        n = self.n_expected
        done = self.source.done and c.counts[interfaces.DETECTION.name] >= n
        if self.classifier is not None:
            done = done and c.counts[interfaces.CLASSIFICATION.name] >= n
        if self.monitor is not None:
            done = done and c.counts[interfaces.STATE.name] >= n
        if self.recorder is not None:
            # The recorder holds every message the collector saw (only the topics it
            # subscribes count up; the detector's last finals come after the sensors).
            for name, seen in c.counts.items():
                topic = self.writer.topics.get(name)
                if seen:
                    done = done and topic is not None and topic.count >= seen
        return done

    def run(self, timeout_s: float = 600.0, view=None, stop_after: int = 0) -> PipelineResult:
        """Spin until the trial is through the graph; TimeoutError past ``timeout_s``.

        ``stop_after`` > 0 ends the run once that many samples are classified (benchmarks).
        """
        start = time.monotonic()
        deadline = start + timeout_s
        counts = self.collector.counts
        first_frame = None
        while not self.complete():
            if stop_after and counts[interfaces.CLASSIFICATION.name] >= stop_after:
                break
            if time.monotonic() > deadline:
                raise TimeoutError(
                    f"pipeline incomplete after {timeout_s:.0f} s: {self.collector.counts}"
                )
            self.executor.spin_once(timeout_sec=0.05)
            if first_frame is None and counts[interfaces.SENSORS.name]:
                first_frame = time.monotonic()
            if view is not None:
                view.update(self.collector)
        c = self.collector
        n = self.n_expected
        return PipelineResult(
            trial_id=c.info.trial_id if c.info is not None else "",
            info=c.info,
            elapsed=c.elapsed[:n],
            sensors=c.sensors[:n],
            truth=c.truth[:n],
            overall=c.overall[:n],
            forward_backward=None if c.forward_backward is None else c.forward_backward[:n],
            probabilities=c.probabilities[:n] if self.classifier is not None else None,
            counts=dict(c.counts),
            wall_s=time.monotonic() - start,
            stream_s=time.monotonic() - first_frame if first_frame is not None else float("nan"),
            latency_s=c.latency[:n] if self.classifier is not None else None,
            stamp_latency_s=c.stamp_latency[:n] if self.classifier is not None else None,
            state=c.state[:n].copy() if self.monitor is not None else None,
            state_alarm=c.state_alarm[:n].copy() if self.monitor is not None else None,
            state_fraction=c.state_fraction[:n].copy() if self.monitor is not None else None,
            state_confidence=c.state_confidence[:n].copy() if self.monitor is not None else None,
            reason=c.reason,
            sensor_channel=c.sensor_channel,
            instrument=c.instrument,
            alarm_level=self.detector.monitor.rule.threshold if self.monitor else 1.0,
        )

    def close(self) -> None:
        for close in self._closers:
            close()
        if self.writer is not None:
            self.writer.close()
        for node in self.nodes:
            self.executor.remove_node(node)
            node.destroy_node()
        self.executor.shutdown(timeout_sec=1.0)


def phase_at(elapsed: float) -> str:
    for name, a, b in catalog.PHASES:
        if a <= elapsed < b or (b == catalog.DURATION and elapsed == b):
            return name
    return "-"


class ConsoleView:
    """A live line (rich) with phase, sample, F_ovr, top class and alarms, 4 times a second."""

    def __init__(self) -> None:
        from rich.console import Console
        from rich.live import Live

        self.console = Console(stderr=True)
        self.live = Live(console=self.console, refresh_per_second=4, transient=False)
        self._next = 0.0

    def __enter__(self) -> ConsoleView:
        self.live.__enter__()
        return self

    def __exit__(self, *exc) -> None:
        self.live.__exit__(*exc)

    def update(self, c: Collector) -> None:
        now = time.monotonic()
        if now < self._next:
            return
        self._next = now + 0.25
        i = c.last["sample"]
        t = c.elapsed[i] if i >= 0 else 0.0
        f = c.last["overall"]
        alarm = "[bold red]ALARM[/]" if np.isfinite(f) and f > 1 else "[green]nominal[/]"
        top = catalog.CLASSES[c.last["top"]]
        conf = c.last["confidence"]
        state = c.last["state"]
        if state is None:
            operator = ""
        else:
            color = "red" if state.alarm else "green"
            named = f" ({state.confidence:.2f})" if state.state > 0 else ""
            operator = f"  state: [bold {color}]{state.state_name}[/]{named}"
        self.live.update(
            f"{phase_at(t):<26} sample {i + 1:>5}/{c.n}  t={t:7.1f} s  F_ovr={f:7.3f} {alarm}  "
            f"top: {top} ({conf:.2f})  alarms: {c.alarms}{operator}"
        )


def summarize(result: PipelineResult) -> dict:
    """First alarm, first reported class, delay, and per-trial scores against the truth."""
    from sklearn.metrics import precision_recall_fscore_support

    info = result.info
    over = result.overall > result.alarm_level
    alarms = np.flatnonzero(over)
    out: dict = {
        "trial_id": result.trial_id,
        "class_id": int(info.class_id) if info is not None else None,
        "class_name": info.class_name if info is not None else None,
        "samples": result.n_samples,
        "wall_s": result.wall_s,
        "samples_per_s": result.n_samples / result.wall_s,
        "messages": {k: v for k, v in result.counts.items() if v},
        "first_alarm_s": float(result.elapsed[alarms[0]]) if len(alarms) else None,
        "detector_alarm_level": result.alarm_level,
    }
    start = info.anomaly_start if info is not None and info.class_id not in (0, 255) else None
    out["anomaly_start_s"] = start
    out["anomaly_end_s"] = info.anomaly_end if start is not None else None
    if start is not None:
        after = alarms[result.elapsed[alarms] >= start]
        out["detection_delay_s"] = float(result.elapsed[after[0]] - start) if len(after) else None
    has_truth = bool(np.all(result.truth >= 0))
    if has_truth:
        truth_anom = result.truth > 0
        p, r, f, _ = precision_recall_fscore_support(
            truth_anom, over, average="binary", zero_division=0
        )
        out["detector_vs_truth"] = {"precision": p, "recall": r, "f1": f}
    if result.probabilities is not None:
        from propanom_classify.metrics import first_reports, gate_by_detector

        pred = np.argmax(result.probabilities, axis=1)
        cls, at = first_reports(pred[None], debounce=3)
        out["first_reported_class"] = catalog.CLASSES[cls[0]] if cls[0] >= 0 else None
        out["first_report_s"] = float(result.elapsed[at[0]]) if at[0] >= 0 else None
        if start is not None and at[0] >= 0:
            out["report_delay_s"] = float(result.elapsed[at[0]] - start)
        # The same, only where the detector's final F_ovr > 1 (metrics.gate_by_detector).
        gated = gate_by_detector(pred[None], over[None])
        cls, at = first_reports(gated, debounce=3)
        out["first_gated_class"] = catalog.CLASSES[cls[0]] if cls[0] >= 0 else None
        out["first_gated_report_s"] = float(result.elapsed[at[0]]) if at[0] >= 0 else None
        if has_truth:
            labels = sorted(set(result.truth.tolist()) | set(pred.tolist()))
            p, r, f, _ = precision_recall_fscore_support(
                result.truth, pred, labels=labels, average="macro", zero_division=0
            )
            out["classifier_vs_truth_macro"] = {"precision": p, "recall": r, "f1": f}
        lat = result.latency_s[np.isfinite(result.latency_s)] * 1e3
        if len(lat):
            out["latency_ms"] = {
                "p50": float(np.percentile(lat, 50)),
                "p99": float(np.percentile(lat, 99)),
            }
    if result.state is not None:
        out["operator"] = operator_summary(result, start)
    return out


def operator_summary(result: PipelineResult, anomaly_start: float | None) -> dict:
    """The operator state's first alarm, first reported class (with times) and final state."""
    from propanom_classify.monitor_node import state_name

    state, alarm, elapsed = result.state, result.state_alarm, result.elapsed
    got = state != NO_STATE
    alarmed = np.flatnonzero(got & alarm)
    reported = np.flatnonzero(got & (state > 0))
    last = np.flatnonzero(got)
    out: dict = {
        "samples_with_state": int(got.sum()),
        "final_state": state_name(int(state[last[-1]]), result.sensor_channel, result.instrument)
        if len(last)
        else None,
        "sensor_channel": result.sensor_channel or None,
        "instrument": " ".join(n for n in result.instrument if n) or None,
        "first_alarm_s": float(elapsed[alarmed[0]]) if len(alarmed) else None,
        "first_reported_class": catalog.CLASSES[state[reported[0]]] if len(reported) else None,
        "first_report_s": float(elapsed[reported[0]]) if len(reported) else None,
        "first_report_confidence": float(result.state_confidence[reported[0]])
        if len(reported) and result.state_confidence is not None
        else None,
        "reason": result.reason or None,
        "alarmed_samples": len(alarmed),
    }
    if anomaly_start is not None:
        for key, hit in (("alarm_delay_s", alarmed), ("report_delay_s", reported)):
            after = hit[elapsed[hit] >= anomaly_start]
            out[key] = float(elapsed[after[0]] - anomaly_start) if len(after) else None
    return out


def summary_lines(summary: dict) -> list[str]:
    """The run in lines: the operator state first (what a control room acts on), then the
    analysis figures (the detector's finals, the classifier alone) under a heading that says
    they are not the state."""
    lines = [
        f"trial {summary['trial_id']}: class {summary['class_id']} ({summary['class_name']}), "
        f"{summary['samples']} samples in {summary['wall_s']:.1f} s "
        f"({summary['samples_per_s']:.0f} samples/s)",
    ]
    if summary.get("anomaly_start_s") is not None:
        lines.append(
            f"injected: {summary['anomaly_start_s']:.2f} s to {summary['anomaly_end_s']:.2f} s"
        )
    if "operator" in summary:
        op = summary["operator"]
        lines.append(f"operator state: {op['final_state']}")
        alarm = op["first_alarm_s"]
        text = "  alarm: " + ("none" if alarm is None else f"at {alarm:.2f} s")
        if op.get("alarm_delay_s") is not None:
            text += f" (delay {op['alarm_delay_s']:.2f} s)"
        lines.append(text + (f"; why: {op['reason']}" if op.get("reason") else ""))
        report = op["first_report_s"]
        text = "  first reported class: "
        text += "none" if report is None else f"{op['first_reported_class']} at {report:.2f} s"
        if op.get("report_delay_s") is not None:
            text += f" (delay {op['report_delay_s']:.2f} s)"
        conf = op.get("first_report_confidence")
        if conf is not None and np.isfinite(conf):
            text += f", confidence {conf:.2f}"
        lines.append(text)
    lines.append(
        "messages: "
        + ", ".join(
            f"{k} {v}" for k, v in summary["messages"].items() if k != interfaces.DIAGNOSTICS.name
        )
    )
    paper = []
    first = summary["first_alarm_s"]
    level = summary.get("detector_alarm_level", 1.0)
    over = "its cutoff" if level == 1.0 else f"the card's alarm level ({level:.1f})"
    first_text = "none" if first is None else f"{first:.2f} s"
    paper.append(f"  detector first alarm (final F_ovr over {over}): {first_text}")
    if "detection_delay_s" in summary:
        d = summary["detection_delay_s"]
        paper.append(f"  detector delay: {'not detected' if d is None else f'{d:.2f} s'}")
    for key, what in (
        ("first_report", "classifier alone, first reported class"),
        ("first_gated_report", "classifier alone, gated by the detector's finals"),
    ):
        if f"{key}_s" in summary:
            at = summary[f"{key}_s"]
            name = summary["first_reported_class" if key == "first_report" else "first_gated_class"]
            paper.append(f"  {what}: none" if at is None else f"  {what}: {name} at {at:.2f} s")
    for key in ("detector_vs_truth", "classifier_vs_truth_macro"):
        if key in summary:
            s = summary[key]
            paper.append(
                f"  {key.replace('_', ' ')}: precision {s['precision']:.3f} "
                f"recall {s['recall']:.3f} F1 {s['f1']:.3f}"
            )
    lines.append(
        "analysis (not the operator state: the detector's final forward-backward fraction, "
        "paper Eq. 4, and the classifier's top class without the alarm rule):"
    )
    lines += paper
    if "latency_ms" in summary:
        lines.append(
            f"sensor-to-classification latency: p50 {summary['latency_ms']['p50']:.2f} ms"
            f", p99 {summary['latency_ms']['p99']:.2f} ms"
        )
    return lines


def run_once(
    detector_file: Path,
    model_file: Path | None,
    *,
    view: bool = False,
    timeout_s: float = 600.0,
    ros_args: Sequence[str] | None = None,
    web_console: bool = False,
    **kwargs,
) -> PipelineResult:
    """Run one trial through the graph in a private rclpy context (``--ros-args`` applied);
    ``web_console``: with the web console (propanom_console) in a process beside it."""
    import rclpy
    from rclpy.context import Context

    context = Context()
    rclpy.init(args=list(ros_args) if ros_args else None, context=context)
    # A service manager's SIGTERM, a closed terminal's SIGHUP: Ctrl-C's way out, so the
    # console process and the recorder close with the graph (issue 21 item 5).
    previous = {sig: signal.signal(sig, _interrupt) for sig in (signal.SIGTERM, signal.SIGHUP)}
    try:
        pipeline = Pipeline(context, detector_file=detector_file, model_file=model_file, **kwargs)
        try:
            if web_console:  # prints the page's URL
                from propanom_console.node import attach

                attach(pipeline, ros_args or ())
            if view:
                with ConsoleView() as console:
                    return pipeline.run(timeout_s, view=console)
            return pipeline.run(timeout_s)
        finally:
            pipeline.close()
    finally:
        for sig, handler in previous.items():
            signal.signal(sig, handler)
        rclpy.try_shutdown(context=context)


def _interrupt(signum: int, _frame) -> None:
    raise KeyboardInterrupt(signal.Signals(signum).name)


def plot_result(result: PipelineResult, path: Path) -> Path:
    """The Fig. 8-style figure of a run: with a card's graph, the state's alarm fraction (the
    evidence it was made of) and the card's LSTM; else the detector's F_ovr and the LSTM."""
    from propanom_classify.trial_figure import plot_trial_outputs

    card = result.state_fraction is not None
    panels = []
    if result.probabilities is not None:
        what = "the card's LSTM" if card else "LSTM"
        panels.append((f"{what}: class probabilities (live)", result.probabilities))
    truth = result.truth if np.all(result.truth >= 0) else None
    name = result.info.class_name if result.info is not None else ""
    return plot_trial_outputs(
        path,
        result.elapsed,
        result.sensors,
        result.state_fraction if card else result.overall,
        truth=truth,
        probabilities=panels,
        title=f"{result.trial_id}: {name} (live graph output)",
        overall_label="monitor alarm fraction (the state's evidence)" if card else "$F_{ovr}$",
        level_label="alarm level (1)" if card else "cutoff (F = 1)",
    )


def default_monitor_card() -> Path | None:
    """The shipped monitor card where it exists, else None (the graph runs without it)."""
    from propanom_classify.monitor import DEFAULT_CARD

    return DEFAULT_CARD if DEFAULT_CARD.is_file() else None


def default_detector(monitor_card: Path | None) -> Path:
    """The detector the monitor card (else the shipped card) names: fitted from the twin's
    nominal runs on first use and cached, saying so (:func:`monitor.card_detector_file`)."""
    from propanom_classify.monitor import DEFAULT_CARD, card_detector_file

    card = monitor_card or DEFAULT_CARD
    if not Path(card).is_file():
        raise FileNotFoundError(f"no --detector and no monitor card at {card} to take it from")
    path = card_detector_file(card, say=lambda line: print(line, file=sys.stderr))
    print(f"detector: {path} (from {card})", file=sys.stderr)
    return path


def main(argv: Sequence[str] | None = None) -> int:
    from rclpy.utilities import remove_ros_args

    argv = list(sys.argv if argv is None else argv)
    parser = Parser(prog="propanom-pipeline", description=__doc__.split("\n")[0])
    parser.add_argument("--class", dest="class_id", type=int, default=2)
    parser.add_argument("--seed", type=int, default=7)
    parser.add_argument("--rate", type=float, default=0.0, help="real-time factor, 0 = max")
    parser.add_argument("--replay", type=Path, help="replay this bag instead of simulating")
    parser.add_argument(
        "--map", type=Path, dest="map_file", help="channel map of a --replay bag of other types"
    )
    parser.add_argument("--record", type=Path, help="record the graph into this new bag")
    parser.add_argument(
        "--detector",
        type=Path,
        help="with --no-monitor: detector file (default: the shipped card's, fitted from the "
        "twin on first use and cached)",
    )
    parser.add_argument(
        "--model",
        type=Path,
        default=DEFAULT_MODEL,
        help=f"with --no-monitor: model file (default {DEFAULT_MODEL})",
    )
    parser.add_argument("--no-classifier", action="store_true", help="run without the classifier")
    parser.add_argument(
        "--monitor",
        type=Path,
        default=None,
        help="monitor card: the graph's detector, classifier and operator state (default: the "
        "shipped card; models/propanom-paper-monitor.json is the paper's mode)",
    )
    parser.add_argument(
        "--no-monitor",
        action="store_true",
        help="no card: the detector (--detector) and classifier (--model) alone, no state",
    )
    parser.add_argument("--plot", type=Path, help="write the Fig. 8-style figure here")
    parser.add_argument("--summary", type=Path, help="write the summary as JSON here")
    parser.add_argument("--no-view", action="store_true", help="no live console view")
    parser.add_argument(
        "--console",
        action="store_true",
        help="serve the web console (http://127.0.0.1:8080/) and the Foxglove bridge "
        "(ws://127.0.0.1:8765) while it runs",
    )
    args = parser.parse_args(remove_ros_args(argv)[1:])
    monitor_card = None if args.no_monitor else args.monitor or default_monitor_card()
    if args.map_file is not None and args.replay is None:
        parser.error("--map needs --replay BAG")

    def body() -> int:
        catalog.class_name(args.class_id)  # a catalog class or an out-of-catalog fault
        detector = model = None
        if monitor_card is None:  # the detector and the classifier alone
            detector = args.detector or default_detector(None)
            model = None if args.no_classifier else args.model
            if model is not None and not model.is_file():
                raise FileNotFoundError(f"{model}: no model file (or run with --no-classifier)")
        elif args.detector is not None or args.no_classifier:
            parser.error("--detector and --no-classifier go with --no-monitor (a card has its own)")
        else:  # the card's detector, fitted and cached first, saying so here
            default_detector(monitor_card)
        result = run_once(
            detector,
            model,
            monitor_card=monitor_card,
            view=not args.no_view and sys.stderr.isatty(),
            anomaly_class=args.class_id,
            seed=args.seed,
            real_time_factor=args.rate,
            replay=args.replay,
            map_file=args.map_file,
            record=args.record,
            ros_args=argv,
            web_console=args.console,
        )
        summary = summarize(result)
        for line in summary_lines(summary):
            print(line)
        if args.plot:
            print(f"figure: {plot_result(result, args.plot)}")
        if args.summary:
            args.summary.write_text(json.dumps(summary, indent=1, default=float))
        return 0

    return run_main("propanom-pipeline", body)


if __name__ == "__main__":
    sys.exit(main())
