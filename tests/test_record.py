"""propanom-record: what it writes, how it survives SIGINT/SIGKILL, and propanom-bag-recover."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time

import numpy as np
import pytest
from rclpy.parameter import Parameter

from propanom_sim import catalog, sample_settings, simulate
from propanom_sim.bag import bags, bagwriter
from propanom_sim.ros import interfaces

pytestmark = pytest.mark.ros


def test_recorded_trial_reads_back_exactly(ros_context, executor, spin_until, tmp_path):
    from mcap.reader import make_reader
    from mcap_ros2.decoder import DecoderFactory

    from propanom_sim.ros.record import RecorderNode
    from propanom_sim.ros.sim_node import SimNode

    sim = SimNode(
        context=ros_context,
        parameter_overrides=[
            Parameter("anomaly_class", value=14),
            Parameter("seed", value=3),
            Parameter("real_time_factor", value=0.0),
            Parameter("wait_for_subscribers", value=1),
        ],
    )
    executor.add_node(sim)
    writer = bagwriter.BagWriter(tmp_path / "rec", compression="zstd", split_size_bytes=400_000)
    recorder = RecorderNode(writer, context=ros_context)
    executor.add_node(recorder)
    n = catalog.N_SAMPLES
    spin_until(lambda: sim.done, timeout=60, what="the trial to be published")
    per_sample = (interfaces.SENSORS, interfaces.VALVES, interfaces.TRUTH)
    spin_until(
        lambda: all(
            t.name in writer.topics and writer.topics[t.name].count == n for t in per_sample
        ),
        timeout=30,
        what="every per-sample message recorded",
    )
    writer.close()
    assert len(writer.files) > 1, "the size limit splits the bag into several files"

    (run,) = bags.read_runs(tmp_path / "rec")
    trial = simulate(sample_settings(class_id=14, seed=3))
    np.testing.assert_array_equal(run.sensors, trial.sensors)
    np.testing.assert_array_equal(run.labels, trial.labels)
    np.testing.assert_array_equal(run.valve_position, trial.valve_position)

    values = []
    for path in sorted((tmp_path / "rec").glob("*.mcap")):
        with path.open("rb") as f:
            reader = make_reader(f, decoder_factories=[DecoderFactory()])
            for _s, _c, _m, msg in reader.iter_decoded_messages(topics=[interfaces.SENSORS.name]):
                values.append(list(msg.values))
    np.testing.assert_array_equal(np.array(values), trial.sensors)


def _spawn_recorder(out, domain_id: int, log) -> subprocess.Popen:
    env = {**os.environ, "ROS_DOMAIN_ID": str(domain_id)}
    return subprocess.Popen(
        [
            sys.executable,
            "-m",
            "propanom_sim.ros.record",
            "--out",
            str(out),
            "--topics",
            interfaces.SENSORS.name,
        ],
        env=env,
        stdout=log,
        stderr=subprocess.STDOUT,
    )


def _publish_until(node, executor, pub, proc, stop_after_s: float, stamps: list) -> None:
    start = time.monotonic()
    i = 0
    while time.monotonic() - start < stop_after_s:
        msg = interfaces.SENSORS.msg_class()()
        msg.trial_id = "kill-test"
        msg.sample_index = i
        msg.channel_names = list(catalog.CHANNELS)
        msg.values = [float(i)] * len(catalog.CHANNELS)
        if pub.get_subscription_count():
            pub.publish(msg)
            stamps.append((time.monotonic(), i))
            i += 1
        executor.spin_once(timeout_sec=0.005)
        assert proc.poll() is None, "the recorder died"


@pytest.mark.parametrize("how", ["SIGKILL", "SIGINT"])
def test_killed_recorder_loses_at_most_one_second(
    ros_context, ros_domain_id, executor, tmp_path, how
):
    from rclpy.node import Node

    node = Node("talker", context=ros_context)
    executor.add_node(node)
    topic = interfaces.SENSORS
    pub = node.create_publisher(topic.msg_class(), topic.name, topic.qos.to_rclpy())
    log = (tmp_path / "recorder.log").open("w")
    proc = _spawn_recorder(tmp_path / "bag", ros_domain_id, log)
    stamps: list = []
    try:
        deadline = time.monotonic() + 20
        while not pub.get_subscription_count():
            assert time.monotonic() < deadline, "the recorder never subscribed"
            assert proc.poll() is None, (tmp_path / "recorder.log").read_text()
            executor.spin_once(timeout_sec=0.05)
        _publish_until(node, executor, pub, proc, 3.5, stamps)
        killed_at = time.monotonic()
        proc.send_signal(signal.SIGKILL if how == "SIGKILL" else signal.SIGINT)
        proc.wait(timeout=20)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait(timeout=10)
        log.close()
    if how == "SIGKILL":
        from propanom_sim.ros.record import recover_main

        assert recover_main([str(tmp_path / "bag")]) == 0
    else:
        assert proc.returncode == 0, (tmp_path / "recorder.log").read_text()
    (run,) = bags.read_runs(tmp_path / "bag", require_complete=False)
    got = set(run.sample_index.tolist())
    must_have = {i for t, i in stamps if t < killed_at - 1.0}
    assert must_have, "the test published nothing more than a second before the kill"
    assert must_have <= got, f"lost {len(must_have - got)} messages older than 1 s"
    if how == "SIGINT":
        assert got == {i for _, i in stamps}, "SIGINT must finalize every received message"
