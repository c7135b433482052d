"""propanom-detect: live Mahalanobis-distance detection fractions.

Subscribes the sensor frames and trial info; publishes on /propanom/detection/provisional at
once (backward windows only) and on /propanom/detection the final F_FB / F_ovr of each sample
when its forward windows are complete. A new trial id resets the stream; the last sample of a
trial (TrialInfo gives the count) flushes the remaining finals, so every sample gets exactly
one final message. Bad input (NaN, missing or renamed channels, gaps, repeated samples,
samples past the fitted horizon) is reported on /diagnostics and never stops the node.
"""

from __future__ import annotations

import time
from collections.abc import Sequence

import numpy as np
from rclpy.node import Node

from propanom_detect import MDistanceDetector, errors
from propanom_detect.stream import StreamFractions
from propanom_sim import interfaces, rosnode


class DetectorNode(Node):
    """Thin adapter from SensorFrame to DetectionFractions around a DetectionStream."""

    def __init__(self, **kwargs) -> None:
        super().__init__("propanom_detector", **kwargs)
        self.detector_file = rosnode.declare(
            self,
            "detector_file",
            "",
            rosnode.str_param("detector file written by propanom-fit-detector", read_only=True),
        )
        self.publish_provisional = rosnode.declare(
            self,
            "publish_provisional",
            True,
            rosnode.bool_param("publish backward-window fractions at once"),
        )
        self.stall_periods = rosnode.declare(
            self,
            "stall_periods",
            10,
            rosnode.int_param(
                "WARN after this many sample periods without a sensor frame", 1, 10**6
            ),
        )
        self.diagnostics = rosnode.Diagnostics(self, "detector")
        self.detector: MDistanceDetector | None = None
        self.stream = None
        try:
            if not self.detector_file:
                raise errors.DetectorFileError("parameter detector_file is not set")
            self.detector = MDistanceDetector.load(self.detector_file)
            self.stream = self.detector.stream()
        except (OSError, ValueError) as exc:
            self.diagnostics.update(rosnode.ERROR, f"no detector loaded: {exc}")

        self._pub_final = self._publisher(interfaces.DETECTION)
        self._pub_provisional = self._publisher(interfaces.DETECTION_PROVISIONAL)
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
        self._msg_class = interfaces.DETECTION.msg_class()
        self._trial_id: str | None = None
        self._expected: dict[str, int] = {}
        n = self.detector.n_samples if self.detector is not None else 0
        self._stamp = np.zeros(n, dtype=np.int64)
        self._elapsed = np.zeros(n)
        self.frames_received = 0
        self.finals_published = 0
        self._cost_s: list[float] = []
        self.health = rosnode.InputMonitor(self, self.diagnostics, self.stall_periods)
        if self.detector is not None:
            self.diagnostics.update(
                rosnode.OK,
                "waiting for sensor frames",
                detector_file=self.detector_file,
                windows=list(self.detector.windows),
                horizon=self.detector.n_samples,
            )

    def _publisher(self, topic: interfaces.Topic):
        return self.create_publisher(topic.msg_class(), topic.name, topic.qos.to_rclpy())

    def exit_counts(self) -> str:
        """Frames received and finals published (logged when the node exits)."""
        return f"{self.frames_received} sensor frames received, {self.finals_published} finals"

    # -- callbacks ------------------------------------------------------------------------
    def _on_trial(self, info) -> None:
        self._expected[info.trial_id] = int(info.n_samples)
        if info.sample_period > 0:
            self.health.period = float(info.sample_period)

    def _on_sensors(self, frame) -> None:
        self.frames_received += 1
        self.health.frame()
        if self.stream is None:
            return
        start = time.perf_counter()
        if frame.trial_id != self._trial_id:
            self._finish_trial()
            self.stream.reset()
            self._trial_id = frame.trial_id
            self.health.active = True
        i = int(frame.sample_index)
        if 0 <= i < len(self._stamp):
            self._stamp[i] = frame.header.stamp.sec * 1_000_000_000 + frame.header.stamp.nanosec
            self._elapsed[i] = frame.elapsed
        try:
            provisional, finals = self.stream.push(i, frame.values, frame.channel_names)
        except (errors.BadSampleError, errors.SampleGapError) as exc:
            self._report(exc, frame)
            provisional, finals = exc.result
        except errors.StreamInputError as exc:  # horizon, order, closed: sample dropped
            self._report(exc, frame)
            return
        if self.publish_provisional:
            self._publish(self._pub_provisional, provisional, final=False)
        self._publish(self._pub_final, finals, final=True)
        if i == self._expected.get(frame.trial_id, -1) - 1:
            self._finish_trial()
        self._cost_s.append(time.perf_counter() - start)
        if len(self._cost_s) >= 200:
            cost = np.array(self._cost_s) * 1e6
            self.diagnostics.set_values(
                cost_mean_us=f"{cost.mean():.0f}",
                cost_p99_us=f"{np.percentile(cost, 99):.0f}",
                frames_received=self.frames_received,
                finals_published=self.finals_published,
                trial_id=self._trial_id,
            )
            self._cost_s.clear()

    def _finish_trial(self) -> None:
        """Flush the finals of a trial that ended (or was replaced by a new trial id)."""
        if self._trial_id is None or self.stream is None:
            return
        self._publish(self._pub_final, self.stream.flush(), final=True)
        self.diagnostics.set_values(
            last_trial=self._trial_id, finals_published=self.finals_published
        )
        self._trial_id = None
        self.health.active = False

    def _report(self, exc: Exception, frame) -> None:
        self.health.error(f"trial {frame.trial_id} sample {frame.sample_index}: {exc}")

    # -- output ---------------------------------------------------------------------------
    def _publish(self, pub, fractions: StreamFractions, *, final: bool) -> None:
        det = self.detector
        assert det is not None
        windows = [int(w) for w in det.windows]
        strides = [int(s) for s in det.strides]
        for k, i in enumerate(fractions.sample_index):
            msg = self._msg_class()
            stamp = int(self._stamp[i])
            msg.header.stamp.sec, msg.header.stamp.nanosec = divmod(stamp, 1_000_000_000)
            msg.trial_id = self._trial_id or ""
            msg.sample_index = int(i)
            msg.elapsed = float(self._elapsed[i])
            msg.overall = float(fractions.overall[k])
            msg.anomalous = bool(fractions.overall[k] > 1.0)
            msg.window_sizes = windows
            msg.window_strides = strides
            msg.forward_backward = fractions.per_window[k].tolist()
            msg.channel_names = list(det.channels)
            msg.per_channel = fractions.per_channel[k].tolist()
            msg.final = final
            pub.publish(msg)
            if final:
                self.finals_published += 1


def main(args: Sequence[str] | None = None) -> int:
    """Console entry point: ``propanom-detect --ros-args -p detector_file:=PATH``."""
    return rosnode.spin(DetectorNode, args)
