"""The classifier node in a single-process executor, on a small untrained model file."""

from __future__ import annotations

import math

import numpy as np
import pytest
from rclpy.parameter import Parameter

from propanom_sim import catalog, interfaces, rosnode

pytestmark = pytest.mark.ros

N_SAMPLES = 130


@pytest.fixture(scope="module")
def model_file(tmp_path_factory):
    import torch

    from propanom_classify.model import LSTMNet
    from propanom_classify.modelfile import build_header, load_model, save_model
    from propanom_classify.windows import WindowScheme

    torch.manual_seed(0)
    net = LSTMNet(len(catalog.CHANNELS), (8, 6), catalog.N_CLASSES)
    net.set_normalization(np.full(7, 1e5), np.full(7, 1e5))
    path = tmp_path_factory.mktemp("model") / "model.pt"
    save_model(path, net, build_header(net, WindowScheme(length=20, stride=10)))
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

    node = ClassifierNode(
        context=ros_context,
        parameter_overrides=[
            Parameter("model_file", value=str(path)),
            Parameter("context", value=context),
        ],
    )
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
    spin_until(lambda: "c1" in node._expected, what="the classifier to get the TrialInfo")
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


def test_bad_frames_give_no_probabilities_and_an_error(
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
    errors = [s.message for s in got["diag"] if s.level == bytes([rosnode.ERROR])]
    for needle in ("sample 10", "sample 20", "sample 31"):
        assert any(needle in e for e in errors), f"no ERROR for {needle}: {errors}"
    assert node.context.ok()
