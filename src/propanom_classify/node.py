"""propanom-classify: live LSTM class probabilities.

Subscribes the sensor frames and trial info and publishes ClassProbabilities for every sample.
``context`` chooses how the model sees the past:

- ``window`` (default): the training scheme exactly. Each sample is predicted by the window in
  which it lies in the last 50 of 100 positions (51-100 samples of context), computed
  incrementally (:class:`propanom_classify.model.WindowStream`), so the live output equals
  ``predict_proba`` as evaluated on the test split.
- ``last-100``: the model over the last 100 samples (fewer at the start of a run) for every
  sample, as the issue first described; about 4 times the cost.

A new trial id resets the stream. A NaN value, a gap in sample indices or a channel list the
model was not trained on gives an ERROR diagnostic and no probabilities for that sample (no
made-up values); after a gap or a bad sample the stream restarts at the next good sample, and
the published ``context_samples`` says how much history the model saw.
"""

from __future__ import annotations

import time
from collections.abc import Sequence

import numpy as np
from rclpy.node import Node

from propanom_sim import catalog, interfaces, rosnode


class ClassifierNode(Node):
    """Thin adapter from SensorFrame to ClassProbabilities around the model's live streams."""

    def __init__(self, **kwargs) -> None:
        super().__init__("propanom_classifier", **kwargs)
        self.model_file = rosnode.declare(
            self,
            "model_file",
            "",
            rosnode.str_param("model file written by propanom-train", read_only=True),
        )
        self.device = rosnode.declare(
            self, "device", "cpu", rosnode.str_param("torch device: cpu or cuda", read_only=True)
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
        self.context_mode = rosnode.declare(
            self,
            "context",
            "window",
            rosnode.str_param("window (the training scheme) or last-100", read_only=True),
        )
        self.diagnostics = rosnode.Diagnostics(self, "classifier")
        self.live = None
        self.model = None
        self.channels: tuple[str, ...] = ()
        try:
            import torch

            from propanom_classify.modelfile import load_model

            torch.set_num_threads(self.threads)
            if not self.model_file:
                raise ValueError("parameter model_file is not set")
            if self.context_mode not in ("window", "last-100"):
                raise ValueError(f"context must be window or last-100, got {self.context_mode!r}")
            model = load_model(self.model_file, device=self.device)
            self.channels = tuple(model.header.get("channels", catalog.CHANNELS))
            self.model = model
            self.live = self._new_stream(catalog.N_SAMPLES, 0)
            self.class_names = list(model.header.get("classes", catalog.CLASSES))
        except (OSError, ValueError, RuntimeError) as exc:
            self.diagnostics.update(rosnode.ERROR, f"no model loaded: {exc}")

        topic = interfaces.CLASSIFICATION
        self._msg_class = topic.msg_class()
        self._pub = self.create_publisher(self._msg_class, topic.name, topic.qos.to_rclpy())
        self.create_subscription(
            interfaces.SENSORS.msg_class(),
            interfaces.SENSORS.name,
            self._on_sensors,
            interfaces.SENSORS.qos.to_rclpy(),
        )
        self.create_subscription(
            interfaces.TRIAL.msg_class(),
            interfaces.TRIAL.name,
            self._on_trial,
            interfaces.TRIAL.qos.to_rclpy(),
        )
        self._trial_id: str | None = None
        self._expected: dict[str, int] = {}
        self._next_index = 0
        self._broken = False
        self._order: np.ndarray | None = None
        self._order_for: tuple[str, ...] = ()
        self.frames_received = 0
        self.published = 0
        self._latency_s: list[float] = []
        self.health = rosnode.InputMonitor(self, self.diagnostics, self.stall_periods)
        if self.live is not None:
            self.diagnostics.update(
                rosnode.OK,
                "waiting for sensor frames",
                model_file=self.model_file,
                device=self.device,
                threads=self.threads,
            )

    def _new_stream(self, n_samples: int, offset: int):
        if self.context_mode == "last-100":
            return self.model.live()
        return self.model.window_stream(n_samples, offset)

    def _restart(self, offset: int) -> None:
        """A fresh stream whose first sample is ``offset`` (new trial, gap or bad sample)."""
        n = self._expected.get(self._trial_id, catalog.N_SAMPLES)
        self.live = self._new_stream(max(n, offset + 1), offset)

    def exit_counts(self) -> str:
        """Frames received and probabilities published (logged when the node exits)."""
        return f"{self.frames_received} sensor frames received, {self.published} published"

    def _on_trial(self, info) -> None:
        self._expected[info.trial_id] = int(info.n_samples)
        if info.sample_period > 0:
            self.health.period = float(info.sample_period)

    def _channel_order(self, names: Sequence[str]) -> np.ndarray | None:
        """Column order that maps a frame's channels onto the model's (None: mismatch)."""
        names = tuple(names)
        if names != self._order_for:
            self._order_for = names
            if sorted(names) == sorted(self.channels) and len(set(names)) == len(names):
                self._order = np.array([names.index(c) for c in self.channels])
            else:
                self._order = None
        return self._order

    def _on_sensors(self, frame) -> None:
        self.frames_received += 1
        self.health.frame()
        if self.live is None:
            return
        start = time.perf_counter()
        i = int(frame.sample_index)
        restart = False
        if frame.trial_id != self._trial_id:
            self._trial_id = frame.trial_id
            self.health.active = True
            self._next_index = i
            restart = True
        if i != self._next_index:
            self._error(
                frame, f"gap or reorder: expected sample {self._next_index}, window restarts"
            )
            restart = True
        self._next_index = i + 1
        restart = restart or self._broken
        order = self._channel_order(frame.channel_names)
        if order is None:
            missing = sorted(set(self.channels) - set(frame.channel_names))
            self._error(
                frame,
                f"channels {list(frame.channel_names)} do not match the model's"
                f" {list(self.channels)} (missing {missing}); no probabilities",
            )
            self._broken = True  # the next good sample restarts the stream
            return
        values = np.asarray(frame.values, dtype=np.float64)
        if len(values) != len(order) or not np.isfinite(values).all():
            self._error(frame, "non-finite or missing values; no probabilities, window restarts")
            self._broken = True
            return
        if restart:
            self._restart(i)
            self._broken = False
        probabilities = self.live.push(values[order], i)
        self._publish(frame, probabilities)
        if i == self._expected.get(frame.trial_id, -1) - 1:
            self.health.active = False  # the run is over: silence is not a stall
        self._latency_s.append(time.perf_counter() - start)
        if len(self._latency_s) >= 200:
            lat = np.array(self._latency_s) * 1e3
            self.diagnostics.set_values(
                latency_p50_ms=f"{np.percentile(lat, 50):.2f}",
                latency_p99_ms=f"{np.percentile(lat, 99):.2f}",
                frames_received=self.frames_received,
                published=self.published,
                trial_id=self._trial_id,
            )
            self._latency_s.clear()

    def _publish(self, frame, probabilities: np.ndarray) -> None:
        k = int(np.argmax(probabilities))
        msg = self._msg_class()
        msg.header = frame.header
        msg.trial_id = frame.trial_id
        msg.sample_index = frame.sample_index
        msg.elapsed = frame.elapsed
        msg.class_names = self.class_names
        msg.probabilities = probabilities.astype(np.float32).tolist()
        msg.predicted_class = k
        msg.predicted_name = self.class_names[k]
        msg.confidence = float(probabilities[k])
        msg.context_samples = len(self.live)
        self._pub.publish(msg)
        self.published += 1

    def _error(self, frame, text: str) -> None:
        self.health.error(f"trial {frame.trial_id} sample {frame.sample_index}: {text}")


def main(args: Sequence[str] | None = None) -> int:
    """Console entry point: ``propanom-classify --ros-args -p model_file:=PATH``."""
    return rosnode.spin(ClassifierNode, args)
