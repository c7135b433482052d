"""The detector node in a single-process executor, on a detector fitted to synthetic data."""

from __future__ import annotations

import math
import time

import numpy as np
import pytest
from rclpy.parameter import Parameter

from propanom_detect import MDistanceDetector
from propanom_sim import catalog
from propanom_sim.ros import interfaces, rosnode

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
    """The node (``path`` None: no detector_file given) and a probe with its publishers."""
    from rclpy.node import Node

    from propanom_detect.node import DetectorNode

    overrides = [] if path is None else [Parameter("detector_file", value=str(path))]
    det_node = DetectorNode(context=ros_context, parameter_overrides=overrides)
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


def test_bad_input_gives_a_warning_and_node_keeps_running(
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
    warnings = [s.message for s in got["diag"] if s.level == bytes([rosnode.WARN])]
    for needle in ("sample 30", "sample 50", "sample 71", "sample 99"):
        assert any(needle in e for e in warnings), f"no WARN diagnostic for {needle}: {warnings}"
    # Four bad inputs, and at the run's end the count of its samples it never processed
    # (the gap at 70; issue 23 item 3).
    assert any(f"trial t2: 1 of {N_SAMPLES} sample(s) not processed" in e for e in warnings)
    assert node.health.errors == 5
    assert {kv.key: kv.value for kv in got["diag"][-1].values}["errors"] == "5"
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


def _spin_for(executor, seconds: float) -> None:
    end = time.monotonic() + seconds
    while time.monotonic() < end:
        executor.spin_once(timeout_sec=0.05)


@pytest.mark.parametrize("how", ["unset", "not-a-detector"])
def test_without_a_detector_the_node_stays_in_error_until_one_is_set(
    ros_context, executor, spin_until, detector_file, tmp_path, how
):
    """Issue 12: a node that cannot work must not turn OK on its own, and says why."""
    path, _det, base = detector_file
    bad = None
    if how == "not-a-detector":
        bad = tmp_path / "notes.npz"
        bad.write_text("not a detector")
    node, pubs, got = _graph(ros_context, executor, bad)
    spin_until(lambda: pubs[interfaces.SENSORS.name].get_subscription_count() >= 1, what="match")
    pubs[interfaces.SENSORS.name].publish(_frame("e1", 0, base[0, 0].repeat(len(CHANNELS))))
    _spin_for(executor, 3.0)  # longer than the 2 s a bad input is held
    assert len(got["diag"]) >= 2, "the status is published once a second"
    assert {s.level for s in got["diag"]} == {bytes([rosnode.ERROR])}, got["diag"]
    why = "is not set" if how == "unset" else "notes.npz"
    assert all("no detector loaded" in s.message and why in s.message for s in got["diag"])
    assert node.frames_received == 1 and not got["final"]

    refused = node.set_parameters([Parameter("detector_file", value=str(tmp_path / "none"))])
    assert not refused[0].successful and "none" in refused[0].reason
    assert node.diagnostics.level == rosnode.ERROR and node.stream is None

    assert node.set_parameters([Parameter("detector_file", value=str(path))])[0].successful
    spin_until(
        lambda: got["diag"][-1].level == bytes([rosnode.OK]), what="an OK status once loaded"
    )
    pubs[interfaces.TRIAL.name].publish(_info("e2", N_SAMPLES))
    executor.spin_once(timeout_sec=0.1)
    for i in range(N_SAMPLES):
        pubs[interfaces.SENSORS.name].publish(_frame("e2", i, base[0, i].repeat(len(CHANNELS))))
        executor.spin_once(timeout_sec=0.01)
    spin_until(lambda: len(got["final"]) >= N_SAMPLES, timeout=20, what=f"{N_SAMPLES} finals")
    assert [m.sample_index for m in got["final"]] == list(range(N_SAMPLES))
