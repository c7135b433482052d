"""propanom-bag-info: a bag's summary in the layout `ros2 bag info` prints.

The pip wheels bring no ros2cli (and rosbags, mcap, mcap-ros2-support ship no info tool), so
this reads the bag with rosbags: its files, size, storage, duration, start and end, message
count, and per topic the type, count and serialization format, then the QoS profiles the
publishers offered (from metadata.yaml, or from the storage files' own records). It reads a
bag folder with metadata.yaml, a folder of storage files without one, or one ``.mcap`` or
``.db3`` file; mcap and sqlite3 storage alike. A bag it cannot read gives one line and exit 1,
with the way out for a bag cut short (``propanom-bag-recover``, see :func:`bags.unreadable`).
"""

from __future__ import annotations

import sys
import time
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path

from rosbags.interfaces import Qos, QosHistory, QosLiveliness, QosTime
from ruamel.yaml import YAML

from propanom_sim import cli
from propanom_sim.bag import bags

#: Storage ids by file suffix, as rosbag2 names its plugins.
STORAGE_IDS = {".mcap": "mcap", ".db3": "sqlite3"}
#: The column the values start at in `ros2 bag info` (its longest label plus one space).
INDENT = 19


@dataclass
class TopicSummary:
    """One topic of a bag: what `ros2 bag info` lists, and the offered QoS profiles."""

    name: str
    msgtype: str
    count: int
    serialization_format: str = "cdr"
    qos: list[Qos] = field(default_factory=list)

    @property
    def is_service_event(self) -> bool:
        """A service's event topic, which `ros2 bag info` lists as a service, not a topic."""
        return (
            self.name.endswith("/_service_event")
            and "/srv/" in self.msgtype
            and self.msgtype.endswith("_Event")
        )


@dataclass
class BagSummary:
    """A bag's metadata, as `ros2 bag info` reports it (times in ns since the epoch)."""

    path: Path
    files: list[str]
    size: int
    storage_id: str
    ros_distro: str
    start_ns: int
    duration_ns: int
    message_count: int
    topics: list[TopicSummary]

    @property
    def end_ns(self) -> int:
        return self.start_ns + self.duration_ns


def _times(reader) -> tuple[int, int]:
    """(start, duration) as rosbag2 records them; rosbags' end time is one past the last."""
    if not reader.message_count:
        return 0, 0
    return reader.start_time, reader.end_time - 1 - reader.start_time


def _topics(readers: Sequence) -> list[TopicSummary]:
    """Topics in the order the bag lists them, merged over files, counts summed."""
    topics: dict[tuple[str, str], TopicSummary] = {}
    for reader in readers:
        for conn in reader.connections:
            ext = conn.ext
            key = (conn.topic, conn.msgtype)
            topic = topics.setdefault(
                key,
                TopicSummary(conn.topic, conn.msgtype, 0, getattr(ext, "serialization_format", "")),
            )
            topic.count += conn.msgcount
            for qos in getattr(ext, "offered_qos_profiles", None) or []:
                if qos not in topic.qos:
                    topic.qos.append(qos)
    return list(topics.values())


def _folder_size(path: Path) -> int:
    """The bytes of the files in a bag folder (what rosbag2 reports as the bag size)."""
    return sum(p.stat().st_size for p in path.iterdir() if p.is_file())


def summarize(path: Path) -> BagSummary:
    """The summary of the bag at ``path``; raises :class:`bags.BagError` naming the bag."""
    path = Path(path)
    if not path.exists():
        raise bags.BagError(f"{path}: no such bag (not a file or folder)")
    if path.is_dir() and (path / "metadata.yaml").is_file():
        reader = bags.open_reader(path)
        try:
            info = YAML(typ="safe").load((path / "metadata.yaml").read_text())
            info = info["rosbag2_bagfile_information"]
            start, duration = _times(reader)
            return BagSummary(
                path=path,
                files=[Path(p).name for p in info.get("relative_file_paths", [])],
                size=_folder_size(path),
                storage_id=str(info.get("storage_identifier", "")),
                ros_distro=reader.ros_distro or "unknown",
                start_ns=start,
                duration_ns=duration,
                message_count=reader.message_count,
                topics=_topics([reader]),
            )
        finally:
            reader.close()
    if path.is_dir():
        files = sorted(p for p in path.iterdir() if p.suffix in STORAGE_IDS and p.is_file())
        if not files:
            inner = sorted(p.parent.name for p in path.glob("*/metadata.yaml"))
            if inner:  # a generated set: a folder of bags
                more = ", ..." if len(inner) > 1 else ""
                raise bags.BagError(
                    f"{path}: a folder of {len(inner)} bags, not a bag: "
                    f"give one of them ({path / inner[0]}{more})"
                )
            raise bags.BagError(
                f"{path}: not a rosbag2 bag (no metadata.yaml, no .mcap or .db3 file)"
            )
        size = _folder_size(path)
    else:
        files, size = [path], path.stat().st_size
    readers = []
    try:
        for file in files:
            readers.append(bags.open_reader(file))
        counts = [r.message_count for r in readers]
        spans = [(r.start_time, r.end_time) for r, n in zip(readers, counts, strict=True) if n]
        start = min((s for s, _ in spans), default=0)
        end = max((e for _, e in spans), default=1)
        distros = {r.ros_distro for r in readers} - {None, ""}
        return BagSummary(
            path=path,
            files=[f.name for f in files],
            size=size,
            storage_id=", ".join(dict.fromkeys(STORAGE_IDS[f.suffix] for f in files)),
            ros_distro=", ".join(sorted(distros)) or "unknown",
            start_ns=start,
            duration_ns=end - 1 - start if spans else 0,
            message_count=sum(counts),
            topics=_topics(readers),
        )
    finally:
        for reader in readers:
            reader.close()


def format_size(size: int) -> str:
    """Bytes the way rosbag2 prints them: B, then KiB ... TiB with one decimal."""
    value, units = float(size), ("B", "KiB", "MiB", "GiB", "TiB")
    index = 0
    while value >= 1024 and index < len(units) - 1:
        value /= 1024
        index += 1
    return f"{value:.{0 if index == 0 else 1}f} {units[index]}"


def format_seconds(ns: int) -> str:
    """Seconds with nine decimals, as rosbag2 (Jazzy) prints durations and time stamps."""
    return f"{ns // 1_000_000_000}.{ns % 1_000_000_000:09d}"


def format_time(ns: int) -> str:
    """A time stamp as `ros2 bag info` prints it: local date and time, then epoch seconds."""
    date = time.strftime("%b %e %Y %H:%M:%S", time.localtime(ns // 1_000_000_000))
    return f"{date}.{ns % 1_000_000_000:09d} ({format_seconds(ns)})"


def _is_default(t: QosTime) -> bool:
    """An unset duration: 0 (the rmw default) or rmw's 'infinite'."""
    return (t.sec, t.nsec) == (0, 0) or t.sec >= 2**31 - 1


def format_qos(qos: Qos) -> str:
    """One offered QoS profile: history, depth, reliability, durability, and what is set."""
    parts = [f"History: {qos.history.name.lower()}"]
    if qos.history != QosHistory.KEEP_ALL:
        parts.append(f"Depth: {qos.depth}")
    parts += [
        f"Reliability: {qos.reliability.name.lower()}",
        f"Durability: {qos.durability.name.lower()}",
    ]
    for label, value in (("Deadline", qos.deadline), ("Lifespan", qos.lifespan)):
        if not _is_default(value):
            parts.append(f"{label}: {format_seconds(value.sec * 1_000_000_000 + value.nsec)}s")
    if qos.liveliness not in (QosLiveliness.AUTOMATIC, QosLiveliness.SYSTEM_DEFAULT):
        parts.append(f"Liveliness: {qos.liveliness.name.lower()}")
    if not _is_default(qos.liveliness_lease_duration):
        lease = qos.liveliness_lease_duration
        parts.append(f"Lease: {format_seconds(lease.sec * 1_000_000_000 + lease.nsec)}s")
    return " | ".join(parts)


def _block(label: str, lines: Sequence[str], indent: int = INDENT) -> list[str]:
    """A label and its first line, the other lines under the first (rosbag2's layout)."""
    if not lines:
        return [label]
    return [label + lines[0]] + [" " * indent + line for line in lines[1:]]


def format_summary(summary: BagSummary) -> str:
    """The text `ros2 bag info` prints for this bag, then its topics' offered QoS."""
    topics = [t for t in summary.topics if not t.is_service_event]
    services = [t for t in summary.topics if t.is_service_event]
    out = [""]
    out += _block("Files:             ", summary.files)
    out += [
        f"Bag size:          {format_size(summary.size)}",
        f"Storage id:        {summary.storage_id}",
        f"ROS Distro:        {summary.ros_distro}",
        f"Duration:          {format_seconds(summary.duration_ns)}s",
        f"Start:             {format_time(summary.start_ns)}",
        f"End:               {format_time(summary.end_ns)}",
        f"Messages:          {summary.message_count - sum(s.count for s in services)}",
    ]
    out += _block(
        "Topic information: ",
        [
            f"Topic: {t.name} | Type: {t.msgtype} | Count: {t.count} | "
            f"Serialization Format: {t.serialization_format}"
            for t in topics
        ],
    )
    out.append(f"Service:           {len(services)}")
    out += _block(
        "Service information: ",
        [
            f"Service: {s.name.removesuffix('/_service_event')} | "
            f"Type: {s.msgtype.removesuffix('_Event')} | Event Count: {s.count} | "
            f"Serialization Format: {s.serialization_format}"
            for s in services
        ],
        INDENT + 2,
    )
    qos_lines = [
        f"Topic: {t.name} | {format_qos(q)}" if q else f"Topic: {t.name} | none recorded"
        for t in topics
        for q in (t.qos or [None])
    ]
    out += _block("Offered QoS:       ", qos_lines)
    return "\n".join(out)


def main(argv: Sequence[str] | None = None) -> int:
    """``propanom-bag-info BAG [-t | --samples]``: print a bag's summary, like `ros2 bag
    info` (or its topic names, or how many samples of each run each topic holds)."""
    parser = cli.Parser(prog="propanom-bag-info", description=__doc__.split("\n")[0])
    parser.add_argument("bag", type=Path, help="bag folder, or one .mcap or .db3 file")
    parser.add_argument(
        "-t", "--topic-name", action="store_true", help="only print the topic names"
    )
    parser.add_argument(
        "--samples",
        action="store_true",
        help="per run and per-sample topic, the samples held of the TrialInfo's count",
    )
    args = parser.parse_args(argv)
    try:
        summary = summarize(args.bag)
    except (bags.BagError, OSError) as exc:
        print(f"propanom-bag-info: error: {exc}", file=sys.stderr)
        return 1
    if args.topic_name:
        for topic in summary.topics:
            if not topic.is_service_event:
                print(topic.name)
    elif args.samples:
        for coverage in bags.sample_coverage(args.bag):
            print(coverage.line())
    else:
        print(format_summary(summary))
    return 0


if __name__ == "__main__":
    sys.exit(main())
