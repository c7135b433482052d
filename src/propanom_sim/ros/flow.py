"""When a telemetry source may start, and how fast it may go: the graph gate and ack flow.

Both live sources (the sim node and the bag player) publish into a graph whose subscribers
start in other processes. Two things lose data there, and this module owns the answer to both:

- **Starting before the graph is there.** A subscriber that matches after the first samples
  went out never gets them (volatile topics). :class:`StartGate` holds the source until the
  sensor topic has ``min_subscribers`` matched subscriptions and then until the matched count
  over all its publishers has not changed for ``settle_s`` (what ``ros2 bag play --delay`` is
  used for): a recorder that discovers topics as they appear still matches before sample 0.
- **Starting before the consumers are ready.** A node that is still loading (a detector
  refitted on first use: minutes) subscribes only once it can work, and a source that counts
  subscribers cannot know it is coming. Every consumer node says on /propanom/ready whether
  it is ready (:meth:`rosnode.SensorNode.announce`); :class:`ReadyNodes` knows which nodes a
  source waits for (by default the project's consumer nodes on the graph, whether or not
  they have subscribed yet) and the gate holds the source until they are ready, or until its
  deadline, then says who was missing.
- **Outrunning a reader at rate 0.** Reliable keep-last writers overwrite samples a reader has
  not acknowledged once the history is full. :class:`AckFlow` keeps at most ``window`` samples
  unacknowledged at rate 0 (``Publisher.wait_for_all_acked``, polled without blocking the
  executor), so the source goes as fast as the matched readers take it. The subscriptions of
  the graph's sample topics are keep-all (:meth:`interfaces.QosSpec.subscription_profile`),
  so a reader that acknowledged a sample also keeps it until its callback has run. At a fixed
  rate the source does not wait; it says on /diagnostics when readers stop acknowledging.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Sequence
from typing import Any

from propanom_sim.ros import interfaces, rosnode

#: Default settle of the start gate, s: a few of the recorder's discovery periods (0.25 s).
DEFAULT_SETTLE_S = 1.0
#: Default number of samples a rate-0 source may have unacknowledged (< the 4096 history).
DEFAULT_ACK_WINDOW = 256
#: A fixed-rate source warns when its readers have not acknowledged for this long, s.
STALL_WARN_S = 2.0


#: How long a source waits for its consumers to be ready before it starts without them, s.
DEFAULT_READY_TIMEOUT_S = 300.0


class ReadyNodes:
    """The consumer nodes a source waits for, and which have said they are ready.

    ``wait_for``: comma-separated node names; empty: the project's consumer nodes
    (``interfaces.CONSUMER_NODES``) and any node that announced itself, among those on the
    graph; ``"none"``: no node.
    """

    def __init__(self, wait_for: str = "") -> None:
        text = wait_for.strip()
        self.named = None if not text else [] if text == "none" else _names(text)
        self.ready: dict[str, bool] = {}
        self.message: dict[str, str] = {}

    def on_ready(self, msg: Any) -> None:
        """One NodeReady (the latest of each node counts)."""
        self.ready[msg.node] = bool(msg.ready)
        self.message[msg.node] = msg.message

    def listen(self, node: Any) -> Callable[[], list[str]]:
        """Subscribe ``node`` (a source) to /propanom/ready; returns the nodes it still waits
        for, as a :class:`StartGate`'s ``waiting`` takes them."""
        topic = interfaces.READY
        node.create_subscription(topic.msg_class(), topic.name, self.on_ready, topic.qos.to_rclpy())
        return lambda: self.waiting(node.get_node_names())

    def waiting(self, graph_names: Sequence[str]) -> list[str]:
        """The nodes waited for that are not ready yet (``graph_names``: the nodes on the
        graph now)."""
        if self.named is not None:
            names = self.named
        else:
            consumers = set(interfaces.CONSUMER_NODES) | set(self.ready)
            names = sorted(n for n in set(graph_names) if n in consumers)
        return [n for n in names if not self.ready.get(n, False)]


def _names(text: str) -> list[str]:
    return [n.strip() for n in text.split(",") if n.strip()]


class StartGate:
    """Holds a source until its subscribers are there (a count, then a settle) and the
    consumers it waits for are ready (``waiting()``: those not yet, until ``ready_timeout_s``)."""

    def __init__(
        self,
        publishers: Sequence[Any],
        sample_publisher: Any,
        *,
        min_subscribers: int = 0,
        settle_s: float = DEFAULT_SETTLE_S,
        waiting: Callable[[], list[str]] | None = None,
        ready_timeout_s: float = DEFAULT_READY_TIMEOUT_S,
        clock: Callable[[], float] = time.monotonic,
    ) -> None:
        if min_subscribers < 0:
            raise ValueError(f"min_subscribers must be >= 0, got {min_subscribers}")
        if not settle_s >= 0:
            raise ValueError(f"settle_s must be >= 0, got {settle_s}")
        self.publishers = list(publishers)
        self.sample_publisher = sample_publisher
        self.min_subscribers = int(min_subscribers)
        self.settle_s = float(settle_s)
        self._clock = clock
        self._matched: int | None = None
        self._since = clock()
        self.waiting = waiting or (lambda: [])
        self.ready_timeout_s = float(ready_timeout_s)
        self._opened = clock()
        #: The consumers it stopped waiting for at its deadline (said by the source).
        self.gave_up: list[str] = []

    def matched(self) -> int:
        """Matched subscriptions over all the source's publishers."""
        return sum(p.get_subscription_count() for p in self.publishers)

    def ready(self) -> bool:
        """True once the count is reached and the matched total has been steady long enough."""
        now = self._clock()
        matched = self.matched()
        if matched != self._matched:
            self._matched, self._since = matched, now
        if self.sample_publisher.get_subscription_count() < self.min_subscribers:
            return False
        waiting = self.waiting()
        if waiting:
            if now - self._opened < self.ready_timeout_s:
                self._since = now  # the settle counts from the last node getting ready
                return False
            self.gave_up = waiting
        return now - self._since >= self.settle_s

    def status(self) -> str:
        """What the gate waits for, for /diagnostics."""
        waiting = self.waiting()
        if waiting:
            return f"waiting for nodes to be ready: {', '.join(waiting)}"
        have = self.sample_publisher.get_subscription_count()
        if have < self.min_subscribers:
            return f"waiting for subscribers: {have} of {self.min_subscribers} on the sensor topic"
        return f"waiting for the graph to settle ({self.settle_s:g} s without a new match)"


class AckFlow:
    """Bounds the samples published ahead of the reliable subscribers' acknowledgements."""

    def __init__(
        self,
        publishers: Sequence[Any],
        *,
        window: int = DEFAULT_ACK_WINDOW,
        clock: Callable[[], float] = time.monotonic,
    ) -> None:
        if window < 1:
            raise ValueError(f"window must be >= 1, got {window}")
        self.publishers = rosnode.reliable(publishers)
        self.window = int(window)
        self.unacked = 0  # samples published since all were last seen acknowledged
        self.waits = 0  # times the source held back for acknowledgements
        self._clock = clock
        self._unacked_since: float | None = None
        self._next_check = 0.0
        self._warned = False

    def all_acked(self) -> bool:
        """Every reliable publisher has its messages acknowledged (a poll, no wait)."""
        return rosnode.all_acked(self.publishers)

    def may_publish(self) -> bool:
        """At rate 0: whether one more sample may go out now."""
        if self.unacked < self.window:
            return True
        if self.all_acked():
            self.unacked = 0
            return True
        self.waits += 1
        return False

    def published(self, n: int = 1) -> None:
        self.unacked += n

    def stalled_s(self) -> float:
        """At a fixed rate: how long the readers have not acknowledged, s (polled 4 times/s)."""
        now = self._clock()
        if now >= self._next_check:
            self._next_check = now + 0.25
            if self.all_acked():
                self._unacked_since = None
                self.unacked = 0
            elif self._unacked_since is None:
                self._unacked_since = now
        return 0.0 if self._unacked_since is None else now - self._unacked_since

    def report_stall(self, diagnostics: Any) -> None:
        """At a fixed rate: WARN on /diagnostics while the readers stop acknowledging (a
        reader that cannot keep up), OK again once they catch up."""
        stalled = self.stalled_s() > STALL_WARN_S
        if stalled and not self._warned:
            diagnostics.update(
                rosnode.WARN,
                f"subscribers have not acknowledged samples for {STALL_WARN_S:g} s: a reader "
                "cannot keep up at this rate",
            )
        elif self._warned and not stalled:
            diagnostics.update(rosnode.OK, "subscribers acknowledge again")
        self._warned = stalled
