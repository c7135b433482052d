"""The ground-station graph in one process: sim, detector and classifier nodes on one executor.

:class:`Pipeline` builds the nodes on one rclpy context, spins them until the simulated trial
has been published and every sample has its final detection fraction and class
probabilities, and hands back what a collector node heard on the output topics as arrays.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from rclpy.executors import SingleThreadedExecutor
from rclpy.node import Node
from rclpy.parameter import Parameter

from propanom_sim import catalog, interfaces


@dataclass
class PipelineResult:
    """What the graph produced for one trial, per sample (NaN where a message is missing)."""

    trial_id: str
    info: object
    elapsed: np.ndarray  # (n,) s
    sensors: np.ndarray  # (n, 7)
    truth: np.ndarray  # (n,) class id, -1 where no truth message arrived
    overall: np.ndarray  # (n,) final F_ovr
    forward_backward: np.ndarray  # (n, n_windows)
    probabilities: np.ndarray | None  # (n, 25) or None without a classifier
    counts: dict[str, int] = field(default_factory=dict)
    wall_s: float = 0.0


class Collector(Node):
    """Subscribes every output topic and keeps the messages of the current trial by sample."""

    def __init__(self, n_samples: int, **kwargs) -> None:
        super().__init__("propanom_collector", **kwargs)
        self.n = n_samples
        self.info = None
        self.sensors = np.full((n_samples, len(catalog.CHANNELS)), np.nan)
        self.elapsed = np.full(n_samples, np.nan)
        self.truth = np.full(n_samples, -1, dtype=int)
        self.overall = np.full(n_samples, np.nan)
        self.forward_backward: np.ndarray | None = None
        self.probabilities = np.full((n_samples, catalog.N_CLASSES), np.nan)
        self.counts = {t.name: 0 for t in interfaces.TOPICS}
        topics = {
            interfaces.TRIAL: self._on_trial,
            interfaces.SENSORS: self._on_sensors,
            interfaces.TRUTH: self._on_truth,
            interfaces.DETECTION: self._on_detection,
            interfaces.CLASSIFICATION: self._on_classification,
        }
        for topic, callback in topics.items():
            self.create_subscription(
                topic.msg_class(), topic.name, self._counting(topic, callback), topic.qos.to_rclpy()
            )

    def _counting(self, topic, callback):
        def wrapped(msg):
            self.counts[topic.name] += 1
            callback(msg)

        return wrapped

    def _on_trial(self, msg) -> None:
        self.info = msg

    def _on_sensors(self, msg) -> None:
        self.sensors[msg.sample_index] = msg.values
        self.elapsed[msg.sample_index] = msg.elapsed

    def _on_truth(self, msg) -> None:
        self.truth[msg.sample_index] = msg.class_id

    def _on_detection(self, msg) -> None:
        if self.forward_backward is None:
            self.forward_backward = np.full((self.n, len(msg.window_sizes)), np.nan)
        self.overall[msg.sample_index] = msg.overall
        self.forward_backward[msg.sample_index] = msg.forward_backward

    def _on_classification(self, msg) -> None:
        self.probabilities[msg.sample_index] = msg.probabilities


class Pipeline:
    """sim -> detector (-> classifier) -> collector on one context and one executor."""

    def __init__(
        self,
        context,
        *,
        detector_file: Path,
        model_file: Path | None = None,
        anomaly_class: int = 0,
        seed: int = 0,
        real_time_factor: float = 0.0,
        trial_id: str = "",
    ) -> None:
        from propanom_detect.node import DetectorNode
        from propanom_sim.sim_node import SimNode

        self.context = context
        self.executor = SingleThreadedExecutor(context=context)
        self.collector = Collector(catalog.N_SAMPLES, context=context)
        self.detector = DetectorNode(
            context=context,
            parameter_overrides=[Parameter("detector_file", value=str(detector_file))],
        )
        self.classifier = None
        if model_file is not None:
            from propanom_classify.node import ClassifierNode

            self.classifier = ClassifierNode(
                context=context,
                parameter_overrides=[Parameter("model_file", value=str(model_file))],
            )
        subscribers = 3 if self.classifier is not None else 2
        self.sim = SimNode(
            context=context,
            parameter_overrides=[
                Parameter("anomaly_class", value=int(anomaly_class)),
                Parameter("seed", value=int(seed)),
                Parameter("real_time_factor", value=float(real_time_factor)),
                Parameter("wait_for_subscribers", value=subscribers),
                Parameter("trial_id", value=trial_id),
            ],
        )
        self.nodes = [n for n in (self.collector, self.detector, self.classifier, self.sim) if n]
        for node in self.nodes:
            self.executor.add_node(node)

    def _complete(self) -> bool:
        c = self.collector
        n = catalog.N_SAMPLES
        done = self.sim.done and c.counts[interfaces.DETECTION.name] >= n
        if self.classifier is not None:
            done = done and c.counts[interfaces.CLASSIFICATION.name] >= n
        return done

    def run(self, timeout_s: float = 600.0) -> PipelineResult:
        """Spin until the trial is through the graph; TimeoutError past ``timeout_s``."""
        start = time.monotonic()
        deadline = start + timeout_s
        while not self._complete():
            if time.monotonic() > deadline:
                raise TimeoutError(
                    f"pipeline incomplete after {timeout_s:.0f} s: {self.collector.counts}"
                )
            self.executor.spin_once(timeout_sec=0.05)
        c = self.collector
        return PipelineResult(
            trial_id=c.info.trial_id if c.info is not None else "",
            info=c.info,
            elapsed=c.elapsed,
            sensors=c.sensors,
            truth=c.truth,
            overall=c.overall,
            forward_backward=c.forward_backward,
            probabilities=c.probabilities if self.classifier is not None else None,
            counts=dict(c.counts),
            wall_s=time.monotonic() - start,
        )

    def close(self) -> None:
        for node in self.nodes:
            self.executor.remove_node(node)
            node.destroy_node()
        self.executor.shutdown(timeout_sec=1.0)
