"""propanom-classify: live LSTM class probabilities.

Subscribes the sensor frames and trial info and publishes ClassProbabilities for every sample.
``context`` chooses how the model sees the past:

- ``window`` (default): the training scheme exactly. Each sample is predicted by the window in
  which it lies in the last 50 of 100 positions (51-100 samples of context), computed
  incrementally (:class:`propanom_classify.model.WindowStream`), so the live output equals
  ``predict_proba`` as evaluated on the test split.
- ``last-100``: the model over the last 100 samples (fewer at the start of a run) for every
  sample, as the issue first described; about 4 times the cost.

A new trial id resets the stream. A NaN value (or one past float32, the model's precision),
a gap in sample indices or a channel list the model was not trained on is counted and reported
on /diagnostics (WARN, ``last_error``) and gives no probabilities for that sample (no made-up
values); after a gap or a bad sample the stream restarts at the next good sample, and the
published ``context_samples`` says how much history the model saw. A repeated or out-of-order
sample is reported and ignored. Without a model that loads, the node stays in ERROR saying
why; setting ``model_file`` at run time loads one.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from propanom_sim import catalog, interfaces, rosnode


class ClassifierNode(rosnode.SensorNode):
    """Thin adapter from SensorFrame to ClassProbabilities around the model's live streams."""

    def __init__(self, **kwargs) -> None:
        super().__init__("propanom_classifier", "classifier", **kwargs)
        self.device = rosnode.declare(
            self, "device", "cpu", rosnode.str_param("torch device: cpu or cuda", read_only=True)
        )
        self.threads = rosnode.declare(
            self,
            "threads",
            1,
            rosnode.int_param(
                "torch CPU threads (1 keeps per-sample latency steady)", 1, 256, read_only=True
            ),
        )
        self.context_mode = rosnode.declare(
            self,
            "context",
            "window",
            rosnode.str_param("window (the training scheme) or last-100", read_only=True),
        )
        self.live = None
        self.model = None
        self.channels: tuple[str, ...] = ()
        self._order = rosnode.ChannelOrder(())
        topic = interfaces.CLASSIFICATION
        self._msg_class = topic.msg_class()
        self._pub = self.create_publisher(self._msg_class, topic.name, topic.qos.to_rclpy())
        self._trial_id: str | None = None
        self._next_index = 0
        self._broken = False
        self.published = 0
        self.file_parameter(
            "model_file", "model file written by propanom-train", "model", self._load_model
        )
        self.subscribe_inputs()

    def _load_model(self, path: str) -> dict:
        import torch

        from propanom_classify.modelfile import load_model

        if self.context_mode not in ("window", "last-100"):
            raise ValueError(f"context must be window or last-100, got {self.context_mode!r}")
        torch.set_num_threads(self.threads)
        model = load_model(path, device=self.device)
        self.model = model
        self.channels = tuple(model.header.get("channels", catalog.CHANNELS))
        self._order = rosnode.ChannelOrder(self.channels)
        self.class_names = list(model.header.get("classes", catalog.CLASSES))
        self.live = self._new_stream(catalog.N_SAMPLES, 0)
        self._trial_id = None  # the next frame starts a run with this model
        return {"device": self.device, "threads": self.threads}

    def _new_stream(self, n_samples: int, offset: int):
        if self.context_mode == "last-100":
            return self.model.live()
        return self.model.window_stream(n_samples, offset)

    def _restart(self, offset: int) -> None:
        """A fresh stream whose first sample is ``offset`` (new trial, gap or bad sample)."""
        n = self.expected.get(self._trial_id, catalog.N_SAMPLES)
        self.live = self._new_stream(max(n, offset + 1), offset)

    def exit_counts(self) -> str:
        """Frames received and probabilities published (logged when the node exits)."""
        return f"{self.frames_received} sensor frames received, {self.published} published"

    def on_frame(self, frame) -> None:
        i = int(frame.sample_index)
        if frame.trial_id != self._trial_id:
            self._trial_id, self._next_index, self._broken = frame.trial_id, i, True
            self.health.active = True
        elif i < self._next_index:
            raise ValueError(
                f"repeated or out-of-order sample (next expected {self._next_index}); ignored"
            )
        elif i > self._next_index:
            self.bad_input(
                frame, f"gap: expected sample {self._next_index}, the window restarts here"
            )
            self._broken = True
        self._next_index = i + 1
        # Until this sample is in, the stream is behind: a refusal below restarts it later.
        restart, self._broken = self._broken, True
        order = self._order(frame.channel_names)
        values = np.asarray(frame.values, dtype=np.float64)
        if len(values) != len(order):
            raise ValueError(f"{len(values)} values for {len(order)} channels; no probabilities")
        with np.errstate(over="ignore"):
            sample = values[order].astype(np.float32)  # what the model computes in
        if not np.isfinite(sample).all():
            raise ValueError(
                f"non-finite values (as float32) in {self._bad_channels(sample)};"
                " no probabilities, the window restarts"
            )
        if restart:
            self._restart(i)
        probabilities = self.live.push(sample, i)
        self._broken = False
        self._publish(frame, probabilities)
        if i == self.expected.get(frame.trial_id, -1) - 1:
            self.health.active = False  # the run is over: silence is not a stall

    def _bad_channels(self, sample: np.ndarray) -> list[str]:
        return [c for c, v in zip(self.channels, sample, strict=True) if not np.isfinite(v)]

    def cost_values(self, cost_s: np.ndarray) -> dict:
        lat = cost_s * 1e3
        return {
            "latency_p50_ms": f"{np.percentile(lat, 50):.2f}",
            "latency_p99_ms": f"{np.percentile(lat, 99):.2f}",
            "frames_received": self.frames_received,
            "published": self.published,
            "trial_id": self._trial_id,
        }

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


def main(args: Sequence[str] | None = None) -> int:
    """Console entry point: ``propanom-classify --ros-args -p model_file:=PATH``."""
    return rosnode.spin(ClassifierNode, args)
