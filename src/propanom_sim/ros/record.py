"""propanom-record and propanom-bag-recover: rosbag2 recording the way `ros2 bag` users expect.

``propanom-record --out bags/NAME`` records the project's topics (or ``--topics``, or
``--all`` that the graph shows) into an mcap bag: subscription QoS adapted to what the
publishers offer (reliable unless a publisher is best effort; transient local when all of
them are), bag timestamps from the receive time, or from the node clock under
``use_sim_time``; data flushed to the disk once a second; SIGINT and SIGTERM finalize the bag.
``propanom-bag-recover BAG`` rebuilds a bag whose recorder was killed.
"""

from __future__ import annotations

import sys
from collections.abc import Sequence
from pathlib import Path

from rclpy.node import Node
from rosbags.interfaces import (
    Qos,
    QosDurability,
    QosReliability,
)

from propanom_sim import cli
from propanom_sim.bag import bagwriter
from propanom_sim.ros import interfaces, rosnode


def _offered_qos(info) -> Qos:
    """A publisher's offered QoS (rclpy TopicEndpointInfo) as rosbag2 metadata records it."""
    q = info.qos_profile
    reliable = q.reliability.name != "BEST_EFFORT"
    latched = q.durability.name == "TRANSIENT_LOCAL"
    return interfaces.QosSpec(
        depth=q.depth,
        reliability=interfaces.Reliability.RELIABLE
        if reliable
        else interfaces.Reliability.BEST_EFFORT,
        durability=interfaces.Durability.TRANSIENT_LOCAL
        if latched
        else interfaces.Durability.VOLATILE,
    ).to_rosbags()


#: How often the recorder looks for new topics to subscribe, s.
DISCOVERY_PERIOD_S = 0.25


def adapted_qos(offers: Sequence[Qos], depth: int = 1000):
    """The subscription QoS rosbag2 chooses for these offers (rclpy QoSProfile).

    Reliable volatile offers are subscribed keep-all, as the graph's own readers do
    (:meth:`interfaces.QosSpec.subscription_profile`): a recorder that falls behind a fast
    source keeps every message it acknowledged."""
    from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy

    reliable = all(o.reliability == QosReliability.RELIABLE for o in offers)
    latched = bool(offers) and all(o.durability == QosDurability.TRANSIENT_LOCAL for o in offers)
    keep_all = reliable and not latched
    return QoSProfile(
        history=HistoryPolicy.KEEP_ALL if keep_all else HistoryPolicy.KEEP_LAST,
        depth=depth,
        reliability=ReliabilityPolicy.RELIABLE if reliable else ReliabilityPolicy.BEST_EFFORT,
        durability=DurabilityPolicy.TRANSIENT_LOCAL if latched else DurabilityPolicy.VOLATILE,
    )


class RecorderNode(Node):
    """Subscribes topics as raw CDR and writes them through a :class:`bagwriter.BagWriter`."""

    def __init__(
        self,
        writer: bagwriter.BagWriter,
        topics: Sequence[str] | None = None,
        record_all: bool = False,
        **kwargs,
    ) -> None:
        super().__init__("propanom_recorder", **kwargs)
        self.writer = writer
        self.wanted = None if record_all else set(topics or [t.name for t in interfaces.TOPICS])
        self.diagnostics = rosnode.Diagnostics(self, "recorder")
        self.subscribed: dict[str, str] = {}
        self.received = 0
        self._discover()
        # Discovery 4 times a second, so a source's start gate (flow.StartGate) sees the
        # recorder match well within its settle; the writer flushes once a second.
        self.create_timer(DISCOVERY_PERIOD_S, self._discover)
        self.create_timer(1.0, self._tick)
        self.diagnostics.update(rosnode.OK, f"recording into {writer.path}")

    def _discover(self) -> None:
        """Subscribe every wanted topic that has a publisher and no subscription yet."""
        for name, types in self.get_topic_names_and_types():
            if name in self.subscribed or (self.wanted is not None and name not in self.wanted):
                continue
            msgtype = types[0]
            try:
                msg_class = _import_type(msgtype)
            except (ImportError, AttributeError):
                self.diagnostics.update(rosnode.WARN, f"{name}: type {msgtype} not importable")
                continue
            offers = [_offered_qos(i) for i in self.get_publishers_info_by_topic(name)]
            if not offers:
                continue
            self.writer.add_topic(name, msgtype, offers)
            self.create_subscription(
                msg_class, name, self._callback(name), adapted_qos(offers), raw=True
            )
            self.subscribed[name] = msgtype

    def _callback(self, topic: str):
        use_clock = self.get_parameter("use_sim_time").value

        def on_message(data: bytes, info) -> None:
            if use_clock:
                stamp = self.get_clock().now().nanoseconds
            else:
                stamp = info["received_timestamp"]
            self.writer.write(topic, stamp, data)
            self.received += 1

        return on_message

    def _tick(self) -> None:
        self.writer.flush()
        self.diagnostics.set_values(
            messages=self.received, topics=len(self.subscribed), files=len(self.writer.files)
        )


def _import_type(msgtype: str) -> type:
    import importlib

    package, _, name = msgtype.split("/")
    return getattr(importlib.import_module(f"{package}.msg"), name)


def record_main(argv: Sequence[str] | None = None) -> int:
    """``propanom-record --out bags/NAME [--topics T ...] [--all] [...] [--ros-args ...]``."""
    from rclpy.utilities import remove_ros_args

    argv = list(sys.argv if argv is None else argv)
    parser = cli.Parser(prog="propanom-record", description=__doc__.split("\n")[0])
    parser.add_argument("--out", type=Path, required=True, help="bag folder to create")
    parser.add_argument("--topics", nargs="+", help="topics to record (default: the project's)")
    parser.add_argument("--all", action="store_true", help="record every topic of the graph")
    parser.add_argument("--split-duration", type=float, help="start a new file every S seconds")
    parser.add_argument("--split-size", type=float, help="start a new file every MB")
    parser.add_argument("--compression", choices=("zstd", "lz4", "none"), default="none")
    args = parser.parse_args(remove_ros_args(argv)[1:])
    try:
        writer = bagwriter.BagWriter(
            args.out,
            compression=args.compression,
            split_duration_s=args.split_duration,
            split_size_bytes=int(args.split_size * 1e6) if args.split_size else None,
        )
    except (OSError, ValueError) as exc:
        print(f"propanom-record: error: {exc}", file=sys.stderr)
        return 1
    try:
        rosnode.spin(lambda: RecorderNode(writer, args.topics, args.all), argv)
    finally:
        writer.close()
    print(f"propanom-record: {writer.message_count} messages in {args.out}")
    _say_coverage(args.out)
    return 0


def _say_coverage(path: Path) -> None:
    """After the bag is closed: the runs it holds, and each per-sample topic that lacks
    samples of one (issue 23 item 3: what a recording missed is counted and said)."""
    from propanom_sim.bag import bags

    try:
        coverage = bags.sample_coverage(path)
    except bags.BagError as exc:
        print(f"propanom-record: cannot count the bag's samples: {exc}", file=sys.stderr)
        return
    short = [c for c in coverage if c.missing]
    runs = len({c.trial_id for c in coverage})
    topics = len({c.topic for c in coverage})
    if not short:
        print(f"propanom-record: every sample of {runs} run(s) on {topics} topic(s)")
    for c in short:
        print(f"propanom-record: {c.line()}")


def recover_main(argv: Sequence[str] | None = None) -> int:
    """``propanom-bag-recover BAG``: rebuild a bag left by a killed recorder."""
    parser = cli.Parser(prog="propanom-bag-recover", description=recover_main.__doc__)
    parser.add_argument("bag", type=Path)
    args = parser.parse_args(argv)
    try:
        count, notes = bagwriter.recover(args.bag)
    except (OSError, ValueError) as exc:
        print(f"propanom-bag-recover: error: {exc}", file=sys.stderr)
        return 1
    for note in notes:
        print(f"propanom-bag-recover: {note}", file=sys.stderr)
    print(f"recovered {count} messages into {args.bag}")
    return 0


if __name__ == "__main__":
    sys.exit(record_main())
