"""propanom-replay: play a bag back onto the graph, the way `ros2 bag play` does.

Publishes the recorded topics with their recorded QoS and timing (``--rate``, ``--loop``,
``--start-offset``, ``--topics``), optionally /clock from the bag time (``--clock``). The
messages are published as the recorded CDR bytes, so the sensor values arrive bit for bit
(ValveStates of a bag recorded before it carried limit switches and events are re-encoded as
the installed type with those arrays empty).
With ``--map FILE.yaml`` a bag of other message types (test-stand telemetry) is replayed as
the project's SensorFrame and TrialInfo (see :mod:`propanom_sim.bag.channel_map`).
"""

from __future__ import annotations

import importlib
import math
import sys
import time
from collections.abc import Iterator, Sequence
from pathlib import Path
from typing import Any

from builtin_interfaces.msg import Time
from rclpy.node import Node
from rosgraph_msgs.msg import Clock

from propanom_sim import catalog, cli
from propanom_sim.bag import bags, channel_map, telemetry
from propanom_sim.errors import ReplayError
from propanom_sim.ros import flow, interfaces, rosnode


def _rclpy_qos(offers: Sequence[Any], fallback: interfaces.QosSpec):
    """The QoS a replaying publisher offers: the first recorded offer, else the project's."""
    from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy

    if not offers:
        return fallback.to_rclpy()
    q = offers[0]
    reliability = "BEST_EFFORT" if q.reliability.name == "BEST_EFFORT" else "RELIABLE"
    durability = "TRANSIENT_LOCAL" if q.durability.name == "TRANSIENT_LOCAL" else "VOLATILE"
    return QoSProfile(
        history=HistoryPolicy.KEEP_LAST,
        depth=max(int(q.depth), fallback.depth),
        reliability=ReliabilityPolicy[reliability],
        durability=DurabilityPolicy[durability],
    )


def _msg_class(msgtype: str) -> type:
    package, _, name = msgtype.split("/")
    try:
        return getattr(importlib.import_module(f"{package}.msg"), name)
    except (ImportError, AttributeError):
        raise ReplayError(f"message type {msgtype} is not installed: cannot publish it") from None


class ReplayNode(Node):
    """Publishes a bag's messages on a wall-clock schedule scaled by ``rate``."""

    def __init__(
        self,
        bag: Path,
        *,
        rate: float = 1.0,
        loop: bool = False,
        start_offset: float = 0.0,
        topics: Sequence[str] | None = None,
        exclude: Sequence[str] = (),
        clock: bool = False,
        map_file: Path | None = None,
        wait_for_subscribers: int = 0,
        settle_s: float = flow.DEFAULT_SETTLE_S,
        wait_for: str = "",
        ready_timeout_s: float = flow.DEFAULT_READY_TIMEOUT_S,
        **kwargs,
    ) -> None:
        super().__init__("propanom_replay", **kwargs)
        if rate < 0 or not math.isfinite(rate):
            raise ReplayError(f"--rate must be >= 0, got {rate}")
        if wait_for_subscribers < 0:
            raise ReplayError(f"--wait-for-subscribers must be >= 0, got {wait_for_subscribers}")
        if not settle_s >= 0:
            raise ReplayError(f"--settle must be >= 0 s, got {settle_s}")
        self.bag = Path(bag)
        self.rate = rate
        self.loop = loop
        self.start_offset_ns = int(start_offset * 1e9)
        self.publish_clock = clock
        self.diagnostics = rosnode.Diagnostics(self, "replay")
        self.published = 0
        self.done = False
        self._reader = bags.open_reader(self.bag)
        try:
            self._store = self._reader_typestore()
            self.map = None
            if map_file is not None:
                self.map = channel_map.load_map(map_file, self.bag.name)
                self._check_map()
            self._connections = self._select(topics, set(exclude))
            self._topic_pubs = self._make_publishers()
            self._upgrade = self._legacy_valve_topics()
            self._clock_pub = None
            if clock:
                self._clock_pub = self.create_publisher(
                    Clock, interfaces.CLOCK.name, interfaces.CLOCK.qos.to_rclpy()
                )
            self._start()
            publishers = list(self._topic_pubs.values())
            self._gate: flow.StartGate | None = flow.StartGate(
                publishers,
                self._topic_pubs.get(interfaces.SENSORS.name, publishers[0]),
                min_subscribers=wait_for_subscribers,
                settle_s=settle_s,
                waiting=flow.ReadyNodes(wait_for).listen(self),
                ready_timeout_s=ready_timeout_s,
            )
            self._flow = flow.AckFlow(publishers)
        except Exception:
            self._reader.close()
            raise
        self._timer = self.create_timer(0.0 if rate == 0 else 0.002, self._tick)
        self.diagnostics.update(rosnode.OK, f"replaying {self.bag} at rate {rate:g}")

    # -- set-up ---------------------------------------------------------------------------
    def _reader_typestore(self):
        """The project's typestore plus any types whose definitions the bag embeds."""
        from rosbags.typesys import get_types_from_msg

        store = interfaces.typestore()
        extra = {}
        for conn in self._reader.connections:
            if conn.msgtype not in store.fielddefs and conn.msgdef.data:
                try:
                    extra.update(get_types_from_msg(conn.msgdef.data, conn.msgtype))
                except Exception as exc:
                    raise ReplayError(f"{self.bag}: {conn.topic}: bad definition ({exc})") from None
        if extra:
            store.register(extra)
        return store

    def _select(self, topics: Sequence[str] | None, exclude: set[str]):
        conns = [c for c in self._reader.connections if c.topic not in exclude]
        if self.map is not None:
            conns = [c for c in conns if c.topic in self.map.topics]
        elif topics:
            missing = set(topics) - {c.topic for c in conns}
            if missing:
                raise ReplayError(f"{self.bag}: no topic {sorted(missing)} in the bag")
            conns = [c for c in conns if c.topic in topics]
        if not conns:
            raise ReplayError(f"{self.bag}: nothing to replay")
        for conn in conns:
            if conn.msgtype not in self._store.fielddefs:
                raise ReplayError(
                    f"{self.bag}: {conn.topic} has type {conn.msgtype}, which this installation "
                    "does not know and the bag does not define"
                )
        return conns

    def _legacy_valve_topics(self) -> dict[str, Any]:
        """ValveStates topics recorded with an older definition (before the limit switches
        and events), each with the store that decodes them: published as the installed type
        with empty telemetry arrays (:func:`telemetry.upgrade_valve_states`), since their
        bytes are not valid for it. Every other message goes out as recorded."""
        out = {}
        for conn in self._connections:
            if self.map is None and conn.msgtype == interfaces.VALVES.msgtype:
                definition = getattr(conn.msgdef, "data", "") or ""
                try:
                    store = interfaces.decoding_typestore(conn.msgtype, definition)
                except ValueError as exc:
                    raise ReplayError(f"{self.bag}: {conn.topic}: {exc}") from None
                if store is not interfaces.typestore():
                    out[conn.topic] = store
        return out

    def _check_map(self) -> None:
        assert self.map is not None
        present = {c.topic: c for c in self._reader.connections}
        for source in self.map.sources:
            if source.topic not in present:
                raise channel_map.MapError(
                    f"map: channel {source.channel}: no topic {source.topic} in {self.bag}"
                )
        if self.map.sample_topic not in present:
            raise channel_map.MapError(f"map: sample_topic {self.map.sample_topic} not in the bag")
        # Resolve every field path once on the first message of its topic.
        seen: set[str] = set()
        for conn, _t, raw in self._reader.messages(
            connections=[present[t] for t in self.map.topics]
        ):
            if conn.topic in seen:
                continue
            msg = self._store.deserialize_cdr(raw, conn.msgtype)
            for source in self.map.by_topic(conn.topic):
                source.value(msg)
            seen.add(conn.topic)
            if seen == self.map.topics:
                break
        self._n_samples = present[self.map.sample_topic].msgcount

    def _make_publishers(self) -> dict[str, Any]:
        if self.map is not None:
            return {
                t.name: self.create_publisher(t.msg_class(), t.name, t.qos.to_rclpy())
                for t in (interfaces.TRIAL, interfaces.SENSORS)
            }
        pubs = {}
        for conn in self._connections:
            try:
                fallback = interfaces.topic_by_name(conn.topic).qos
            except ValueError:
                fallback = interfaces.SAMPLE_QOS
            qos = _rclpy_qos(conn.ext.offered_qos_profiles, fallback)
            pubs[conn.topic] = self.create_publisher(_msg_class(conn.msgtype), conn.topic, qos)
        return pubs

    # -- playing --------------------------------------------------------------------------
    def _start(self) -> None:
        first = self._reader.start_time + self.start_offset_ns
        self._messages: Iterator = iter(
            self._reader.messages(connections=self._connections, start=first)
        )
        self._pending = next(self._messages, None)
        self._bag_t0 = self._pending[1] if self._pending is not None else first
        self._wall_t0 = time.monotonic()
        self._sample = 0
        if self.map is not None:
            self._assembler = channel_map.FrameAssembler(self.map)
            self._publish_map_info()

    def expect_subscribers(self, n: int) -> None:
        """Wait for ``n`` more sensor subscribers before playing (no effect once playing)."""
        if self._gate is not None:
            self._gate.min_subscribers += int(n)

    def _due(self, bag_t: int) -> bool:
        if self.rate == 0:
            return True
        return (bag_t - self._bag_t0) / 1e9 / self.rate <= time.monotonic() - self._wall_t0

    def _tick(self) -> None:
        if self.done:
            return
        if self._gate is not None:  # the graph is not there yet (flow.StartGate)
            if not self._gate.ready():
                self.diagnostics.update(rosnode.OK, self._gate.status())
                return
            gave_up, self._gate = self._gate.gave_up, None
            self._wall_t0 = time.monotonic()
            self.diagnostics.update(rosnode.OK, f"replaying {self.bag} at rate {self.rate:g}")
            if gave_up:
                self.diagnostics.update(rosnode.WARN, f"started without {', '.join(gave_up)}")
        try:
            if self.rate == 0:
                # One timestamp group (one sample of every topic) per executor turn, so the
                # subscribers in the same process keep up; at most a window of samples
                # unacknowledged, so those in other processes do too (flow.AckFlow).
                if self._pending is not None and self._flow.may_publish():
                    stamp = self._pending[1]
                    while self._pending is not None and self._pending[1] == stamp:
                        self._emit(*self._pending)
                        self._pending = next(self._messages, None)
            else:
                self._flow.report_stall(self.diagnostics)
                while self._pending is not None and self._due(self._pending[1]):
                    self._emit(*self._pending)
                    self._pending = next(self._messages, None)
        except channel_map.MapError as exc:
            self.diagnostics.update(rosnode.ERROR, f"map: {exc}")
            self._pending = None
        except Exception as exc:  # a damaged chunk mid-bag: say so, stop, keep the node up
            self.diagnostics.update(rosnode.ERROR, f"{self.bag}: stopped: {exc}")
            self._pending = None
        if self._pending is None:
            if self.loop and self.published:
                self._start()
            else:
                self.done = True
                if self.diagnostics.level != rosnode.ERROR:  # a stop's reason stays shown
                    self.diagnostics.update(rosnode.OK, f"finished: {self.published} messages")

    def _emit(self, conn, bag_t: int, raw: bytes) -> None:
        if self.map is None:
            store = self._upgrade.get(conn.topic)
            if store is not None:
                raw = telemetry.upgrade_valve_states(raw, store)
            self._topic_pubs[conn.topic].publish(bytes(raw))
            self._flow.published()
        else:
            values = self._assembler.update(
                conn.topic, self._store.deserialize_cdr(raw, conn.msgtype)
            )
            if values is None:
                return
            self._publish_frame(bag_t, values)
        self.published += 1
        if self._clock_pub is not None:
            sec, nanosec = divmod(int(bag_t), 1_000_000_000)
            self._clock_pub.publish(Clock(clock=Time(sec=sec, nanosec=nanosec)))

    def _publish_map_info(self) -> None:
        store = self._store
        TrialInfo = store.types[interfaces.TRIAL.msgtype]
        RTime = store.types["builtin_interfaces/msg/Time"]
        sec, nanosec = divmod(int(self._bag_t0), 1_000_000_000)
        n = int(self._n_samples)
        span = (self._reader.end_time - self._reader.start_time) / 1e9
        info = TrialInfo(
            trial_id=self.map.trial_id,
            start=RTime(sec=sec, nanosec=nanosec),
            sample_period=span / max(n - 1, 1),
            n_samples=n,
            channel_names=list(catalog.CHANNELS),
            channel_units=list(catalog.CHANNEL_UNITS),
            valve_names=[],
            class_id=255,
            class_name="unknown",
            anomaly_start=math.nan,
            anomaly_end=math.nan,
            seed=0,
            settings=[],
        )
        self._topic_pubs[interfaces.TRIAL.name].publish(
            bytes(store.serialize_cdr(info, interfaces.TRIAL.msgtype))
        )

    def _publish_frame(self, bag_t: int, values: list[float]) -> None:
        store = self._store
        SensorFrame = store.types[interfaces.SENSORS.msgtype]
        Header = store.types["std_msgs/msg/Header"]
        RTime = store.types["builtin_interfaces/msg/Time"]
        sec, nanosec = divmod(int(bag_t), 1_000_000_000)
        import numpy as np

        frame = SensorFrame(
            header=Header(stamp=RTime(sec=sec, nanosec=nanosec), frame_id=self.map.frame_id),
            trial_id=self.map.trial_id,
            sample_index=self._sample,
            elapsed=(bag_t - self._bag_t0) / telemetry.NS_PER_S,
            channel_names=list(catalog.CHANNELS),
            values=np.asarray(values, dtype=np.float64),
        )
        self._topic_pubs[interfaces.SENSORS.name].publish(
            bytes(store.serialize_cdr(frame, interfaces.SENSORS.msgtype))
        )
        self._flow.published()
        self._sample += 1

    def destroy_node(self) -> None:
        self._reader.close()
        super().destroy_node()


def _finished(node: ReplayNode) -> bool:
    """The bag is played and every subscriber has acknowledged it (for ``--exit``)."""
    return node.done and rosnode.wait_for_delivery(node)


def main(argv: Sequence[str] | None = None) -> int:
    """``propanom-replay BAG [--rate R] [--loop] [--start-offset S] [--topics ...] [--clock]``."""
    from rclpy.utilities import remove_ros_args

    argv = list(sys.argv if argv is None else argv)
    parser = cli.Parser(prog="propanom-replay", description=__doc__.split("\n")[0])
    parser.add_argument("bag", type=Path)
    parser.add_argument("--rate", type=float, default=1.0, help="1 = recorded speed, 0 = max")
    parser.add_argument("--loop", action="store_true")
    parser.add_argument("--start-offset", type=float, default=0.0, help="skip the first S s")
    parser.add_argument("--topics", nargs="+", help="replay only these topics")
    parser.add_argument("--clock", action="store_true", help="publish /clock from the bag time")
    parser.add_argument("--map", type=Path, dest="map_file", help="channel map for other types")
    parser.add_argument("--exit", action="store_true", help="exit when the bag is done")
    parser.add_argument(
        "--wait-for-subscribers",
        type=int,
        default=0,
        metavar="N",
        help="start once the sensor topic has N matched subscribers",
    )
    parser.add_argument(
        "--settle",
        type=float,
        default=flow.DEFAULT_SETTLE_S,
        metavar="S",
        help="then once no subscriber has matched for S s "
        f"(default {flow.DEFAULT_SETTLE_S:g}; 0 = at once)",
    )
    parser.add_argument(
        "--wait-for",
        default="",
        metavar="NODES",
        help="start once these nodes (comma-separated) say they are ready; default: the "
        "project's consumer nodes on the graph; none: no node",
    )
    parser.add_argument(
        "--ready-timeout",
        type=float,
        default=flow.DEFAULT_READY_TIMEOUT_S,
        metavar="S",
        help="then start without the nodes not ready after S s, saying who",
    )
    args = parser.parse_args(remove_ros_args(argv)[1:])

    def make_node() -> ReplayNode:
        return ReplayNode(
            args.bag,
            rate=args.rate,
            loop=args.loop,
            start_offset=args.start_offset,
            topics=args.topics,
            clock=args.clock,
            map_file=args.map_file,
            wait_for_subscribers=args.wait_for_subscribers,
            settle_s=args.settle,
            wait_for=args.wait_for,
            ready_timeout_s=args.ready_timeout,
        )

    try:
        return rosnode.spin(make_node, argv, until=_finished if args.exit else None)
    except (ReplayError, bags.BagError, channel_map.MapError) as exc:
        print(f"propanom-replay: error: {exc}", file=sys.stderr)
        return 1


if __name__ == "__main__":
    sys.exit(main())
