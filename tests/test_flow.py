"""The sources' start gate and rate-0 flow control (propanom_sim.ros.flow), on stand-ins."""

from __future__ import annotations

import pytest

from propanom_sim.ros import flow, interfaces


class FakePublisher:
    def __init__(self, subscribers: int = 0, reliable: bool = True) -> None:
        from rclpy.qos import ReliabilityPolicy

        self.subscribers = subscribers
        self.acked = True
        self.qos_profile = interfaces.SAMPLE_QOS.to_rclpy()
        if not reliable:
            self.qos_profile.reliability = ReliabilityPolicy.BEST_EFFORT

    def get_subscription_count(self) -> int:
        return self.subscribers

    def wait_for_all_acked(self, timeout) -> bool:
        return self.acked


class Clock:
    def __init__(self) -> None:
        self.t = 0.0

    def __call__(self) -> float:
        return self.t


def test_gate_waits_for_the_count_then_for_the_graph_to_settle():
    sensors, truth, clock = FakePublisher(), FakePublisher(), Clock()
    gate = flow.StartGate([sensors, truth], sensors, min_subscribers=2, settle_s=1.0, clock=clock)
    assert not gate.ready() and "0 of 2" in gate.status()
    sensors.subscribers = 2
    clock.t = 5.0
    assert not gate.ready()  # the count changed just now: settle first
    assert "settle" in gate.status()
    clock.t = 5.9
    assert not gate.ready()
    truth.subscribers = 1  # a recorder matches late: the settle starts again
    clock.t = 6.5
    assert not gate.ready()
    clock.t = 7.6
    assert gate.ready()


def test_gate_without_settle_opens_on_the_count():
    sensors = FakePublisher(subscribers=3)
    gate = flow.StartGate([sensors], sensors, min_subscribers=3, settle_s=0.0, clock=Clock())
    assert gate.ready()


@pytest.mark.parametrize("kwargs", [{"min_subscribers": -1}, {"settle_s": -0.5}])
def test_gate_refuses_bad_settings(kwargs):
    p = FakePublisher()
    with pytest.raises(ValueError, match=next(iter(kwargs))):
        flow.StartGate([p], p, **kwargs)


def test_ack_flow_holds_a_window_until_acknowledged():
    pub = FakePublisher()
    ack = flow.AckFlow([pub, FakePublisher(reliable=False)], window=3)
    assert len(ack.publishers) == 1  # best effort is never acknowledged
    pub.acked = False
    for _ in range(3):
        assert ack.may_publish()
        ack.published()
    assert not ack.may_publish() and ack.waits == 1
    pub.acked = True
    assert ack.may_publish() and ack.unacked == 0


def test_ack_flow_reports_a_stalled_reader_and_its_recovery():
    class Diagnostics:
        def __init__(self) -> None:
            self.updates: list[tuple[int, str]] = []

        def update(self, level: int, message: str) -> None:
            self.updates.append((level, message))

    from propanom_sim.ros import rosnode

    pub, clock, diag = FakePublisher(), Clock(), Diagnostics()
    ack = flow.AckFlow([pub], clock=clock)
    pub.acked = False
    for t in (0.0, 1.0, 2.0):
        clock.t = t
        ack.report_stall(diag)
    assert diag.updates == []
    clock.t = 2.5
    ack.report_stall(diag)
    assert diag.updates[-1][0] == rosnode.WARN and "cannot keep up" in diag.updates[-1][1]
    pub.acked = True
    clock.t = 3.0
    ack.report_stall(diag)
    assert diag.updates[-1][0] == rosnode.OK and len(diag.updates) == 2


def test_sample_topics_are_read_keep_all_and_latched_ones_keep_last():
    from rclpy.qos import HistoryPolicy

    assert interfaces.SENSORS.qos.subscription_profile().history == HistoryPolicy.KEEP_ALL
    assert interfaces.TRIAL.qos.subscription_profile().history == HistoryPolicy.KEEP_LAST
    assert interfaces.CLOCK.qos.subscription_profile().history == HistoryPolicy.KEEP_LAST
    # What a writer offers (and a bag records) stays keep-last.
    assert interfaces.SENSORS.qos.to_rclpy().history == HistoryPolicy.KEEP_LAST


def test_dds_profile_is_used_unless_the_user_names_one(monkeypatch):
    for name in ("FASTRTPS_DEFAULT_PROFILES_FILE", "FASTDDS_DEFAULT_PROFILES_FILE"):
        monkeypatch.delenv(name, raising=False)
    interfaces.use_dds_profile()
    import os

    assert os.environ["FASTRTPS_DEFAULT_PROFILES_FILE"] == str(interfaces.DDS_PROFILE)
    assert "<heartbeatPeriod>" in interfaces.DDS_PROFILE.read_text()
    monkeypatch.setenv("FASTRTPS_DEFAULT_PROFILES_FILE", "")
    monkeypatch.setenv("FASTDDS_DEFAULT_PROFILES_FILE", "/their/profile.xml")
    interfaces.use_dds_profile()
    assert os.environ["FASTRTPS_DEFAULT_PROFILES_FILE"] == ""


READER = """
import sys, time, rclpy
from rclpy.context import Context
from rclpy.executors import SingleThreadedExecutor
from propanom_sim.ros import interfaces
ctx = Context()
rclpy.init(context=ctx, domain_id=int(sys.argv[1]))
node = rclpy.create_node("reader", context=ctx)
topic = interfaces.SENSORS
node.create_subscription(topic.msg_class(), topic.name, lambda m: None,
                         topic.qos.subscription_profile(), raw=True)
ex = SingleThreadedExecutor(context=ctx)
ex.add_node(node)
end = time.monotonic() + 60
while time.monotonic() < end:
    ex.spin_once(timeout_sec=0.1)
"""


@pytest.mark.ros
@pytest.mark.timeout(120)
def test_a_reader_in_another_process_acknowledges_within_a_heartbeat(ros_context, tmp_path):
    """With the shipped Fast DDS profile a reader in another process acknowledges a window
    of samples in well under Fast DDS's default 3 s heartbeat (which paced rate-0 sources)."""
    import subprocess
    import sys
    import time

    from rclpy.duration import Duration

    script = tmp_path / "reader.py"
    script.write_text(READER)
    reader = subprocess.Popen([sys.executable, str(script), str(ros_context.get_domain_id())])
    node = __import__("rclpy").create_node("writer", context=ros_context)
    try:
        topic = interfaces.SENSORS
        pub = node.create_publisher(topic.msg_class(), topic.name, topic.qos.to_rclpy())
        deadline = time.monotonic() + 60
        while pub.get_subscription_count() < 1:
            assert time.monotonic() < deadline, "the reader never matched"
            time.sleep(0.05)
        time.sleep(0.5)
        waits = []
        for _ in range(4):
            for _ in range(flow.DEFAULT_ACK_WINDOW):
                pub.publish(topic.msg_class()())
            start = time.monotonic()
            assert pub.wait_for_all_acked(Duration(seconds=10.0))
            waits.append(time.monotonic() - start)
        assert max(waits) < 1.0, f"acknowledged after {waits} s (the 3 s default heartbeat?)"
    finally:
        node.destroy_node()
        reader.kill()
        reader.wait()
