"""propanom-detect: live Mahalanobis-distance detection fractions.

Subscribes the sensor frames and trial info; publishes on /propanom/detection/provisional at
once (backward windows only) and on /propanom/detection the final F_FB / F_ovr of each sample
when its forward windows are complete. A new trial id resets the stream; the last sample of a
trial (TrialInfo gives the count) flushes the remaining finals, so every sample gets exactly
one final message. Bad input (NaN, missing or renamed channels, gaps, repeated samples,
samples past the fitted horizon, a frame of a trial that already ended) is counted and reported
on /diagnostics (WARN, ``last_error``) and never stops the node. Without a detector that loads,
the node stays in ERROR saying why; setting ``detector_file`` at run time loads one.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from propanom_detect import MDistanceDetector, errors
from propanom_detect.stream import StreamFractions
from propanom_sim.ros import interfaces, rosnode


class DetectorNode(rosnode.SensorNode):
    """Thin adapter from SensorFrame to DetectionFractions around a DetectionStream."""

    cost_unit = "us"
    cost_statistics = ("mean", "p99")
    published_name = "finals"
    published_key = "finals_published"
    #: Whether ``detector_file`` may stay unset (a subclass loads another file instead).
    detector_optional = False

    def __init__(self, **kwargs) -> None:
        super().__init__("propanom_detector", "detector", **kwargs)
        self.publish_provisional = rosnode.declare(
            self,
            "publish_provisional",
            True,
            rosnode.bool_param("publish backward-window fractions at once"),
        )
        self.detector: MDistanceDetector | None = None
        self.stream = None
        self._msg_class = interfaces.DETECTION.msg_class()
        self._pub_final = self._publisher(interfaces.DETECTION)
        self._pub_provisional = self._publisher(interfaces.DETECTION_PROVISIONAL)
        self._ended: str | None = None  # the trial whose last sample flushed the stream
        self._stamp = np.zeros(0, dtype=np.int64)
        self._elapsed = np.zeros(0)
        self.file_parameter(
            "detector_file",
            "detector file written by propanom-fit-detector",
            "detector",
            MDistanceDetector.load,
            self._install_detector,
            optional=self.detector_optional,
        )
        self.subscribe_inputs()

    def _install_detector(self, detector: MDistanceDetector) -> dict:
        self._finish_trial()  # a run under way ends with the detector it started with
        self.detector, self.stream = detector, detector.stream()
        self._stamp = np.zeros(detector.n_samples, dtype=np.int64)
        self._elapsed = np.zeros(detector.n_samples)
        return {"windows": list(detector.windows), "horizon": detector.n_samples}

    def _publisher(self, topic: interfaces.Topic):
        return self.create_publisher(topic.msg_class(), topic.name, topic.qos.to_rclpy())

    # -- callbacks ------------------------------------------------------------------------
    def on_frame(self, frame) -> None:
        if frame.trial_id != self.trial_id:
            if frame.trial_id == self._ended and frame.sample_index > 0:  # 0: a run anew
                raise ValueError("its trial ended (all finals published); sample ignored")
            self._finish_trial()
            self.stream.reset()
            self.start_run(frame.trial_id, int(frame.sample_index))
            self._ended = None
        i = int(frame.sample_index)
        if 0 <= i < len(self._stamp):
            self._stamp[i] = frame.header.stamp.sec * 1_000_000_000 + frame.header.stamp.nanosec
            self._elapsed[i] = frame.elapsed
        try:
            provisional, finals = self.stream.push(i, frame.values, frame.channel_names)
        except (errors.BadSampleError, errors.SampleGapError) as exc:  # recorded; results
            self.bad_input(frame, str(exc))
            provisional, finals = exc.result
        if self.publish_provisional:
            self._publish(self._pub_provisional, provisional, final=False)
        self._publish(self._pub_final, finals, final=True)
        if self.sample_done(frame.trial_id, i):
            self._finish_trial()
            self._ended = frame.trial_id

    def _finish_trial(self) -> None:
        """Flush the finals of a trial that ended (or was replaced by a new trial id)."""
        if self.trial_id is None or self.stream is None:
            return
        self._publish(self._pub_final, self.stream.flush(), final=True)
        self.diagnostics.set_values(last_trial=self.trial_id, finals_published=self.published)
        self.trial_id = None
        self.end_run()

    # -- output ---------------------------------------------------------------------------
    def _publish(self, pub, fractions: StreamFractions, *, final: bool) -> None:
        for k in range(len(fractions.sample_index)):
            pub.publish(self._message(fractions, k, final=final))
            if final:
                self.published += 1

    def _message(self, fractions: StreamFractions, k: int, *, final: bool):
        """The DetectionFractions of row ``k`` of ``fractions`` (no monitor evidence: NaN)."""
        det = self.detector
        assert det is not None
        i = int(fractions.sample_index[k])
        msg = self._msg_class()
        stamp = int(self._stamp[i])
        msg.header.stamp.sec, msg.header.stamp.nanosec = divmod(stamp, 1_000_000_000)
        msg.trial_id = self.trial_id or ""
        msg.sample_index = i
        msg.elapsed = float(self._elapsed[i])
        msg.overall = float(fractions.overall[k])
        msg.anomalous = bool(fractions.overall[k] > 1.0)
        msg.window_sizes = [int(w) for w in det.windows]
        msg.window_strides = [int(s) for s in det.strides]
        msg.forward_backward = fractions.per_window[k].tolist()
        msg.channel_names = list(det.channels)
        msg.per_channel = fractions.per_channel[k].tolist()
        msg.alarm_fraction = msg.alarm_threshold = msg.band_fraction = float("nan")
        msg.final = final
        return msg


def main(args: Sequence[str] | None = None) -> int:
    """Console entry point: ``propanom-detect --ros-args -p detector_file:=PATH``."""
    return rosnode.spin(DetectorNode, args)
