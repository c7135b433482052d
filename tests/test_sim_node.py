"""The sim node in a single-process executor: what it publishes and how it treats bad parameters."""

from __future__ import annotations

import numpy as np
import pytest
from rclpy.parameter import Parameter

from propanom_sim import catalog
from propanom_sim.ros import interfaces

pytestmark = pytest.mark.ros


def _listen(node, topic: interfaces.Topic, sink: list, msg_class=None):
    node.create_subscription(
        msg_class or topic.msg_class(), topic.name, sink.append, topic.qos.to_rclpy()
    )


def test_sim_node_publishes_one_trial_equal_to_simulate(ros_context, executor, spin_until):
    from rclpy.node import Node

    from propanom_sim import sample_settings, simulate
    from propanom_sim.ros.sim_node import SimNode

    listener = Node("listener", context=ros_context)
    got = {t.name: [] for t in interfaces.TELEMETRY_TOPICS}
    for topic in interfaces.TELEMETRY_TOPICS:
        _listen(listener, topic, got[topic.name])
    sim = SimNode(
        context=ros_context,
        parameter_overrides=[
            Parameter("anomaly_class", value=2),
            Parameter("seed", value=11),
            Parameter("real_time_factor", value=0.0),
            Parameter("wait_for_subscribers", value=1),
        ],
    )
    executor.add_node(listener)
    executor.add_node(sim)
    spin_until(lambda: sim.done, timeout=60, what="the sim node to finish its trial")
    n = catalog.N_SAMPLES
    spin_until(
        lambda: all(
            len(got[t.name]) == n for t in (interfaces.SENSORS, interfaces.VALVES, interfaces.TRUTH)
        ),
        timeout=20,
        what=f"{n} messages on each per-sample topic",
    )
    (info,) = got[interfaces.TRIAL.name]
    assert info.class_id == 2 and info.seed == 11 and info.n_samples == n
    trial = simulate(sample_settings(class_id=2, seed=11))
    sensors = np.array([m.values for m in got[interfaces.SENSORS.name]])
    np.testing.assert_array_equal(sensors, trial.sensors)
    assert [m.sample_index for m in got[interfaces.SENSORS.name]] == list(range(n))
    labels = np.array([m.class_id for m in got[interfaces.TRUTH.name]])
    np.testing.assert_array_equal(labels, trial.labels)
    position = np.array([m.position for m in got[interfaces.VALVES.name]])
    np.testing.assert_array_equal(position, trial.valve_position)
    assert info.anomaly_start == pytest.approx(trial.anomaly_start)


def test_sim_node_refuses_invalid_parameters_and_keeps_running(ros_context, executor):
    from propanom_sim.ros.sim_node import SimNode

    sim = SimNode(
        context=ros_context, parameter_overrides=[Parameter("real_time_factor", value=0.0)]
    )
    executor.add_node(sim)
    (result,) = sim.set_parameters([Parameter("anomaly_class", value=99)])
    assert not result.successful
    assert result.reason, "a refused parameter must say why"
    (result,) = sim.set_parameters([Parameter("trial_id", value="has space")])
    assert not result.successful and "whitespace" in result.reason
    assert sim.get_parameter("anomaly_class").value == 0
    (result,) = sim.set_parameters([Parameter("anomaly_class", value=5)])
    assert result.successful and sim.anomaly_class == 5
    executor.spin_once(timeout_sec=0.1)
    assert sim.context.ok()


def test_invalid_startup_parameter_is_reported_on_diagnostics(ros_context, executor, spin_until):
    from diagnostic_msgs.msg import DiagnosticArray
    from rclpy.node import Node

    from propanom_sim.ros import rosnode
    from propanom_sim.ros.sim_node import SimNode

    listener = Node("listener", context=ros_context)
    statuses = []
    listener.create_subscription(
        DiagnosticArray,
        interfaces.DIAGNOSTICS.name,
        lambda m: statuses.extend(m.status),
        interfaces.DIAGNOSTICS.qos.to_rclpy(),
    )
    executor.add_node(listener)
    sim = SimNode(
        context=ros_context,
        parameter_overrides=[
            Parameter("anomaly_class", value=42),
            Parameter("wait_for_subscribers", value=5),
        ],
    )
    executor.add_node(sim)
    assert sim.anomaly_class == 0
    spin_until(
        lambda: any(
            s.level == bytes([rosnode.ERROR]) and "anomaly_class" in s.message for s in statuses
        ),
        timeout=5,
        what="an ERROR diagnostic naming anomaly_class",
    )


def test_the_sim_waits_for_a_consumer_still_getting_ready(
    ros_context, executor, spin_until, twin_detector_file
):
    """Issue 23 item 1: a detector on the graph that has not loaded its file (as one refitting
    its detector on first use) holds the first trial, and the sim says whom it waits for;
    once the detector is ready the trial runs and the detector gets every sample of it. The
    sim's default gate (one sensor subscriber's worth of waiting: none) started at once
    before."""
    import time

    from propanom_detect.node import DetectorNode
    from propanom_sim.ros.sim_node import SimNode

    detector = DetectorNode(context=ros_context)  # no detector_file yet: not ready
    assert not detector.ready
    sim = SimNode(
        context=ros_context,
        parameter_overrides=[
            Parameter("anomaly_class", value=2),
            Parameter("seed", value=11),
            Parameter("real_time_factor", value=0.0),
            Parameter("settle_s", value=0.0),
        ],
    )
    executor.add_node(detector)
    executor.add_node(sim)
    end = time.monotonic() + 3.0
    while time.monotonic() < end:
        executor.spin_once(timeout_sec=0.05)
    assert sim.samples_published == 0, "the trial must wait for the detector"
    assert sim.diagnostics.message == "waiting for nodes to be ready: propanom_detector"
    assert detector.set_parameters([Parameter("detector_file", value=str(twin_detector_file))])[
        0
    ].successful
    assert detector.ready
    spin_until(lambda: sim.done, timeout=60, what="the trial, once the detector is ready")
    spin_until(lambda: detector.published >= catalog.N_SAMPLES, timeout=30, what="every final")
    assert detector.frames_received == catalog.N_SAMPLES


def test_ready_nodes_wait_for_the_named_or_the_projects_consumers_on_the_graph():
    from types import SimpleNamespace

    from propanom_sim.ros.flow import ReadyNodes

    graph = ["propanom_sim", "propanom_detector", "propanom_monitor", "propanom_collector"]
    ready = ReadyNodes()
    assert ready.waiting(graph) == ["propanom_detector", "propanom_monitor"]
    ready.on_ready(SimpleNamespace(node="propanom_detector", ready=True, message="ok"))
    ready.on_ready(SimpleNamespace(node="card_detector", ready=False, message="fitting"))
    assert ready.waiting([*graph, "card_detector"]) == ["card_detector", "propanom_monitor"]
    named = ReadyNodes("propanom_monitor, elsewhere")
    assert named.waiting(graph) == ["propanom_monitor", "elsewhere"]  # not on the graph yet
    assert ReadyNodes("none").waiting(graph) == []
