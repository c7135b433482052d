"""A rosbag2 (mcap storage) writer for live recording: durable every second, split, compressed.

rosbags writes bags only on close; a recorder must survive SIGKILL and a power cut. This
writer uses the ``mcap`` library (chunk compression zstd or lz4) and finishes the open chunk
and fsyncs the file on :meth:`flush`, which the recorder calls once a second, so a killed
recorder loses at most the last second. :meth:`close` writes each file's summary and the bag's
``metadata.yaml`` in rosbag2's version-9 layout, so ``ros2 bag info``, rosbags and Foxglove open
the result. :func:`recover` turns the files a killed recorder left into a complete bag.
"""

from __future__ import annotations

import os
import struct
from collections.abc import Sequence
from dataclasses import dataclass, field
from io import StringIO
from pathlib import Path

from mcap.writer import CompressionType, Writer
from rosbags.interfaces import Qos
from rosbags.rosbag2.metadata import dump_qos_v9
from ruamel.yaml import YAML

from propanom_sim.ros import interfaces

COMPRESSION = {
    None: CompressionType.NONE,
    "": CompressionType.NONE,
    "none": CompressionType.NONE,
    "zstd": CompressionType.ZSTD,
    "lz4": CompressionType.LZ4,
}
METADATA_VERSION = 9


@dataclass
class _TopicInfo:
    name: str
    msgtype: str
    qos: list[Qos]
    count: int = 0
    schema_text: str = ""
    type_hash: str = ""


@dataclass
class _FileInfo:
    path: Path
    start_ns: int = 2**63 - 1
    end_ns: int = 0
    count: int = 0
    size: int = 0
    channels: dict[str, int] = field(default_factory=dict)


def _qos_yaml(qos: Sequence[Qos]) -> str:
    stream = StringIO()
    YAML(typ="safe").dump(dump_qos_v9(list(qos)), stream)
    return stream.getvalue().strip()


def describe_type(msgtype: str) -> tuple[str, str]:
    """(ros2msg definition with dependencies, RIHS01 hash) from the project's typestore.

    Types the store does not know are recorded with an empty definition and hash: their bytes
    are kept, but readers cannot decode them without the type.
    """
    store = interfaces.typestore()
    if msgtype not in store.fielddefs:
        return "", ""
    text, _md5 = store.generate_msgdef(msgtype, ros_version=2)
    return text, store.hash_rihs01(msgtype)


class BagWriter:
    """Append messages to a new rosbag2 bag at ``path``; see the module docstring."""

    def __init__(
        self,
        path: Path,
        *,
        compression: str | None = None,
        split_duration_s: float | None = None,
        split_size_bytes: int | None = None,
    ) -> None:
        self.path = Path(path)
        if self.path.exists():
            raise FileExistsError(f"{self.path} exists: choose a new bag name")
        if compression not in COMPRESSION:
            raise ValueError(f"compression must be one of zstd, lz4, none; got {compression!r}")
        self.path.mkdir(parents=True)
        self.compression = compression or ""
        self.split_duration_ns = int(split_duration_s * 1e9) if split_duration_s else None
        self.split_size = split_size_bytes
        self.topics: dict[str, _TopicInfo] = {}
        self.files: list[_FileInfo] = []
        self._writer: Writer | None = None
        self._stream = None
        self._schemas: dict[str, int] = {}
        self._open_file()

    # -- files ----------------------------------------------------------------------------
    def _open_file(self) -> None:
        index = len(self.files)
        path = self.path / f"{self.path.name}_{index}.mcap"
        self._stream = path.open("wb")
        self._writer = Writer(self._stream, compression=COMPRESSION[self.compression or None])
        self._writer.start(profile="ros2", library="propanom-record (mcap)")
        self._schemas = {}
        self._pending = 0
        self.files.append(_FileInfo(path))
        for topic in self.topics.values():
            self._register(topic)

    def _register(self, topic: _TopicInfo) -> None:
        assert self._writer is not None
        if topic.msgtype not in self._schemas:
            self._schemas[topic.msgtype] = self._writer.register_schema(
                topic.msgtype, "ros2msg", topic.schema_text.encode()
            )
        channel = self._writer.register_channel(
            topic.name,
            "cdr",
            self._schemas[topic.msgtype],
            {"offered_qos_profiles": _qos_yaml(topic.qos)},
        )
        self.files[-1].channels[topic.name] = channel

    def _finish_file(self) -> None:
        assert self._writer is not None and self._stream is not None
        self._writer.finish()
        self._stream.flush()
        os.fsync(self._stream.fileno())
        self.files[-1].size = self._stream.tell()
        self._stream.close()
        self._writer = None

    def _maybe_split(self, timestamp_ns: int) -> None:
        current = self.files[-1]
        if not current.count:
            return
        too_long = (
            self.split_duration_ns and timestamp_ns - current.start_ns >= self.split_duration_ns
        )
        # On-disk size plus what the open chunk holds uncompressed: a conservative estimate.
        too_big = self.split_size and self._stream.tell() + self._pending >= self.split_size
        if too_long or too_big:
            self._finish_file()
            self._open_file()

    # -- messages -------------------------------------------------------------------------
    def add_topic(self, name: str, msgtype: str, qos: Sequence[Qos] = ()) -> None:
        """Declare a topic before writing its messages (idempotent)."""
        if name in self.topics:
            return
        text, type_hash = describe_type(msgtype)
        topic = _TopicInfo(name, msgtype, list(qos), schema_text=text, type_hash=type_hash)
        self.topics[name] = topic
        self._register(topic)

    def write(self, topic: str, timestamp_ns: int, data: bytes) -> None:
        """Write one serialized (CDR) message received at ``timestamp_ns``."""
        self._maybe_split(timestamp_ns)
        info = self.files[-1]
        assert self._writer is not None
        self._writer.add_message(info.channels[topic], timestamp_ns, data, timestamp_ns)
        self._pending += len(data)
        info.count += 1
        info.start_ns = min(info.start_ns, timestamp_ns)
        info.end_ns = max(info.end_ns, timestamp_ns)
        self.topics[topic].count += 1

    def flush(self) -> None:
        """Finish the open chunk and push it to the disk (fsync)."""
        if self._writer is None:
            return
        self._writer.flush()
        os.fsync(self._stream.fileno())
        self._pending = 0

    def close(self) -> None:
        """Finish the last file and write metadata.yaml."""
        if self._writer is not None:
            self._finish_file()
        write_metadata(self.path, self.files, self.topics.values(), self.compression)

    @property
    def message_count(self) -> int:
        return sum(f.count for f in self.files)


def write_metadata(bag: Path, files: Sequence[_FileInfo], topics, compression: str = "") -> Path:
    """metadata.yaml as rosbag2 (Jazzy, version 9) writes it for an mcap bag."""
    files = [f for f in files if f.count or len(files) == 1]
    start = min((f.start_ns for f in files if f.count), default=0)
    end = max((f.end_ns for f in files if f.count), default=0)
    info = {
        "version": METADATA_VERSION,
        "storage_identifier": "mcap",
        "duration": {"nanoseconds": max(0, end - start)},
        "starting_time": {"nanoseconds_since_epoch": start},
        "message_count": sum(f.count for f in files),
        "topics_with_message_count": [
            {
                "topic_metadata": {
                    "name": t.name,
                    "type": t.msgtype,
                    "serialization_format": "cdr",
                    "offered_qos_profiles": dump_qos_v9(list(t.qos)),
                    "type_description_hash": t.type_hash,
                },
                "message_count": t.count,
            }
            for t in topics
        ],
        "compression_format": "",
        "compression_mode": "",
        "relative_file_paths": [f.path.name for f in files],
        "files": [
            {
                "path": f.path.name,
                "starting_time": {"nanoseconds_since_epoch": f.start_ns if f.count else 0},
                "duration": {"nanoseconds": max(0, f.end_ns - f.start_ns) if f.count else 0},
                "message_count": f.count,
            }
            for f in files
        ],
        "custom_data": {"recorder": "propanom-record", "chunk_compression": compression or "none"},
        "ros_distro": "jazzy",
    }
    for f in [f for f in files if not f.count and len(files) > 1]:
        f.path.unlink(missing_ok=True)
    yaml = YAML(typ="safe")
    yaml.default_flow_style = False
    stream = StringIO()
    yaml.dump({"rosbag2_bagfile_information": info}, stream)
    out = bag / "metadata.yaml"
    tmp = out.with_suffix(".yaml.tmp")
    tmp.write_text(stream.getvalue())
    tmp.replace(out)
    return out


def recover(bag: Path) -> tuple[int, list[str]]:
    """Rebuild a bag left by a killed recorder; returns (messages recovered, notes).

    Reads every ``.mcap`` file of the bag with the mcap stream reader up to the first damaged
    record, rewrites the readable records into a complete file (chunks, indexes, summary), and
    writes a new metadata.yaml from what was recovered. The originals are kept as ``.damaged``.
    """
    from mcap.exceptions import McapError
    from mcap.records import Channel, Message, Schema
    from mcap.stream_reader import StreamReader
    from rosbags.rosbag2.metadata import parse_qos

    bag = Path(bag)
    files = sorted(bag.glob("*.mcap"))
    if not files:
        raise FileNotFoundError(f"{bag}: no .mcap files to recover")
    topics: dict[str, _TopicInfo] = {}
    infos: list[_FileInfo] = []
    notes: list[str] = []
    total = 0
    for path in files:
        damaged = path.with_name(path.name + ".damaged")
        path.replace(damaged)
        schemas: dict[int, Schema] = {}
        channels: dict[int, Channel] = {}
        info = _FileInfo(path)
        with damaged.open("rb") as src, path.open("wb") as dst:
            writer = Writer(dst)
            writer.start(profile="ros2", library="propanom-bag-recover (mcap)")
            out_schema: dict[int, int] = {}
            out_channel: dict[int, int] = {}
            try:
                for record in StreamReader(src, skip_magic=False).records:
                    if isinstance(record, Schema) and record.id not in schemas:
                        schemas[record.id] = record
                        out_schema[record.id] = writer.register_schema(
                            record.name, record.encoding, record.data
                        )
                    elif isinstance(record, Channel) and record.id not in channels:
                        channels[record.id] = record
                        out_channel[record.id] = writer.register_channel(
                            record.topic,
                            record.message_encoding,
                            out_schema.get(record.schema_id, 0),
                            record.metadata,
                        )
                        schema = schemas.get(record.schema_id)
                        if record.topic not in topics:
                            qos_text = record.metadata.get("offered_qos_profiles", "")
                            msgtype = schema.name if schema else ""
                            topics[record.topic] = _TopicInfo(
                                record.topic,
                                msgtype,
                                parse_qos(qos_text) if qos_text else [],
                                type_hash=describe_type(msgtype)[1],
                            )
                    elif isinstance(record, Message):
                        writer.add_message(
                            out_channel[record.channel_id],
                            record.log_time,
                            record.data,
                            record.publish_time,
                            record.sequence,
                        )
                        topics[channels[record.channel_id].topic].count += 1
                        info.count += 1
                        info.start_ns = min(info.start_ns, record.log_time)
                        info.end_ns = max(info.end_ns, record.log_time)
            except (McapError, EOFError, ValueError, KeyError, struct.error) as exc:
                notes.append(f"{path.name}: stopped at a damaged or truncated record ({exc})")
            writer.finish()
        total += info.count
        infos.append(info)
    write_metadata(bag, infos, topics.values())
    return total, notes
