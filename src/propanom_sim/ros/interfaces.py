"""The project's topics: names, message types, QoS profiles, and the rosbags typestore.

Every node, recorder, player and bag converter takes its topic definitions from here, so a
generated bag, a live run and a replay agree on names, types and QoS. This module imports
no rclpy at import time: offline tools (the generator, bag conversion) use the rosbags side,
nodes call :meth:`QosSpec.to_rclpy` and :meth:`Topic.msg_class`.
"""

from __future__ import annotations

import functools
import importlib
import os
import sys
from dataclasses import dataclass
from enum import StrEnum
from pathlib import Path
from typing import TYPE_CHECKING

from rosbags.interfaces import Qos, QosDurability, QosHistory, QosLiveliness, QosReliability
from rosbags.interfaces import QosTime as _QosTime
from rosbags.typesys import Stores, get_types_from_msg, get_typestore

if TYPE_CHECKING:
    from rclpy.qos import QoSProfile
    from rosbags.typesys.store import Typestore

MSG_PACKAGE = "propanom_msgs"

#: The Fast DDS profile of the graph's writers (rmw_fastrtps_cpp, Jazzy's default RMW): a
#: 5 ms heartbeat instead of Fast DDS's 3 s. A reliable reader in another process
#: acknowledges a sample only when the writer's heartbeat asks, so with the default a rate-0
#: source (flow.AckFlow, a window of 256 samples) went at most 256 samples per 3 s, about 40x
#: real time, through any graph of separate processes (docs/graph.md "Start order and flow
#: control"). Readers in the writer's own process are acknowledged at once either way.
DDS_PROFILE = Path(__file__).with_name("fastdds_profile.xml")
_DDS_PROFILE_VARIABLES = ("FASTRTPS_DEFAULT_PROFILES_FILE", "FASTDDS_DEFAULT_PROFILES_FILE")


def use_dds_profile() -> None:
    """Point Fast DDS at :data:`DDS_PROFILE` unless the user names a profile file of their
    own. It takes effect for the process's first DDS participant (``rclpy.init``), so it runs
    when this module is imported, which every node and tool does before it initialises ROS."""
    if not any(os.environ.get(name) for name in _DDS_PROFILE_VARIABLES):
        os.environ[_DDS_PROFILE_VARIABLES[0]] = str(DDS_PROFILE)


use_dds_profile()

#: The message types of propanom_msgs, dependencies first.
MSG_TYPES: tuple[str, ...] = (
    "Setting",
    "SensorFrame",
    "ValveStates",
    "AnomalyTruth",
    "TrialInfo",
    "DetectionFractions",
    "ClassProbabilities",
    "OperatorState",
    "MonitorInputs",
    "NodeReady",
)


class Reliability(StrEnum):
    RELIABLE = "reliable"
    BEST_EFFORT = "best_effort"


class Durability(StrEnum):
    VOLATILE = "volatile"
    TRANSIENT_LOCAL = "transient_local"


@dataclass(frozen=True)
class QosSpec:
    """A keep-last QoS profile, convertible to rclpy and to rosbag2 metadata."""

    depth: int
    reliability: Reliability = Reliability.RELIABLE
    durability: Durability = Durability.VOLATILE

    def to_rclpy(self) -> QoSProfile:
        from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy

        return QoSProfile(
            history=HistoryPolicy.KEEP_LAST,
            depth=self.depth,
            reliability=ReliabilityPolicy[self.reliability.name],
            durability=DurabilityPolicy[self.durability.name],
        )

    def subscription_profile(self) -> QoSProfile:
        """The profile a subscriber of this topic uses: keep-all where it is reliable and
        volatile (the per-sample streams), so a reader that acknowledged a sample keeps it
        until its callback runs, however far behind it is (:mod:`propanom_sim.ros.flow`).
        Keep-last elsewhere (latched run descriptions, best-effort /clock)."""
        from rclpy.qos import HistoryPolicy

        profile = self.to_rclpy()
        if self.reliability is Reliability.RELIABLE and self.durability is Durability.VOLATILE:
            profile.history = HistoryPolicy.KEEP_ALL
        return profile

    def to_rosbags(self) -> Qos:
        """The profile as rosbags writes it into metadata.yaml (offered_qos_profiles)."""
        zero = _QosTime(sec=0, nsec=0)  # 0 = the rmw default (no deadline, no lifespan)
        return Qos(
            history=QosHistory.KEEP_LAST,
            depth=self.depth,
            reliability=QosReliability[self.reliability.name],
            durability=QosDurability[self.durability.name],
            deadline=zero,
            lifespan=zero,
            liveliness=QosLiveliness.AUTOMATIC,
            liveliness_lease_duration=zero,
            avoid_ros_namespace_conventions=False,
        )


#: Per-sample streams: reliable, the writer keeping 1.5 standard runs (4096 samples) for
#: readers that have not acknowledged them yet; readers keep all (subscription_profile), and
#: a rate-0 source never has more than a window of samples unacknowledged (flow.AckFlow).
SAMPLE_QOS = QosSpec(depth=4096)
#: Run descriptions: transient local, so a late subscriber still learns the current run.
LATCHED_QOS = QosSpec(depth=1, durability=Durability.TRANSIENT_LOCAL)
#: /diagnostics as diagnostic_updater publishes it.
DIAGNOSTICS_QOS = QosSpec(depth=10)
#: /clock as rosbag2's player publishes it.
CLOCK_QOS = QosSpec(depth=1, reliability=Reliability.BEST_EFFORT)


@dataclass(frozen=True)
class Topic:
    """A topic of the graph: its name, its ROS type (``pkg/msg/Name``) and its QoS."""

    name: str
    msgtype: str
    qos: QosSpec

    def msg_class(self) -> type:
        """The rclpy message class (imports the generated Python module)."""
        package, _, name = self.msgtype.split("/")
        return getattr(importlib.import_module(f"{package}.msg"), name)


SENSORS = Topic("/propanom/sensors", f"{MSG_PACKAGE}/msg/SensorFrame", SAMPLE_QOS)
VALVES = Topic("/propanom/valves", f"{MSG_PACKAGE}/msg/ValveStates", SAMPLE_QOS)
TRUTH = Topic("/propanom/truth", f"{MSG_PACKAGE}/msg/AnomalyTruth", SAMPLE_QOS)
TRIAL = Topic("/propanom/trial", f"{MSG_PACKAGE}/msg/TrialInfo", LATCHED_QOS)
DETECTION = Topic("/propanom/detection", f"{MSG_PACKAGE}/msg/DetectionFractions", SAMPLE_QOS)
DETECTION_PROVISIONAL = Topic(
    "/propanom/detection/provisional", f"{MSG_PACKAGE}/msg/DetectionFractions", SAMPLE_QOS
)
CLASSIFICATION = Topic(
    "/propanom/classification", f"{MSG_PACKAGE}/msg/ClassProbabilities", SAMPLE_QOS
)
#: The monitor's conditioned inputs of every sample (a card's detector node to its classifier).
INPUTS = Topic("/propanom/inputs", f"{MSG_PACKAGE}/msg/MonitorInputs", SAMPLE_QOS)
#: Each consumer node's readiness (latched: a source that starts later still learns it).
#: A late reader gets every writer's history at once: deep enough to keep one per node.
READY = Topic(
    "/propanom/ready",
    f"{MSG_PACKAGE}/msg/NodeReady",
    QosSpec(depth=64, durability=Durability.TRANSIENT_LOCAL),
)
#: The project's consumer nodes: a source waits for those on the graph before a run.
CONSUMER_NODES: tuple[str, ...] = ("propanom_detector", "propanom_classifier", "propanom_monitor")
#: The operator state of every sample (propanom_classify.monitor_node).
STATE = Topic("/propanom/state", f"{MSG_PACKAGE}/msg/OperatorState", SAMPLE_QOS)
DIAGNOSTICS = Topic("/diagnostics", "diagnostic_msgs/msg/DiagnosticArray", DIAGNOSTICS_QOS)
CLOCK = Topic("/clock", "rosgraph_msgs/msg/Clock", CLOCK_QOS)

#: What a simulator or a replay publishes: the telemetry of one run.
TELEMETRY_TOPICS: tuple[Topic, ...] = (TRIAL, SENSORS, VALVES, TRUTH)
#: The longest run a TrialInfo may announce: nodes size their per-run state by it, and a
#: bag's TrialInfo that says more is not taken (``bags.sample_coverage``).
MAX_RUN_SAMPLES = 1_000_000
#: The topics with one message per sample of a run (``trial_id``, ``sample_index``).
PER_SAMPLE_TOPICS: tuple[Topic, ...] = (
    SENSORS,
    VALVES,
    TRUTH,
    INPUTS,
    DETECTION_PROVISIONAL,
    DETECTION,
    CLASSIFICATION,
    STATE,
)
#: Every topic of the graph.
TOPICS: tuple[Topic, ...] = (
    *TELEMETRY_TOPICS,
    DETECTION,
    DETECTION_PROVISIONAL,
    CLASSIFICATION,
    INPUTS,
    STATE,
    READY,
    DIAGNOSTICS,
    CLOCK,
)


def topic_by_name(name: str) -> Topic:
    """The project topic called ``name``; ValueError listing the known ones otherwise."""
    for topic in TOPICS:
        if topic.name == name:
            return topic
    known = ", ".join(t.name for t in TOPICS)
    raise ValueError(f"unknown topic {name!r}; the project's topics are {known}")


def msg_dir() -> Path:
    """The folder holding propanom_msgs' .msg files.

    The installed package puts them in ``<prefix>/share/propanom_msgs/msg``; a source checkout
    has them in ``src/propanom_msgs/msg``. Both hold the same files.
    """
    candidates = [
        Path(sys.prefix) / "share" / MSG_PACKAGE / "msg",
        Path(__file__).resolve().parents[1] / MSG_PACKAGE / "msg",
    ]
    for candidate in candidates:
        if (candidate / "SensorFrame.msg").is_file():
            return candidate
    raise FileNotFoundError(
        f"no {MSG_PACKAGE} .msg files found in {', '.join(map(str, candidates))}; "
        "run `make` to build and install propanom_msgs"
    )


@functools.cache
def typestore() -> Typestore:
    """The Jazzy typestore with propanom_msgs' types registered (built once per process)."""
    store = get_typestore(Stores.ROS2_JAZZY)
    folder = msg_dir()
    types = {}
    for name in MSG_TYPES:
        text = (folder / f"{name}.msg").read_text()
        types.update(get_types_from_msg(text, f"{MSG_PACKAGE}/msg/{name}"))
    store.register(types)
    return store


@functools.cache
def _definition_store(msgtype: str, definition: str) -> Typestore:
    store = get_typestore(Stores.ROS2_JAZZY)
    store.register(get_types_from_msg(definition, msgtype))
    return store


def decoding_typestore(msgtype: str, definition: str) -> Typestore:
    """The typestore that decodes a bag's messages of ``msgtype`` written with ``definition``.

    ``definition`` is the ros2msg text a bag embeds for the type (``conn.msgdef.data``). Where
    it is the installed definition (same RIHS01 type hash), or the bag embeds none, this is
    :func:`typestore`; where it differs (a bag written before a message gained fields, e.g.
    ValveStates before its limit switches and events), a Jazzy store holding the bag's own
    definition, so the old bytes decode as what they are. Raises ValueError for a definition
    that does not parse.
    """
    store = typestore()
    if not definition or msgtype not in store.fielddefs:
        return store
    try:
        theirs = _definition_store(msgtype, definition)
    except Exception as exc:  # rosbags raises its own parse errors
        raise ValueError(f"{msgtype}: bad embedded definition ({exc})") from None
    if theirs.hash_rihs01(msgtype) == store.hash_rihs01(msgtype):
        return store
    return theirs
