"""The classifier node in a single-process executor, on a small untrained model file."""

from __future__ import annotations

import math
import time

import numpy as np
import pytest
from rclpy.parameter import Parameter

from propanom_sim import catalog
from propanom_sim.ros import interfaces, rosnode
from synthetic import write_small_model

pytestmark = pytest.mark.ros

N_SAMPLES = 130


@pytest.fixture(scope="module")
def model_file(tmp_path_factory):
    from propanom_classify.modelfile import load_model

    path = tmp_path_factory.mktemp("model") / "model.pt"
    write_small_model(path)
    return path, load_model(path)


def _frame(trial_id, i, values, channels=catalog.CHANNELS):
    msg = interfaces.SENSORS.msg_class()()
    msg.header.stamp.sec = 2000 + i
    msg.trial_id = trial_id
    msg.sample_index = i
    msg.elapsed = 0.5 * i
    msg.channel_names = list(channels)
    msg.values = [float(v) for v in values]
    return msg


def _graph(ros_context, executor, path, context="window"):
    from diagnostic_msgs.msg import DiagnosticArray
    from rclpy.node import Node

    from propanom_classify.node import ClassifierNode

    overrides = [Parameter("context", value=context)]
    if path is not None:  # None: no model_file given
        overrides.append(Parameter("model_file", value=str(path)))
    node = ClassifierNode(context=ros_context, parameter_overrides=overrides)
    probe = Node("probe", context=ros_context)
    got = {"probs": [], "diag": []}
    topic = interfaces.CLASSIFICATION
    probe.create_subscription(
        topic.msg_class(), topic.name, got["probs"].append, topic.qos.to_rclpy()
    )
    probe.create_subscription(
        DiagnosticArray,
        interfaces.DIAGNOSTICS.name,
        lambda m: got["diag"].extend(m.status),
        interfaces.DIAGNOSTICS.qos.to_rclpy(),
    )
    pub = probe.create_publisher(
        interfaces.SENSORS.msg_class(), interfaces.SENSORS.name, interfaces.SENSORS.qos.to_rclpy()
    )
    executor.add_node(node)
    executor.add_node(probe)
    return node, pub, got


@pytest.mark.parametrize("context", ["window", "last-100"])
def test_one_probability_message_per_sample_equal_to_batch(
    ros_context, executor, spin_until, model_file, context
):
    path, model = model_file
    x = np.random.default_rng(1).normal(1e5, 2e4, size=(N_SAMPLES, 7))
    node, pub, got = _graph(ros_context, executor, path, context)
    spin_until(lambda: pub.get_subscription_count() >= 1, what="the classifier to subscribe")
    info = interfaces.TRIAL.msg_class()(trial_id="c1", n_samples=N_SAMPLES, sample_period=0.5)
    trial_pub = node.create_publisher(
        interfaces.TRIAL.msg_class(), interfaces.TRIAL.name, interfaces.TRIAL.qos.to_rclpy()
    )
    trial_pub.publish(info)
    spin_until(lambda: "c1" in node.expected, what="the classifier to get the TrialInfo")
    for i in range(N_SAMPLES):
        pub.publish(_frame("c1", i, x[i]))
        executor.spin_once(timeout_sec=0.01)
    spin_until(lambda: len(got["probs"]) >= N_SAMPLES, timeout=20, what=f"{N_SAMPLES} messages")
    msgs = got["probs"]
    assert [m.sample_index for m in msgs] == list(range(N_SAMPLES))
    probs = np.array([m.probabilities for m in msgs])
    # window: the training scheme over the run length TrialInfo announced
    batch_context = "window" if context == "window" else "live"
    expected = model.predict_proba(x[None], context=batch_context)[0]
    np.testing.assert_allclose(probs, expected, rtol=1e-5, atol=1e-6)
    assert [m.context_samples for m in msgs[:3]] == [1, 2, 3] and msgs[-1].context_samples == 20
    assert all(m.predicted_name == catalog.CLASSES[m.predicted_class] for m in msgs)
    assert msgs[5].header.stamp.sec == 2005


def test_bad_frames_give_no_probabilities_and_a_warning(
    ros_context, executor, spin_until, model_file
):
    path, _model = model_file
    x = np.random.default_rng(2).normal(1e5, 2e4, size=(40, 7))
    node, pub, got = _graph(ros_context, executor, path)
    spin_until(lambda: pub.get_subscription_count() >= 1, what="the classifier to subscribe")
    bad = {10: "nan", 20: "channels", 30: "gap"}
    for i in range(40):
        values = x[i].copy()
        if bad.get(i) == "nan":
            values[3] = math.nan
        if bad.get(i) == "channels":
            pub.publish(_frame("c2", i, values[:6], catalog.CHANNELS[:6]))
        elif bad.get(i) != "gap":
            pub.publish(_frame("c2", i, values))
        executor.spin_once(timeout_sec=0.01)
    spin_until(lambda: len(got["probs"]) >= 37, timeout=20, what="37 messages")
    indices = [m.sample_index for m in got["probs"]]
    assert 10 not in indices and 20 not in indices and 30 not in indices
    assert len(indices) == 37
    after_gap = next(m for m in got["probs"] if m.sample_index == 31)
    assert after_gap.context_samples == 1, "the window restarts after a gap"
    warnings = [s.message for s in got["diag"] if s.level == bytes([rosnode.WARN])]
    for needle in ("sample 10", "sample 20", "sample 31"):
        assert any(needle in e for e in warnings), f"no WARN for {needle}: {warnings}"
    assert node.health.errors == 3
    assert node.context.ok()


@pytest.mark.parametrize("how", ["unset", "not-a-model"])
def test_without_a_model_the_node_stays_in_error_until_one_is_set(
    ros_context, executor, spin_until, model_file, tmp_path, how
):
    """Issue 12: a node that cannot work must not turn OK on its own, and says why."""
    path, _model = model_file
    bad = None
    if how == "not-a-model":
        bad = tmp_path / "notes.pt"
        bad.write_text("not a model")
    node, pub, got = _graph(ros_context, executor, bad)
    spin_until(lambda: pub.get_subscription_count() >= 1, what="the classifier to subscribe")
    pub.publish(_frame("e1", 0, np.full(7, 1e5)))
    end = time.monotonic() + 3.0  # longer than the 2 s a bad input is held
    while time.monotonic() < end:
        executor.spin_once(timeout_sec=0.05)
    assert len(got["diag"]) >= 2, "the status is published once a second"
    assert {s.level for s in got["diag"]} == {bytes([rosnode.ERROR])}, got["diag"]
    why = "is not set" if how == "unset" else "notes.pt"
    assert all("no model loaded" in s.message and why in s.message for s in got["diag"])
    assert node.frames_received == 1 and not got["probs"]

    refused = node.set_parameters([Parameter("model_file", value=str(tmp_path / "none.pt"))])
    assert not refused[0].successful and "none.pt" in refused[0].reason
    assert node.diagnostics.level == rosnode.ERROR and node.live is None

    assert node.set_parameters([Parameter("model_file", value=str(path))])[0].successful
    spin_until(
        lambda: got["diag"][-1].level == bytes([rosnode.OK]), what="an OK status once loaded"
    )
    x = np.random.default_rng(5).normal(1e5, 2e4, size=(30, 7))
    for i in range(30):
        pub.publish(_frame("e2", i, x[i]))
        executor.spin_once(timeout_sec=0.01)
    spin_until(lambda: len(got["probs"]) >= 30, timeout=20, what="30 messages")
    assert [m.sample_index for m in got["probs"]] == list(range(30))


def test_a_repeated_or_stale_sample_is_ignored_and_the_window_goes_on(
    ros_context, executor, spin_until, model_file
):
    path, model = model_file
    x = np.random.default_rng(6).normal(1e5, 2e4, size=(40, 7))
    node, pub, got = _graph(ros_context, executor, path)
    spin_until(lambda: pub.get_subscription_count() >= 1, what="the classifier to subscribe")
    for i in range(40):
        # 31: finite as float64, not as the float32 the model computes in
        pub.publish(_frame("c3", i, np.full(7, 1e300) if i == 31 else x[i]))
        if i == 20:
            pub.publish(_frame("c3", 20, x[20]))  # repeated
            pub.publish(_frame("c3", 5, x[5]))  # stale
        executor.spin_once(timeout_sec=0.01)
    spin_until(lambda: len(got["probs"]) >= 39, timeout=20, what="39 messages")
    executor.spin_once(timeout_sec=0.2)
    msgs = got["probs"]
    assert [m.sample_index for m in msgs] == [i for i in range(40) if i != 31]
    expected = model.predict_proba(x[None])[0]
    probs = np.array([m.probabilities for m in msgs])
    np.testing.assert_allclose(probs[:31], expected[:31], rtol=1e-5, atol=1e-6)
    assert msgs[31].context_samples == 1, "the window restarts after the refused sample"
    assert node.health.errors == 3
    assert node.context.ok()
