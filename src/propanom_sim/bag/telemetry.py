"""Trials as the project's topics: one codec for generated bags, the sim node and bag readers.

A run's per-sample messages (SensorFrame, ValveStates, AnomalyTruth) have the same byte
layout at every sample, because their strings and array lengths do not change within a run.
:class:`FixedLayout` finds the offsets of the numeric fields once, from one message serialized
by the rosbags typestore, and then encodes or decodes all samples of a run with numpy: no
Python loop per message. The generator writes these bytes into bags, the sim node publishes
the same bytes, and the bag reader decodes them back, so generated, live and replayed runs are
byte-identical on the wire. ValveStates also carries the discrete events of its sample, so its
size varies with their number: it is encoded and decoded in groups of equal event count, one
fixed layout per count (:func:`encode_valves`).

The valve telemetry of decoded messages (rclpy or rosbags objects) converts here too:
:func:`events_of` (one message's events in the form ``ValveFeatureExtractor.push`` takes),
:func:`valve_telemetry_of` (a run's messages to a ``ValveTelemetry``) and
:class:`ValveFeatureStream` (per-message valve features for a node).
"""

from __future__ import annotations

import json
import math
from collections.abc import Iterable, Iterator, Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from propanom_sim import catalog
from propanom_sim.ros import interfaces
from propanom_sim.twin.instruments import ValveTelemetry

NS_PER_S = 1_000_000_000

#: Field paths of the per-sample messages that vary from sample to sample, with numpy dtypes.
_HEADER_FIELDS: dict[str, str] = {
    "header.stamp.sec": "<i4",
    "header.stamp.nanosec": "<u4",
    "sample_index": "<u4",
    "elapsed": "<f8",
}


def _set(msg: Any, path: str, value: Any) -> None:
    *parents, leaf = path.split(".")
    for name in parents:
        msg = getattr(msg, name)
    setattr(msg, leaf, value)


class FixedLayout:
    """Vectorised CDR encoding and decoding of a message type whose layout is fixed per run.

    ``template`` is a rosbags message with every string and sequence length as in the run;
    ``fields`` maps a field path (``"values"``, ``"header.stamp.sec"``) to a numpy dtype and
    an element count (0 for a scalar). Each field's offset is found by serializing the
    template with that field set to a marker whose bytes are all non-zero and diffing against
    the template's own bytes: exact, and independent of CDR alignment rules. ``known`` gives
    offsets already found in a layout whose bytes up to those fields are the same (fields
    before the first array whose length differs), which skips their markers.
    """

    def __init__(
        self,
        msgtype: str,
        template: Any,
        fields: Mapping[str, tuple[str, int]],
        store: Any = None,
        known: Mapping[str, int] | None = None,
    ):
        self.msgtype = msgtype
        self.fields = dict(fields)
        store = interfaces.typestore() if store is None else store
        known = dict(known or {})
        for path, (dtype, count) in self.fields.items():
            _set(template, path, _zeros(dtype, count))
        base = np.frombuffer(bytes(store.serialize_cdr(template, msgtype)), dtype=np.uint8)
        self.template = base.copy()
        self.size = len(base)
        self.offsets: dict[str, int] = {}
        self._constant = np.ones(self.size, dtype=bool)
        for path, (dtype, count) in self.fields.items():
            if path in known:  # the same place as in a layout of the same message prefix
                at, width = known[path], np.dtype(dtype).itemsize * max(count, 1)
                self.offsets[path] = at
                self._constant[at : at + width] = False
                continue
            _set(template, path, _marker(dtype, count))
            blob = np.frombuffer(bytes(store.serialize_cdr(template, msgtype)), dtype=np.uint8)
            _set(template, path, _zeros(dtype, count))
            changed = np.flatnonzero(blob != base)
            width = np.dtype(dtype).itemsize * max(count, 1)
            if len(blob) != self.size or len(changed) != width:
                raise RuntimeError(f"{msgtype}.{path} does not have a fixed place in the CDR")
            at = int(changed[0])
            self.offsets[path] = at
            self._constant[at : at + width] = False

    def encode(self, columns: Mapping[str, np.ndarray]) -> np.ndarray:
        """CDR bytes of n messages as an (n, size) uint8 array; columns are (n,) or (n, k)."""
        n = len(next(iter(columns.values())))
        out = np.tile(self.template, (n, 1))
        for path, (dtype, count) in self.fields.items():
            col = np.ascontiguousarray(columns[path], dtype=dtype).reshape(n, max(count, 1))
            at = self.offsets[path]
            out[:, at : at + col.itemsize * col.shape[1]] = col.view(np.uint8)
        return out

    def matches(self, blob: bytes | memoryview) -> bool:
        """Whether a message has this layout (same size, same strings and lengths)."""
        if len(blob) != self.size:
            return False
        data = np.frombuffer(blob, dtype=np.uint8)
        return bool(np.array_equal(data[self._constant], self.template[self._constant]))

    def decode(self, blobs: np.ndarray) -> dict[str, np.ndarray]:
        """Field columns from an (n, size) uint8 array of messages that all match()."""
        out = {}
        for path, (dtype, count) in self.fields.items():
            at = self.offsets[path]
            width = np.dtype(dtype).itemsize * max(count, 1)
            col = np.ascontiguousarray(blobs[:, at : at + width]).view(dtype)
            out[path] = col if count else col[:, 0]
        return out


def _zeros(dtype: str, count: int) -> Any:
    value = np.zeros(max(count, 1), dtype=dtype)
    return value if count else value[0].item()


def _marker(dtype: str, count: int) -> Any:
    """A value whose every byte is non-zero: 0x7f repeated (1 for booleans)."""
    kind = np.dtype(dtype)
    raw = np.full(kind.itemsize * max(count, 1), 1 if kind.kind == "b" else 0x7F, np.uint8)
    value = raw.view(kind)
    return value if count else value[0].item()


def _header_fields() -> dict[str, tuple[str, int]]:
    return {path: (dtype, 0) for path, dtype in _HEADER_FIELDS.items()}


def _header(frame_id: str, store: Any = None) -> Any:
    store = interfaces.typestore() if store is None else store
    Header = store.types["std_msgs/msg/Header"]
    Time = store.types["builtin_interfaces/msg/Time"]
    return Header(stamp=Time(sec=0, nanosec=0), frame_id=frame_id)


def sensor_layout(
    trial_id: str, frame_id: str = "", channels: Sequence[str] = catalog.CHANNELS
) -> FixedLayout:
    """Layout of a run's SensorFrame messages."""
    SensorFrame = interfaces.typestore().types[interfaces.SENSORS.msgtype]
    template = SensorFrame(
        header=_header(frame_id),
        trial_id=trial_id,
        sample_index=0,
        elapsed=0.0,
        channel_names=list(channels),
        values=np.zeros(len(channels)),
    )
    fields = {**_header_fields(), "values": ("<f8", len(channels))}
    return FixedLayout(interfaces.SENSORS.msgtype, template, fields)


def has_valve_telemetry_fields(store: Any = None) -> bool:
    """Whether a typestore's ValveStates has the limit-switch and event fields (bags written
    before they were added decode with the bag's own, older definition, which has not)."""
    store = interfaces.typestore() if store is None else store
    _consts, fields = store.fielddefs[interfaces.VALVES.msgtype]
    return any(name == "open_switch" for name, _ in fields)


def valve_layout(
    trial_id: str,
    frame_id: str = "",
    valves: Sequence[str] = catalog.VALVES,
    *,
    switches: bool = True,
    n_events: int = 0,
    store: Any = None,
    prefix: FixedLayout | None = None,
) -> FixedLayout:
    """Layout of a run's ValveStates messages that carry ``n_events`` events.

    ``switches``: the messages carry one open and one closed limit-switch state per valve
    (False: the arrays are empty, a source without that telemetry). The event arrays make the
    size vary with the number of events, so a run has one layout per event count (most
    samples carry none). ``store``: a typestore whose ValveStates lacks the telemetry fields
    (:func:`has_valve_telemetry_fields`) gives the layout of the older messages. ``prefix``:
    the layout of the same run's messages with another event count (same ``switches`` and
    ``store``); the fields before the event arrays, which come last, keep its offsets.
    """
    store = interfaces.typestore() if store is None else store
    ValveStates = store.types[interfaces.VALVES.msgtype]
    n = len(valves)
    extra: dict[str, Any] = {}
    fields = {
        **_header_fields(),
        "commanded_open": ("?", n),
        "position": ("<f8", n),
        "lrv_lockup": ("?", 0),
    }
    if has_valve_telemetry_fields(store):
        m = n if switches else 0
        extra = {
            "open_switch": np.zeros(m, dtype=bool),
            "closed_switch": np.zeros(m, dtype=bool),
            "event_elapsed": np.zeros(n_events),
            "event_valve": np.zeros(n_events, dtype=np.uint8),
            "event_kind": np.zeros(n_events, dtype=np.uint8),
        }
        if m:
            fields.update({"open_switch": ("?", m), "closed_switch": ("?", m)})
        if n_events:
            fields.update(
                {
                    "event_elapsed": ("<f8", n_events),
                    "event_valve": ("u1", n_events),
                    "event_kind": ("u1", n_events),
                }
            )
    elif switches or n_events:
        raise ValueError("this ValveStates definition has no limit-switch or event fields")
    template = ValveStates(
        header=_header(frame_id, store),
        trial_id=trial_id,
        sample_index=0,
        elapsed=0.0,
        valve_names=list(valves),
        commanded_open=np.zeros(n, dtype=bool),
        position=np.zeros(n),
        lrv_lockup=False,
        **extra,
    )
    known = None
    if prefix is not None:
        known = {k: v for k, v in prefix.offsets.items() if not k.startswith("event_")}
    return FixedLayout(interfaces.VALVES.msgtype, template, fields, store, known)


def encode_valves(
    trial_id: str,
    frame_id: str,
    common: Mapping[str, np.ndarray],
    valve_command: np.ndarray,
    valve_position: np.ndarray,
    lrv_lockup: np.ndarray,
    instruments: ValveTelemetry | None,
) -> list[bytes]:
    """A run's ValveStates messages, one per sample (``common``: the header columns).

    With ``instruments`` every message carries the switch states and the events of its
    sample (:meth:`ValveTelemetry.sample_events`); without, the telemetry arrays are empty.
    Samples are encoded in groups of equal event count, one fixed layout per group.
    """
    n = len(common["sample_index"])
    base = {
        **common,
        "commanded_open": valve_command,
        "position": valve_position,
        "lrv_lockup": lrv_lockup,
    }
    if instruments is None:
        blobs = valve_layout(trial_id, frame_id, switches=False).encode(base)
        return [b.tobytes() for b in blobs]
    if instruments.n_samples != n:
        raise ValueError(f"valve telemetry has {instruments.n_samples} samples, the run {n}")
    bounds = np.searchsorted(instruments.event_sample, np.arange(n + 1))
    counts = np.diff(bounds)
    out: list[bytes] = [b""] * n
    first = None
    for e in np.unique(counts).tolist():
        rows = np.flatnonzero(counts == e)
        cols = {k: np.asarray(v)[rows] for k, v in base.items()}
        cols["open_switch"] = instruments.open_switch[rows]
        cols["closed_switch"] = instruments.closed_switch[rows]
        if e:
            at = bounds[rows][:, None] + np.arange(e)
            cols["event_elapsed"] = instruments.event_time[at]
            cols["event_valve"] = instruments.event_valve[at]
            cols["event_kind"] = instruments.event_kind[at]
        layout = valve_layout(trial_id, frame_id, n_events=e, prefix=first)
        first = first or layout
        blobs = layout.encode(cols)
        for r, blob in zip(rows.tolist(), blobs, strict=True):
            out[r] = blob.tobytes()
    return out


def upgrade_valve_states(raw: bytes | memoryview, store: Any) -> bytes:
    """An older ValveStates (CDR decoded with ``store``, the bag's own definition) as CDR of
    the installed type: the same values, with empty limit-switch and event arrays (the
    telemetry is absent, not invented). The player publishes old bags' valve states this way.
    """
    old = store.deserialize_cdr(bytes(raw), interfaces.VALVES.msgtype)
    cur = interfaces.typestore()
    Time = cur.types["builtin_interfaces/msg/Time"]
    Header = cur.types["std_msgs/msg/Header"]
    msg = cur.types[interfaces.VALVES.msgtype](
        header=Header(
            stamp=Time(sec=old.header.stamp.sec, nanosec=old.header.stamp.nanosec),
            frame_id=old.header.frame_id,
        ),
        trial_id=old.trial_id,
        sample_index=old.sample_index,
        elapsed=old.elapsed,
        valve_names=list(old.valve_names),
        commanded_open=np.asarray(old.commanded_open, dtype=bool),
        position=np.asarray(old.position, dtype=np.float64),
        lrv_lockup=bool(old.lrv_lockup),
        open_switch=np.zeros(0, dtype=bool),
        closed_switch=np.zeros(0, dtype=bool),
        event_elapsed=np.zeros(0),
        event_valve=np.zeros(0, dtype=np.uint8),
        event_kind=np.zeros(0, dtype=np.uint8),
    )
    return bytes(cur.serialize_cdr(msg, interfaces.VALVES.msgtype))


def has_switches(msg: Any) -> bool:
    """Whether a decoded ValveStates (rclpy or rosbags) carries limit-switch telemetry."""
    n = len(msg.valve_names)
    return n > 0 and len(getattr(msg, "open_switch", ())) == n == len(msg.closed_switch)


def events_of(msg: Any) -> list[tuple[float, int, int]]:
    """The discrete events a decoded ValveStates carries: (s since start, valve, kind) each.

    The form :meth:`ValveFeatureExtractor.push` takes; empty for a message without events
    (and for one decoded with a definition older than the event fields).
    """
    times = getattr(msg, "event_elapsed", ())
    return [
        (float(t), int(v), int(k))
        for t, v, k in zip(times, msg.event_valve, msg.event_kind, strict=True)
    ]


def valve_telemetry_of(msgs: Sequence[Any]) -> ValveTelemetry | None:
    """A run's :class:`ValveTelemetry` from its decoded ValveStates messages, in sample order.

    None when any message lacks the limit-switch telemetry (a source without it, or a bag
    written before ValveStates carried it): absent, never invented.
    """
    if not msgs or not all(has_switches(m) for m in msgs):
        return None
    events = [(e, k) for k, m in enumerate(msgs) for e in events_of(m)]
    return ValveTelemetry(
        time=np.array([m.elapsed for m in msgs], dtype=np.float64),
        open_switch=np.array([list(m.open_switch) for m in msgs], dtype=bool),
        closed_switch=np.array([list(m.closed_switch) for m in msgs], dtype=bool),
        commanded_open=np.array([list(m.commanded_open) for m in msgs], dtype=bool),
        lrv_lockup=np.array([bool(m.lrv_lockup) for m in msgs], dtype=bool),
        event_time=np.array([e[0] for e, _ in events], dtype=np.float64),
        event_valve=np.array([e[1] for e, _ in events], dtype=np.uint8),
        event_kind=np.array([e[2] for e, _ in events], dtype=np.uint8),
        event_sample=np.array([k for _, k in events], dtype=np.int64),
    )


class ValveFeatureStream:
    """Valve features (catalog.VALVE_FEATURES) from ValveStates messages, one at a time.

    For a node: ``push(msg, sensors)`` with each decoded ValveStates (rclpy or rosbags) and
    the sensor values of the same sample (catalog.CHANNELS order, SI, the SensorFrame values
    as received, float64) returns the (31,) features of that sample, or None for a message
    without limit-switch telemetry, strokes measured against ``reference`` (a
    ``StrokeReference``; None: the twin design's prior). A new ``trial_id`` starts a new run.
    The same numbers as
    the batch path (:func:`propanom_sim.twin.valve_features.valve_features` of
    :func:`valve_telemetry_of` the same messages), because both run
    :class:`~propanom_sim.twin.valve_features.ValveFeatureExtractor`.
    """

    def __init__(self, reference: Any = None) -> None:
        from propanom_sim.twin.valve_features import ValveFeatureExtractor

        #: The StrokeReference strokes are measured against (None: the twin design's prior).
        self.extractor = ValveFeatureExtractor(reference)
        self.trial_id: str | None = None

    def reset(self) -> None:
        self.extractor.reset()
        self.trial_id = None

    @property
    def checks(self) -> np.ndarray:
        """The switch checks of the last sample (catalog.SWITCH_CHECKS)."""
        return self.extractor.checks

    def push_lost(self, elapsed: float, sensors: Sequence[float]) -> np.ndarray:
        """The (31,) features of a sample whose ValveStates never arrived (held)."""
        return self.extractor.push_lost(elapsed, np.asarray(sensors, dtype=np.float64))

    def push(self, msg: Any, sensors: Sequence[float]) -> np.ndarray | None:
        if not has_switches(msg):
            return None
        if msg.trial_id != self.trial_id:
            self.extractor.reset()
            self.trial_id = msg.trial_id
        return self.extractor.push(
            float(msg.elapsed),
            np.asarray(sensors, dtype=np.float64),
            np.asarray(msg.open_switch, dtype=bool),
            np.asarray(msg.closed_switch, dtype=bool),
            np.asarray(msg.commanded_open, dtype=bool),
            bool(msg.lrv_lockup),
            events_of(msg),
        )


def valve_features_of(msgs: Sequence[Any], sensors: np.ndarray) -> np.ndarray | None:
    """(T, 31) valve features of one run's ValveStates messages and its (T, 7) sensor values
    (catalog.CHANNELS order, SI).

    :class:`ValveFeatureStream` over the messages; None if any lacks the telemetry.
    """
    if not msgs or not all(has_switches(m) for m in msgs):
        return None
    sensors = np.asarray(sensors, dtype=np.float64)
    if sensors.shape != (len(msgs), len(catalog.CHANNELS)):
        raise ValueError(
            f"{len(msgs)} messages need ({len(msgs)}, {len(catalog.CHANNELS)}) sensor values, "
            f"got {sensors.shape}"
        )
    stream = ValveFeatureStream()
    rows = [stream.push(m, p) for m, p in zip(msgs, sensors, strict=True)]
    return np.array(rows, dtype=np.float64)


def truth_layout(trial_id: str, class_id: int, frame_id: str = "") -> FixedLayout:
    """Layout of a run's AnomalyTruth messages for one class (class_name fixes the size)."""
    AnomalyTruth = interfaces.typestore().types[interfaces.TRUTH.msgtype]
    template = AnomalyTruth(
        header=_header(frame_id),
        trial_id=trial_id,
        sample_index=0,
        elapsed=0.0,
        class_id=class_id,
        class_name=catalog.class_name(class_id),
    )
    return FixedLayout(interfaces.TRUTH.msgtype, template, _header_fields())


def stamps(start_ns: int, elapsed: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Header stamps (sec, nanosec) and bag timestamps (ns) for samples at ``elapsed`` s."""
    t_ns = start_ns + np.round(np.asarray(elapsed) * NS_PER_S).astype(np.int64)
    return (t_ns // NS_PER_S).astype(np.int32), (t_ns % NS_PER_S).astype(np.uint32), t_ns


def settings_pairs(values: Mapping[str, Any], prefix: str = "") -> list[tuple[str, float, str]]:
    """Flatten nested settings into (key, numeric value or NaN, text) triples for TrialInfo."""
    pairs: list[tuple[str, float, str]] = []
    for key, value in values.items():
        name = f"{prefix}{key}"
        if isinstance(value, Mapping):
            pairs.extend(settings_pairs(value, f"{name}."))
        elif isinstance(value, bool | np.bool_):
            pairs.append((name, float(value), str(bool(value)).lower()))
        elif isinstance(value, int | np.integer):
            pairs.append((name, float(value), str(int(value))))
        elif isinstance(value, float | np.floating):
            pairs.append((name, float(value), repr(float(value))))
        elif value is None:
            pairs.append((name, math.nan, ""))
        else:
            pairs.append((name, math.nan, str(value)))
    return pairs


def settings_of_pairs(settings: Iterable[Any]) -> dict[str, Any]:
    """The nested settings that :func:`settings_pairs` flattened, from TrialInfo ``Setting``
    messages (key, value, text): ints from their digits (a 63-bit seed does not survive the
    float value), floats from the value, lists from their text, "" as None."""
    out: dict[str, Any] = {}
    for s in settings:
        *path, name = str(s.key).split(".")
        node = out
        for part in path:
            node = node.setdefault(part, {})
        node[name] = _setting_value(float(s.value), str(s.text))
    return out


def _setting_value(value: float, text: str) -> Any:
    if text in ("true", "false"):
        return text == "true"
    try:
        return int(text)
    except ValueError:
        pass
    if value == value:
        return value
    if text == "":
        return None
    try:
        return json.loads(text)
    except ValueError:
        return text


@dataclass(frozen=True)
class EncodedRun:
    """One run's messages as CDR bytes, in the order a simulator publishes them.

    ``trial_info`` is published once first (transient local), then per sample the sensor
    frame, the valve states and the truth. Timestamps are bag/receive times in ns. Valve
    messages differ in size with the events they carry, truth messages with the class; a
    sample whose valve telemetry was lost (``ValveTelemetry.lost``, an instrument fault)
    has empty valve bytes: it is neither published nor written.
    """

    trial_id: str
    trial_info: bytes
    start_ns: int
    timestamps: np.ndarray  # (n,) int64 ns
    sensors: np.ndarray  # (n, size) uint8
    valves: list[bytes]  # n messages (b"" where lost); their size grows with their events
    truth: list[bytes]  # n messages; nominal and anomalous samples differ in size

    @property
    def n_samples(self) -> int:
        return len(self.timestamps)

    def sample(self, i: int) -> tuple[bytes, bytes, bytes]:
        """The sensor, valve and truth messages of sample i."""
        return self.sensors[i].tobytes(), self.valves[i], self.truth[i]

    def messages(self) -> Iterator[tuple[interfaces.Topic, int, bytes]]:
        """(topic, timestamp ns, CDR bytes) in publish order."""
        yield interfaces.TRIAL, self.start_ns, self.trial_info
        for i in range(self.n_samples):
            t = int(self.timestamps[i])
            sensors, valves, truth = self.sample(i)
            yield interfaces.SENSORS, t, sensors
            if valves:
                yield interfaces.VALVES, t, valves
            yield interfaces.TRUTH, t, truth


def encode_run(
    trial: Any,
    trial_id: str,
    *,
    seed: int,
    settings: Mapping[str, Any],
    start_ns: int,
    frame_id: str = "",
    instruments: ValveTelemetry | None = None,
) -> EncodedRun:
    """Encode a simulated trial (``propanom_sim.twin.simulate`` output) as the project's topics.

    ``instruments``: the run's valve telemetry (``ValveTelemetry.from_trial(trial)``: what
    the generator and the sim node pass), carried by the ValveStates messages; None writes
    them without limit switches and events (a source without that telemetry).
    """
    n = len(trial.time)
    sec, nsec, t_ns = stamps(start_ns, trial.time)
    common = {
        "header.stamp.sec": sec,
        "header.stamp.nanosec": nsec,
        "sample_index": np.arange(n, dtype=np.uint32),
        "elapsed": trial.time,
    }
    sensors = sensor_layout(trial_id, frame_id).encode({**common, "values": trial.sensors})
    valves = encode_valves(
        trial_id,
        frame_id,
        common,
        trial.valve_command,
        trial.valve_position,
        trial.lrv_lockup,
        instruments,
    )
    if instruments is not None and instruments.lost is not None:
        valves = [b"" if lost else v for v, lost in zip(valves, instruments.lost, strict=True)]
    labels = np.asarray(trial.labels)
    by_class = {
        int(k): truth_layout(trial_id, int(k), frame_id).encode(common) for k in np.unique(labels)
    }
    truth = [by_class[int(k)][i].tobytes() for i, k in enumerate(labels)]
    info = trial_info_cdr(trial, trial_id, seed=seed, settings=settings, start_ns=start_ns)
    return EncodedRun(trial_id, info, start_ns, t_ns, sensors, valves, truth)


def trial_info_cdr(
    trial: Any, trial_id: str, *, seed: int, settings: Mapping[str, Any], start_ns: int
) -> bytes:
    """CDR bytes of the run's TrialInfo message."""
    store = interfaces.typestore()
    TrialInfo = store.types[interfaces.TRIAL.msgtype]
    Setting = store.types[f"{interfaces.MSG_PACKAGE}/msg/Setting"]
    Time = store.types["builtin_interfaces/msg/Time"]
    n = len(trial.time)
    period = float(trial.time[1] - trial.time[0]) if n > 1 else 0.0
    class_id = int(trial.class_id)
    start = trial.anomaly_start if class_id else None
    end = trial.anomaly_end if class_id else None
    msg = TrialInfo(
        trial_id=trial_id,
        start=Time(sec=start_ns // NS_PER_S, nanosec=start_ns % NS_PER_S),
        sample_period=period,
        n_samples=n,
        channel_names=list(catalog.CHANNELS),
        channel_units=list(catalog.CHANNEL_UNITS),
        valve_names=list(catalog.VALVES),
        class_id=class_id,
        class_name=catalog.class_name(class_id),
        anomaly_start=math.nan if start is None else float(start),
        anomaly_end=math.nan if end is None else float(end),
        seed=int(seed),
        settings=[Setting(key=k, value=v, text=t) for k, v, t in settings_pairs(settings)],
    )
    return bytes(store.serialize_cdr(msg, interfaces.TRIAL.msgtype))


class ChannelOrder:
    """Column order that maps a frame's channel names onto ``channels`` (cached per list)."""

    def __init__(self, channels: Sequence[str]) -> None:
        self.channels = tuple(channels)
        self._for: tuple[str, ...] | None = None
        self._order: np.ndarray | None = None

    def __call__(self, names: Sequence[str]) -> np.ndarray:
        """The order; ValueError naming what is missing when the names are not a permutation."""
        names = tuple(names)
        if names != self._for:
            self._for = names
            self._order = None
            if len(set(names)) == len(names) and sorted(names) == sorted(self.channels):
                self._order = np.array([names.index(c) for c in self.channels])
        if self._order is None:
            missing = sorted(set(self.channels) - set(names))
            duplicated = sorted({n for n in names if names.count(n) > 1})
            raise ValueError(
                f"channels {list(names)} are not {list(self.channels)}"
                f" (missing {missing}{f', repeated {duplicated}' if duplicated else ''})"
            )
        return self._order
