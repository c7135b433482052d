"""The detector node in a single-process executor, on a detector fitted to synthetic data."""

from __future__ import annotations

import math

import numpy as np
import pytest
from rclpy.parameter import Parameter

from propanom_detect import MDistanceDetector
from propanom_sim import catalog, interfaces, rosnode

pytestmark = pytest.mark.ros

N_SAMPLES = 160
CHANNELS = catalog.CHANNELS


@pytest.fixture(scope="module")
def detector_file(tmp_path_factory):
    rng = np.random.default_rng(3)
    base = np.sin(np.linspace(0, 6, N_SAMPLES))[None, :, None]
    nominal = base + 0.1 * rng.normal(size=(40, N_SAMPLES, len(CHANNELS)))
    det = MDistanceDetector(windows=(1, 10, 20), strides=(1, 1, 2)).fit(nominal, CHANNELS)
    path = tmp_path_factory.mktemp("det") / "detector.npz"
    det.save(path)
    return path, det, base


def _frame(trial_id: str, i: int, values, channels=CHANNELS):
    msg = interfaces.SENSORS.msg_class()()
    msg.header.stamp.sec = 1000 + i
    msg.trial_id = trial_id
    msg.sample_index = i
    msg.elapsed = i * 0.5
    msg.channel_names = list(channels)
    msg.values = [float(v) for v in values]
    return msg


def _info(trial_id: str, n: int):
    msg = interfaces.TRIAL.msg_class()()
    msg.trial_id = trial_id
    msg.n_samples = n
    msg.sample_period = 0.5
    msg.channel_names = list(CHANNELS)
    return msg


def _graph(ros_context, executor, path):
    from rclpy.node import Node

    from propanom_detect.node import DetectorNode

    det_node = DetectorNode(
        context=ros_context, parameter_overrides=[Parameter("detector_file", value=str(path))]
    )
    probe = Node("probe", context=ros_context)
    got = {"final": [], "provisional": [], "diag": []}
    for key, topic in (
        ("final", interfaces.DETECTION),
        ("provisional", interfaces.DETECTION_PROVISIONAL),
    ):
        probe.create_subscription(
            topic.msg_class(), topic.name, got[key].append, topic.qos.to_rclpy()
        )
    from diagnostic_msgs.msg import DiagnosticArray

    probe.create_subscription(
        DiagnosticArray,
        interfaces.DIAGNOSTICS.name,
        lambda m: got["diag"].extend(m.status),
        interfaces.DIAGNOSTICS.qos.to_rclpy(),
    )
    pubs = {
        t.name: probe.create_publisher(t.msg_class(), t.name, t.qos.to_rclpy())
        for t in (interfaces.SENSORS, interfaces.TRIAL)
    }
    executor.add_node(det_node)
    executor.add_node(probe)
    return det_node, pubs, got


def test_one_final_per_sample_equal_to_batch(ros_context, executor, spin_until, detector_file):
    path, det, base = detector_file
    x = base[0] + 0.1 * np.random.default_rng(9).normal(size=(N_SAMPLES, len(CHANNELS)))
    x[80:90, 2] += 1.5  # an anomaly on one channel
    _node, pubs, got = _graph(ros_context, executor, path)
    spin_until(lambda: pubs[interfaces.SENSORS.name].get_subscription_count() >= 1, what="match")
    pubs[interfaces.TRIAL.name].publish(_info("t1", N_SAMPLES))
    executor.spin_once(timeout_sec=0.1)
    for i in range(N_SAMPLES):
        pubs[interfaces.SENSORS.name].publish(_frame("t1", i, x[i]))
        executor.spin_once(timeout_sec=0.01)
    spin_until(lambda: len(got["final"]) >= N_SAMPLES, timeout=20, what=f"{N_SAMPLES} finals")
    executor.spin_once(timeout_sec=0.05)
    finals = got["final"]
    assert [m.sample_index for m in finals] == list(range(N_SAMPLES))
    assert all(m.final and m.trial_id == "t1" for m in finals)
    batch = det.fractions(x[None])
    np.testing.assert_array_equal([m.overall for m in finals], batch.overall[0])
    np.testing.assert_array_equal(
        np.array([m.forward_backward for m in finals]).T, batch.forward_backward[0]
    )
    assert any(m.anomalous for m in finals[80:90]) and finals[80].header.stamp.sec == 1080
    assert len(got["provisional"]) == N_SAMPLES and not any(m.final for m in got["provisional"])


def test_a_run_without_trial_info_still_gets_every_final(
    ros_context, executor, spin_until, detector_file
):
    """TrialInfo is another topic and may come late: the fitted horizon ends the run."""
    path, det, base = detector_file
    x = base[0] + 0.1 * np.random.default_rng(4).normal(size=(N_SAMPLES, len(CHANNELS)))
    _node, pubs, got = _graph(ros_context, executor, path)
    spin_until(lambda: pubs[interfaces.SENSORS.name].get_subscription_count() >= 1, what="match")
    for i in range(N_SAMPLES):
        pubs[interfaces.SENSORS.name].publish(_frame("no-info", i, x[i]))
        executor.spin_once(timeout_sec=0.01)
    spin_until(lambda: len(got["final"]) >= N_SAMPLES, timeout=20, what=f"{N_SAMPLES} finals")
    assert [m.sample_index for m in got["final"]] == list(range(N_SAMPLES))
    np.testing.assert_array_equal(
        [m.overall for m in got["final"]], det.fractions(x[None]).overall[0]
    )


def test_bad_input_gives_error_diagnostic_and_node_keeps_running(
    ros_context, executor, spin_until, detector_file
):
    path, _det, base = detector_file
    x = base[0] + 0.1 * np.random.default_rng(10).normal(size=(N_SAMPLES, len(CHANNELS)))
    node, pubs, got = _graph(ros_context, executor, path)
    spin_until(lambda: pubs[interfaces.SENSORS.name].get_subscription_count() >= 1, what="match")
    pubs[interfaces.TRIAL.name].publish(_info("t2", N_SAMPLES))
    sensors = pubs[interfaces.SENSORS.name]
    for i in range(N_SAMPLES):
        values = x[i].copy()
        if i == 30:
            values[1] = math.nan
        if i == 50:
            sensors.publish(_frame("t2", i, values[:-1], CHANNELS[:-1]))  # missing channel
        elif i == 70:
            continue  # a gap
        else:
            sensors.publish(_frame("t2", i, values))
        if i == 100:
            sensors.publish(_frame("t2", 99, values))  # a repeated sample
        executor.spin_once(timeout_sec=0.01)
    spin_until(lambda: len(got["final"]) >= N_SAMPLES, timeout=20, what=f"{N_SAMPLES} finals")
    errors = [s.message for s in got["diag"] if s.level == bytes([rosnode.ERROR])]
    for needle in ("sample 30", "sample 50", "sample 71", "sample 99"):
        assert any(needle in e for e in errors), f"no ERROR diagnostic for {needle}: {errors}"
    finals = got["final"]
    assert [m.sample_index for m in finals] == list(range(N_SAMPLES))
    assert math.isnan(finals[30].overall) and math.isnan(finals[70].overall)
    assert not math.isnan(finals[N_SAMPLES - 1].overall), "the node must recover after bad samples"
    assert node.context.ok()


def test_missing_detector_file_is_an_error_diagnostic(ros_context, executor, spin_until, tmp_path):
    node, _pubs, got = _graph(ros_context, executor, tmp_path / "absent.npz")
    assert node.stream is None
    spin_until(
        lambda: any("no detector loaded" in s.message for s in got["diag"]),
        what="an ERROR diagnostic about the detector file",
    )


def test_stalled_input_raises_a_warning(ros_context, executor, spin_until, detector_file):
    path, _det, base = detector_file
    node, pubs, got = _graph(ros_context, executor, path)
    node.health.stall_periods = 2
    spin_until(lambda: pubs[interfaces.SENSORS.name].get_subscription_count() >= 1, what="match")
    info = _info("t3", N_SAMPLES)
    info.sample_period = 0.2
    pubs[interfaces.TRIAL.name].publish(info)
    for i in range(5):
        pubs[interfaces.SENSORS.name].publish(_frame("t3", i, base[0, i].repeat(len(CHANNELS))))
        executor.spin_once(timeout_sec=0.02)
    spin_until(
        lambda: any(
            s.level == bytes([rosnode.WARN]) and "stalled" in s.message for s in got["diag"]
        ),
        timeout=5,
        what="a WARN diagnostic about the stalled input",
    )
