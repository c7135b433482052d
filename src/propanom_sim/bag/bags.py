"""Writing and reading the project's telemetry topics in rosbag2 (mcap) bags.

The generator writes runs with :func:`write_runs`; the dataset converter and the player read
them back with :func:`read_runs`, which decodes all samples of a run at once through the
fixed-layout codec of :mod:`propanom_sim.bag.telemetry` and falls back to per-message decoding for
bags whose messages do not share one layout (recorded by other tools, for example).
"""

from __future__ import annotations

import math
import shlex
from collections import defaultdict
from collections.abc import Iterable, Iterator, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from rosbags.rosbag2 import Reader, StoragePlugin, Writer
from rosbags.rosbag2.enums import CompressionFormat, CompressionMode

from propanom_sim.bag import telemetry
from propanom_sim.errors import BagError
from propanom_sim.ros import interfaces
from propanom_sim.twin.instruments import ValveTelemetry

#: The first and the last 8 bytes of a complete mcap file.
MCAP_MAGIC = b"\x89MCAP0\r\n"


def cut_short(path: Path) -> list[Path]:
    """The mcap files of the bag at ``path`` (a folder, or one file) that stop before their end.

    A complete mcap file ends with the magic it starts with; a killed recorder or an
    interrupted copy leaves a file without it, which rosbags refuses ("File end magic is
    invalid") and ``propanom-bag-recover`` rebuilds from the records that were written.
    Files that do not start like an mcap file are not counted: recovery cannot help them.
    """
    path = Path(path)
    if path.is_dir():
        files = sorted(path.glob("*.mcap"))
    else:
        files = [path] if path.suffix == ".mcap" and path.is_file() else []
    found = []
    for file in files:
        try:
            with file.open("rb") as stream:
                head = stream.read(len(MCAP_MAGIC))
                size = stream.seek(0, 2)
                stream.seek(max(size - len(MCAP_MAGIC), 0))
                tail = stream.read()
        except OSError:
            continue
        complete = size >= 2 * len(MCAP_MAGIC) and tail == MCAP_MAGIC
        if MCAP_MAGIC.startswith(head) and not complete:
            found.append(file)
    return found


def unreadable(
    path: Path, exc: BaseException, what: str = "not a readable rosbag2 bag"
) -> BagError:
    """The error for a bag rosbags cannot read, with the way out for a bag cut short.

    The one place that words it: every tool that opens bags (the player, the dataset
    converter, propanom-bag-info) reports a truncated bag with this line.
    """
    path = Path(path)
    message = f"{path}: {what} ({exc})"
    if cut := cut_short(path):
        bag = path if path.is_dir() else path.parent
        names = ", ".join(f.name for f in cut)
        message += (
            f"; {names} cut short (a killed recorder or an incomplete copy): "
            f"`propanom-bag-recover {shlex.quote(str(bag))}` can make it readable "
            "(it keeps the records written before the cut)"
        )
    return BagError(message)


def open_reader(path: Path) -> Reader:
    """An open rosbags :class:`Reader` on a bag folder or storage file.

    Raises :class:`BagError` (see :func:`unreadable`) for anything rosbags cannot open.
    """
    try:
        reader = Reader(Path(path))
        reader.open()
    except Exception as exc:  # rosbags raises several unrelated types for bad bags
        raise unreadable(path, exc) from exc
    return reader


#: Chunk compressions of written bags: mcap's own zstd chunks (what rosbag2's mcap plugin reads
#: and writes with its zstd presets), about 4.7 times smaller for twin runs at no measurable
#: write cost, or none.
COMPRESSIONS = ("zstd", "none")


def open_writer(path: Path, compression: str = "zstd") -> Writer:
    """A rosbag2 v9 writer with mcap storage (what `ros2 bag record` writes in Jazzy)."""
    if compression not in COMPRESSIONS:
        raise ValueError(
            f"compression must be one of {', '.join(COMPRESSIONS)}; got {compression!r}"
        )
    writer = Writer(path, version=9, storage_plugin=StoragePlugin.MCAP)
    if compression == "zstd":
        writer.set_compression(CompressionMode.STORAGE, CompressionFormat.ZSTD)
    return writer


def add_topics(writer: Writer, topics: Sequence[interfaces.Topic]) -> dict[str, Any]:
    """Add a connection per topic, with the type's definition and the QoS its publisher offers."""
    store = interfaces.typestore()
    return {
        t.name: writer.add_connection(
            t.name, t.msgtype, typestore=store, offered_qos_profiles=[t.qos.to_rosbags()]
        )
        for t in topics
    }


def write_runs(path: Path, runs: Iterable[telemetry.EncodedRun], compression: str = "none") -> int:
    """Write runs into a new bag at ``path``; returns the number of messages written."""
    count = 0
    with open_writer(path, compression) as writer:
        conns = add_topics(writer, interfaces.TELEMETRY_TOPICS)
        for run in runs:
            for topic, timestamp, raw in run.messages():
                writer.write(conns[topic.name], timestamp, raw)
                count += 1
    return count


@dataclass
class DecodedRun:
    """One run's telemetry as arrays, decoded from a bag.

    ``labels`` is None for runs without a truth topic (real telemetry). ``info`` is the
    TrialInfo message (rosbags object) or None if the bag has none for this run.
    ``valve_telemetry`` (limit switches and events) is None where the ValveStates messages
    do not carry it: bags written before ValveStates had those fields, sources without it.
    """

    trial_id: str
    info: Any
    sample_index: np.ndarray  # (n,) uint32
    elapsed: np.ndarray  # (n,) float64 s
    stamp_ns: np.ndarray  # (n,) int64 header stamps
    sensors: np.ndarray  # (n, n_channels) float64 SI
    channel_names: tuple[str, ...]
    valve_names: tuple[str, ...] = ()
    valve_command: np.ndarray | None = None  # (n, n_valves) bool
    valve_position: np.ndarray | None = None  # (n, n_valves) float64
    lrv_lockup: np.ndarray | None = None  # (n,) bool
    valve_telemetry: ValveTelemetry | None = None
    labels: np.ndarray | None = None  # (n,) int
    sources: list[str] = field(default_factory=list)

    @property
    def n_samples(self) -> int:
        return len(self.sample_index)

    @property
    def class_id(self) -> int | None:
        if self.info is None or self.info.class_id == 255:
            return None
        return int(self.info.class_id)


def _stack(raws: list[bytes]) -> np.ndarray | None:
    size = len(raws[0])
    if any(len(r) != size for r in raws):
        return None
    return np.frombuffer(b"".join(raws), dtype=np.uint8).reshape(len(raws), size)


def _decode_fast(layout: telemetry.FixedLayout, raws: list[bytes]) -> dict | None:
    blobs = _stack(raws)
    if blobs is None or blobs.shape[1] != layout.size:
        return None
    if not np.all(blobs[:, layout._constant] == layout.template[layout._constant]):
        return None
    return layout.decode(blobs)


def _decode_slow(msgtype: str, raws: list[bytes], store: Any = None) -> list[Any]:
    store = interfaces.typestore() if store is None else store
    return [store.deserialize_cdr(r, msgtype) for r in raws]


def _sample_columns(msgs: list[Any]) -> dict[str, np.ndarray]:
    return {
        "header.stamp.sec": np.array([m.header.stamp.sec for m in msgs], dtype=np.int32),
        "header.stamp.nanosec": np.array([m.header.stamp.nanosec for m in msgs], dtype=np.uint32),
        "sample_index": np.array([m.sample_index for m in msgs], dtype=np.uint32),
        "elapsed": np.array([m.elapsed for m in msgs], dtype=np.float64),
    }


def _decode_samples(
    layout: telemetry.FixedLayout, raws: list[bytes], slow: Any
) -> dict[str, np.ndarray]:
    """Columns of a topic's messages: the fixed-layout path, else message by message."""
    cols = _decode_fast(layout, raws)
    if cols is None:
        msgs = _decode_slow(layout.msgtype, raws)
        cols = {**_sample_columns(msgs), **slow(msgs)}
    return cols


def _decode_truth(trial_id: str, frame_id: str, info: Any, raws: list[bytes]) -> dict:
    """Truth columns; nominal and anomalous messages differ in size, so decode per size."""
    sizes = np.array([len(r) for r in raws])
    classes = {0} if info is None or info.class_id in (0, 255) else {0, int(info.class_id)}
    out = {
        "sample_index": np.empty(len(raws), np.uint32),
        "class_id": np.full(len(raws), -1, np.int16),
    }
    for class_id in classes:
        layout = telemetry.truth_layout(trial_id, class_id, frame_id)
        rows = np.flatnonzero(sizes == layout.size)
        cols = _decode_fast(layout, [raws[i] for i in rows]) if len(rows) else None
        if cols is not None:
            out["sample_index"][rows] = cols["sample_index"]
            out["class_id"][rows] = class_id
    rest = np.flatnonzero(out["class_id"] < 0)
    if len(rest):
        msgs = _decode_slow(interfaces.TRUTH.msgtype, [raws[i] for i in rest])
        out["sample_index"][rest] = [m.sample_index for m in msgs]
        out["class_id"][rest] = [m.class_id for m in msgs]
    return out


def _decode_valves(
    trial_id: str, frame_id: str, raws: list[bytes], store: Any, where: str
) -> tuple[dict[str, Any], ValveTelemetry | None]:
    """A run's ValveStates columns and its valve telemetry (None where absent).

    Messages are decoded in groups of equal size (the size grows with the events a message
    carries), each group through the fixed layout of its first message's event count, and
    message by message where a group does not match. ``store`` decodes the bag's own
    definition (:func:`interfaces.decoding_typestore`): an older ValveStates has no telemetry.
    """
    n = len(raws)
    first = store.deserialize_cdr(raws[0], interfaces.VALVES.msgtype)
    names = tuple(first.valve_names)
    nv = len(names)
    fields = telemetry.has_valve_telemetry_fields(store)
    cols: dict[str, Any] = {
        "valve_names": names,
        "sample_index": np.empty(n, np.uint32),
        "elapsed": np.empty(n, np.float64),
        "commanded_open": np.empty((n, nv), bool),
        "position": np.empty((n, nv), np.float64),
        "lrv_lockup": np.empty(n, bool),
    }
    switches = {"open_switch": np.zeros((n, nv), bool), "closed_switch": np.zeros((n, nv), bool)}
    complete = fields  # every message carries the switch states
    events: list[tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]] = []  # rows, t, v, k
    sizes = np.array([len(r) for r in raws])
    prefixes: dict[bool, telemetry.FixedLayout] = {}  # layouts by switches, for their offsets
    for size in np.unique(sizes).tolist():
        rows = np.flatnonzero(sizes == size)
        group = [raws[i] for i in rows]
        probe = store.deserialize_cdr(group[0], interfaces.VALVES.msgtype)
        decoded = None
        if tuple(probe.valve_names) == names:
            has = fields and telemetry.has_switches(probe)
            e = len(probe.event_kind) if fields else 0
            layout = telemetry.valve_layout(
                trial_id,
                frame_id,
                names,
                switches=has,
                n_events=e,
                store=store,
                prefix=prefixes.get(has),
            )
            prefixes.setdefault(has, layout)
            decoded = _decode_fast(layout, group)
        if decoded is not None:
            if not has:
                complete = False
            else:
                for key in switches:
                    switches[key][rows] = decoded[key]
            if e:
                events.append(
                    (
                        np.repeat(rows, e),
                        decoded["event_elapsed"].reshape(-1),
                        decoded["event_valve"].reshape(-1),
                        decoded["event_kind"].reshape(-1),
                    )
                )
        else:
            msgs = _decode_slow(interfaces.VALVES.msgtype, group, store)
            if any(tuple(m.valve_names) != names for m in msgs):
                raise BagError(f"{where}: trial {trial_id!r} changes its valve list mid-run")
            decoded = {
                **_sample_columns(msgs),
                "commanded_open": np.array([list(m.commanded_open) for m in msgs], dtype=bool),
                "position": np.array([list(m.position) for m in msgs], dtype=float),
                "lrv_lockup": np.array([m.lrv_lockup for m in msgs], dtype=bool),
            }
            if not (fields and all(telemetry.has_switches(m) for m in msgs)):
                complete = False
            else:
                for key in switches:
                    switches[key][rows] = [list(getattr(m, key)) for m in msgs]
            for r, m in zip(rows.tolist(), msgs, strict=True):
                ev = telemetry.events_of(m)
                if ev:
                    t, v, k = np.array(ev, dtype=np.float64).T
                    events.append((np.full(len(ev), r), t, v, k))
        for key in ("sample_index", "elapsed", "commanded_open", "position", "lrv_lockup"):
            cols[key][rows] = np.asarray(decoded[key]).reshape(cols[key][rows].shape)
    if not complete:
        return cols, None
    if events:
        sample, t, v, k = (np.concatenate(parts) for parts in zip(*events, strict=True))
        order = np.argsort(sample, kind="stable")  # within a message, the order it carries
    else:
        sample = t = v = k = order = np.empty(0, dtype=np.int64)
    return cols, ValveTelemetry(
        time=cols["elapsed"].copy(),
        open_switch=switches["open_switch"],
        closed_switch=switches["closed_switch"],
        commanded_open=cols["commanded_open"].copy(),
        lrv_lockup=cols["lrv_lockup"].copy(),
        event_time=np.asarray(t, dtype=np.float64)[order],
        event_valve=np.asarray(v).astype(np.uint8)[order],
        event_kind=np.asarray(k).astype(np.uint8)[order],
        event_sample=np.asarray(sample).astype(np.int64)[order],
    )


def _decode_run(
    trial_id: str,
    info: Any,
    topics: dict[str, list[bytes]],
    where: str,
    stores: dict[str, Any] | None = None,
) -> DecodedRun:
    sensor_raws = topics.get(interfaces.SENSORS.name, [])
    if not sensor_raws:
        raise BagError(f"{where}: trial {trial_id!r} has no {interfaces.SENSORS.name} messages")
    store = interfaces.typestore()
    first = store.deserialize_cdr(sensor_raws[0], interfaces.SENSORS.msgtype)
    frame_id = first.header.frame_id
    channels = tuple(first.channel_names)

    def sensor_values(msgs: list[Any]) -> dict[str, np.ndarray]:
        if any(tuple(m.channel_names) != channels for m in msgs):
            raise BagError(f"{where}: trial {trial_id!r} changes its channel list mid-run")
        return {"values": np.array([m.values for m in msgs], dtype=float)}

    cols = _decode_samples(
        telemetry.sensor_layout(trial_id, frame_id, channels), sensor_raws, sensor_values
    )
    run = DecodedRun(
        trial_id=trial_id,
        info=info,
        sample_index=cols["sample_index"],
        elapsed=cols["elapsed"],
        stamp_ns=cols["header.stamp.sec"].astype(np.int64) * telemetry.NS_PER_S
        + cols["header.stamp.nanosec"],
        sensors=np.asarray(cols["values"], dtype=np.float64).reshape(len(sensor_raws), -1),
        channel_names=channels,
        sources=[where],
    )

    valve_raws = topics.get(interfaces.VALVES.name, [])
    if valve_raws:
        valve_store = (stores or {}).get(interfaces.VALVES.name) or store
        vcols, run.valve_telemetry = _decode_valves(
            trial_id, frame_id, valve_raws, valve_store, where
        )
        if len(vcols["sample_index"]) < run.n_samples:  # lost ValveStates: said, not refused
            vcols, run.valve_telemetry = _with_lost_valves(run, vcols, run.valve_telemetry)
        _check_aligned(run, vcols["sample_index"], interfaces.VALVES.name, where)
        run.valve_names = vcols["valve_names"]
        run.valve_command = vcols["commanded_open"]
        run.valve_position = vcols["position"]
        run.lrv_lockup = vcols["lrv_lockup"]

    truth_raws = topics.get(interfaces.TRUTH.name, [])
    if truth_raws:
        tcols = _decode_truth(trial_id, frame_id, info, truth_raws)
        _check_aligned(run, tcols["sample_index"], interfaces.TRUTH.name, where)
        run.labels = tcols["class_id"]
    return run


def _with_lost_valves(
    run: DecodedRun, cols: dict[str, Any], valves: ValveTelemetry | None
) -> tuple[dict[str, Any], ValveTelemetry | None]:
    """A run whose ValveStates are missing for some of its sensor samples (the valve
    telemetry lost for a span): its valve columns on every sample, the last message's held
    where one is missing, and its telemetry's ``lost`` mask saying which. Columns whose
    samples are not a subset of the sensors' are returned as they are (and refused)."""
    index = np.asarray(cols["sample_index"])
    rows = np.searchsorted(run.sample_index, index)
    if (
        not len(index)
        or rows.max() >= run.n_samples
        or not np.array_equal(run.sample_index[rows], index)
        or rows[0] != 0
    ):
        return cols, valves
    present = np.zeros(run.n_samples, dtype=bool)
    present[rows] = True
    held = np.maximum.accumulate(np.where(present, np.arange(run.n_samples), 0))
    source = np.searchsorted(rows, held)  # the message each sample takes its columns from
    out = {k: (v if k == "valve_names" else np.asarray(v)[source]) for k, v in cols.items()}
    out["sample_index"] = run.sample_index.copy()
    out["elapsed"] = run.elapsed.copy()
    if valves is None:
        return out, None
    return out, ValveTelemetry(
        time=run.elapsed.copy(),
        open_switch=valves.open_switch[source],
        closed_switch=valves.closed_switch[source],
        commanded_open=valves.commanded_open[source],
        lrv_lockup=valves.lrv_lockup[source],
        event_time=valves.event_time,
        event_valve=valves.event_valve,
        event_kind=valves.event_kind,
        event_sample=rows[valves.event_sample].astype(np.int64),
        lost=~present,
    )


def _check_aligned(run: DecodedRun, index: np.ndarray, topic: str, where: str) -> None:
    if len(index) != run.n_samples or not np.array_equal(index, run.sample_index):
        raise BagError(
            f"{where}: trial {run.trial_id!r}: {topic} has {len(index)} samples, "
            f"{interfaces.SENSORS.name} has {run.n_samples}, or their sample indices differ"
        )


def check_complete(run: DecodedRun, where: str) -> None:
    """Refuse a run with missing, repeated or out-of-order samples (never pad)."""
    expected = run.info.n_samples if run.info is not None else run.n_samples
    index = run.sample_index
    if run.n_samples != expected or not np.array_equal(index, np.arange(expected)):
        missing = np.setdiff1d(np.arange(expected), index)
        detail = f"{len(missing)} missing (first {missing[:5].tolist()})" if len(missing) else ""
        raise BagError(
            f"{where}: trial {run.trial_id!r} has {run.n_samples} of {expected} samples "
            f"in order 0..{expected - 1}" + (f"; {detail}" if detail else "")
        )


def read_runs(path: Path, *, require_complete: bool = True) -> Iterator[DecodedRun]:
    """The runs in one bag, in order of their first message.

    Raises :class:`BagError` naming the bag for a bag that cannot be opened, that has no
    sensor topic, or (with ``require_complete``) a run with missing samples.
    """
    path = Path(path)
    where = str(path)
    store = interfaces.typestore()
    reader = open_reader(path)
    try:
        wanted = {t.name for t in interfaces.TELEMETRY_TOPICS}
        conns = [c for c in reader.connections if c.topic in wanted]
        if not any(c.topic == interfaces.SENSORS.name for c in reader.connections):
            topics = ", ".join(sorted({c.topic for c in reader.connections})) or "none"
            raise BagError(f"{where}: no {interfaces.SENSORS.name} topic (topics: {topics})")
        stores: dict[str, Any] = {}
        for c in conns:
            expected = interfaces.topic_by_name(c.topic).msgtype
            if c.msgtype != expected:
                raise BagError(f"{where}: {c.topic} has type {c.msgtype}, expected {expected}")
            try:
                found = interfaces.decoding_typestore(
                    c.msgtype, getattr(c.msgdef, "data", "") or ""
                )
            except ValueError as exc:
                raise BagError(f"{where}: {c.topic}: {exc}") from None
            if stores.setdefault(c.topic, found) is not found:
                raise BagError(f"{where}: {c.topic} is recorded with two different definitions")
        infos: dict[str, Any] = {}
        per_trial: dict[str, dict[str, list[bytes]]] = {}
        pending: dict[str, list[bytes]] = defaultdict(list)
        order: list[str] = []
        try:
            for conn, _timestamp, raw in reader.messages(connections=conns):
                if conn.topic == interfaces.TRIAL.name:
                    info = store.deserialize_cdr(raw, conn.msgtype)
                    infos[info.trial_id] = info
                    if info.trial_id not in per_trial:
                        per_trial[info.trial_id] = defaultdict(list)
                        order.append(info.trial_id)
                    continue
                pending[conn.topic].append(bytes(raw))
        except Exception as exc:
            raise unreadable(path, exc, "corrupt or truncated bag") from exc
    finally:
        reader.close()

    for topic, raws in pending.items():
        msgtype = interfaces.topic_by_name(topic).msgtype
        groups = _split_by_trial(msgtype, raws)
        for trial_id, group in groups.items():
            if trial_id not in per_trial:
                per_trial[trial_id] = defaultdict(list)
                order.append(trial_id)
            per_trial[trial_id][topic] = group
    for trial_id in order:
        run = _decode_run(trial_id, infos.get(trial_id), per_trial[trial_id], where, stores)
        if require_complete:
            check_complete(run, where)
        yield run


def _split_by_trial(msgtype: str, raws: list[bytes]) -> dict[str, list[bytes]]:
    """Group a topic's messages by trial id, read from the bytes without a full decode."""
    store = interfaces.typestore()
    groups: dict[str, list[bytes]] = defaultdict(list)
    for raw in raws:
        trial_id = _peek_trial_id(raw)
        if trial_id is None:
            trial_id = store.deserialize_cdr(raw, msgtype).trial_id
        groups[trial_id].append(raw)
    return groups


def _peek_trial_id(raw: bytes) -> str | None:
    """trial_id of a per-sample message without decoding it all.

    Every per-sample message starts with a std_msgs/Header (int32 sec, uint32 nanosec, string
    frame_id) followed by ``string trial_id``; CDR strings are a uint32 length (with the NUL)
    and the bytes, 4-aligned after the 4-byte encapsulation header.
    """
    try:
        at = 4 + 8
        n = int.from_bytes(raw[at : at + 4], "little")
        at += 4 + n
        at = 4 + math.ceil((at - 4) / 4) * 4
        n = int.from_bytes(raw[at : at + 4], "little")
        text = bytes(raw[at + 4 : at + 4 + n - 1])
        return text.decode()
    except (UnicodeDecodeError, ValueError):
        return None


@dataclass(frozen=True)
class Coverage:
    """How much of one run one per-sample topic of a bag holds (its TrialInfo's count)."""

    trial_id: str
    topic: str
    present: int
    expected: int
    missing: tuple[int, ...]  # sample indices with no message, in order

    def line(self) -> str:
        """``trial T: /topic N of M samples (K missing: a..b, c)``."""
        text = f"trial {self.trial_id}: {self.topic} {self.present} of {self.expected} samples"
        if self.missing:
            text += f" ({len(self.missing)} missing: {spans(self.missing)})"
        return text


def sample_coverage(path: Path) -> list[Coverage]:
    """Per run (by its TrialInfo) and per per-sample topic the bag has, the samples it
    holds and those it lacks: what a recording missed (a consumer killed and restarted, a
    gap), counted after the fact. Runs without a TrialInfo in the bag are not judged."""
    store = interfaces.typestore()
    reader = open_reader(path)
    try:
        names = {t.name: t for t in (interfaces.TRIAL, *interfaces.PER_SAMPLE_TOPICS)}
        conns = [c for c in reader.connections if c.topic in names]
        expected: dict[str, int] = {}
        seen: dict[tuple[str, str], set[int]] = defaultdict(set)
        for conn, _, raw in reader.messages(connections=conns):
            try:  # a recording keeps whatever came, malformed messages too: those are skipped
                msg = store.deserialize_cdr(raw, conn.msgtype)
            except Exception:
                continue
            if conn.topic == interfaces.TRIAL.name:
                if 1 <= int(msg.n_samples) <= interfaces.MAX_RUN_SAMPLES:  # as the nodes do
                    expected[msg.trial_id] = int(msg.n_samples)
            else:
                seen[(msg.trial_id, conn.topic)].add(int(msg.sample_index))
        topics = [
            t.name for t in interfaces.PER_SAMPLE_TOPICS if any(c.topic == t.name for c in conns)
        ]
    finally:
        reader.close()
    out = []
    for trial_id, n in expected.items():
        for topic in topics:
            got = np.fromiter(seen.get((trial_id, topic), ()), dtype=np.int64)
            missing = np.setdiff1d(np.arange(n), got)
            out.append(Coverage(trial_id, topic, n - len(missing), n, tuple(missing.tolist())))
    return out


def spans(indices: Sequence[int]) -> str:
    """Sorted sample indices as runs: ``[2, 3, 4, 7]`` -> ``"2..4, 7"``."""
    runs: list[list[int]] = []
    for i in indices:
        if runs and i == runs[-1][1] + 1:
            runs[-1][1] = i
        else:
            runs.append([i, i])
    return ", ".join(str(a) if a == b else f"{a}..{b}" for a, b in runs)
