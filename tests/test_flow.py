"""The sources' start gate and rate-0 flow control (propanom_sim.flow), on stand-in publishers."""

from __future__ import annotations

import pytest

from propanom_sim import flow, interfaces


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

    from propanom_sim import rosnode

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
