"""propanom-classify: live LSTM class probabilities.

With ``monitor_card`` the node is a card's classifier: it runs the card's LSTM on
/propanom/inputs, the inputs the card's detector node conditioned (sensors and valve
features), one ClassProbabilities per sample (:class:`propanom_classify.live.LiveClassifier`:
the training scheme's window, restarted at the sample after a gap, which it reports). With
``model_file`` it is the paper's classifier alone, on the sensor frames, as follows.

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
sample is reported and ignored. Those checks are
:class:`propanom_classify.framestream.FrameClassifier`'s (plain Python, tested without ROS);
the node hands it each frame and publishes what it returns. Without a model that loads, the
node stays in ERROR saying why; setting ``model_file`` at run time loads one.
"""

from __future__ import annotations

import time
from collections.abc import Sequence

import numpy as np

from propanom_classify.framestream import FrameClassifier, check_context
from propanom_sim import catalog
from propanom_sim.ros import interfaces, rosnode


class ClassifierNode(rosnode.SensorNode):
    """Thin adapter from SensorFrame to ClassProbabilities around a FrameClassifier."""

    cost_key = "latency"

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
        self.core: FrameClassifier | None = None
        #: The monitor card's classifier (``monitor_card``) and its stream of the run.
        self.card_model = None
        self.card_live = None
        self._next = 0
        self._inputs_subscribed = self._started = False
        topic = interfaces.CLASSIFICATION
        self._msg_class = topic.msg_class()
        self._pub = self.create_publisher(self._msg_class, topic.name, topic.qos.to_rclpy())
        self.file_parameter(
            "model_file",
            "model file written by propanom-train",
            "model",
            self._load_model,
            self._install_model,
            optional=True,
        )
        self.file_parameter(
            "monitor_card",
            "monitor card: run its classifier on /propanom/inputs (its detector node's) "
            "instead of model_file on the sensor frames",
            "monitor",
            self._load_card,
            self._install_card,
            ready="waiting for the monitor's inputs",
            optional=True,
        )
        self.require_file("model", ("model_file", "monitor_card"))
        # A card's classifier reads the conditioned inputs, a model file the sensor frames.
        self.subscribe_inputs(sensors=self.card_model is None)
        self._started = True
        if self.card_model is not None:
            self._subscribe_card_inputs()

    def _subscribe_card_inputs(self) -> None:
        if not self._inputs_subscribed:
            self.subscribe(interfaces.INPUTS, self._on_inputs)
            self._inputs_subscribed = True

    @property
    def model(self):
        return self.core.model if self.core is not None else None

    @property
    def live(self):
        """The model's live stream of the run under way (None without a model)."""
        return self.core.live if self.core is not None else None

    def _load_model(self, path: str) -> FrameClassifier:
        import torch

        from propanom_classify.modelfile import load_model

        check_context(self.context_mode)
        torch.set_num_threads(self.threads)
        return FrameClassifier(load_model(path, device=self.device), self.context_mode)

    def _install_model(self, core: FrameClassifier) -> dict:
        self.core = core
        self.card_model = None
        self.health.input_name = "sensor frame"
        self.trial_id = None  # the next frame starts a run with this model
        return {"device": self.device, "threads": self.threads}

    def _load_card(self, path: str):
        import torch

        from propanom_classify.monitor import load_card_classifier

        torch.set_num_threads(self.threads)
        try:
            return load_card_classifier(path, device=self.device)
        except (KeyError, TypeError) as exc:  # JSON, but not a card
            raise ValueError(f"{path}: not a monitor card ({type(exc).__name__}: {exc})") from None

    def _install_card(self, model) -> dict:
        self.card_model = model
        self.health.input_name = "monitor input"
        self.trial_id = None  # the next sample starts a run with this model
        if self._started:  # set at run time
            self._subscribe_card_inputs()
        return {"device": self.device, "threads": self.threads, "inputs": len(model.inputs)}

    def exit_counts(self) -> str:
        if self.card_model is None:
            return super().exit_counts()
        return f"{self.frames_received} monitor inputs received, {self.published} published"

    def _on_inputs(self, msg) -> None:
        """One sample's conditioned inputs (a monitor card's detector node): probabilities."""
        from propanom_classify.live import LiveClassifier
        from propanom_classify.monitor import ALL_INPUTS

        self.frames_received += 1
        self.health.frame()
        if not self.loaded or self.card_model is None:
            return
        start = time.perf_counter()
        i = int(msg.sample_index)
        if msg.trial_id != self.trial_id:
            self.start_run(msg.trial_id, int(msg.sample_index))
            n = self.expected.get(msg.trial_id, catalog.N_SAMPLES)
            self.card_live = LiveClassifier(self.card_model, n)
            self._next = i
        if i < self._next:
            raise ValueError("repeated or out-of-order sample; ignored")
        if tuple(msg.input_names) != ALL_INPUTS:
            raise ValueError(f"inputs {list(msg.input_names)} are not monitor.ALL_INPUTS")
        x = np.asarray(msg.values, dtype=np.float64)
        if x.shape != (len(ALL_INPUTS),) or not np.isfinite(x).all():
            raise ValueError(f"inputs must be {len(ALL_INPUTS)} finite values")
        if i > self._next:
            self.bad_input(msg, f"gap: samples {self._next}..{i - 1} missing; the window restarts")
        self._next = i + 1
        self._publish(msg, self.card_live.push(i, x))
        if self.sample_done(msg.trial_id, i):
            self.end_run()
        self.record_cost(time.perf_counter() - start)

    def on_frame(self, frame) -> None:
        if self.card_model is not None:  # the card's classifier reads /propanom/inputs
            return
        if frame.trial_id != self.trial_id:
            self.start_run(frame.trial_id, int(frame.sample_index))
        probabilities = self.core.push(
            frame.trial_id,
            frame.sample_index,
            frame.channel_names,
            frame.values,
            self.expected.get(frame.trial_id),
            warn=lambda text: self.bad_input(frame, text),
        )
        self._publish(frame, probabilities)
        if self.sample_done(frame.trial_id, frame.sample_index):
            self.end_run()

    def _publish(self, frame, probabilities: np.ndarray) -> None:
        card = self.card_model is not None
        names = list(catalog.CLASSES) if card else self.core.class_names
        k = int(np.argmax(probabilities))
        msg = self._msg_class()
        msg.header = frame.header
        msg.trial_id = frame.trial_id
        msg.sample_index = frame.sample_index
        msg.elapsed = frame.elapsed
        msg.class_names = names
        msg.probabilities = probabilities.astype(np.float32).tolist()
        msg.predicted_class = k
        msg.predicted_name = names[k]
        msg.confidence = float(probabilities[k])
        msg.context_samples = (self.card_live if card else self.core).context_samples
        self._pub.publish(msg)
        self.published += 1


def main(args: Sequence[str] | None = None) -> int:
    """Console entry point: ``propanom-classify --ros-args -p model_file:=PATH``."""
    return rosnode.spin(ClassifierNode, args)
