"""Trials as the project's topics: one codec for generated bags, the sim node and bag readers.

A run's per-sample messages (SensorFrame, ValveStates, AnomalyTruth) have the same byte
layout at every sample, because their strings and array lengths do not change within a run.
:class:`FixedLayout` finds the offsets of the numeric fields once, from one message serialized
by the rosbags typestore, and then encodes or decodes all samples of a run with numpy: no
Python loop per message. The generator writes these bytes into bags, the sim node publishes
the same bytes, and the bag reader decodes them back, so generated, live and replayed runs are
byte-identical on the wire.
"""

from __future__ import annotations

import math
from collections.abc import Iterator, Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from propanom_sim import catalog, interfaces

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
    the template's own bytes: exact, and independent of CDR alignment rules.
    """

    def __init__(self, msgtype: str, template: Any, fields: Mapping[str, tuple[str, int]]):
        self.msgtype = msgtype
        self.fields = dict(fields)
        store = interfaces.typestore()
        for path, (dtype, count) in self.fields.items():
            _set(template, path, _zeros(dtype, count))
        base = np.frombuffer(bytes(store.serialize_cdr(template, msgtype)), dtype=np.uint8)
        self.template = base.copy()
        self.size = len(base)
        self.offsets: dict[str, int] = {}
        self._constant = np.ones(self.size, dtype=bool)
        for path, (dtype, count) in self.fields.items():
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


def _header(frame_id: str) -> Any:
    store = interfaces.typestore()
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


def valve_layout(
    trial_id: str, frame_id: str = "", valves: Sequence[str] = catalog.VALVES
) -> FixedLayout:
    """Layout of a run's ValveStates messages."""
    ValveStates = interfaces.typestore().types[interfaces.VALVES.msgtype]
    n = len(valves)
    template = ValveStates(
        header=_header(frame_id),
        trial_id=trial_id,
        sample_index=0,
        elapsed=0.0,
        valve_names=list(valves),
        commanded_open=np.zeros(n, dtype=bool),
        position=np.zeros(n),
        lrv_lockup=False,
    )
    fields = {
        **_header_fields(),
        "commanded_open": ("?", n),
        "position": ("<f8", n),
        "lrv_lockup": ("?", 0),
    }
    return FixedLayout(interfaces.VALVES.msgtype, template, fields)


def truth_layout(trial_id: str, class_id: int, frame_id: str = "") -> FixedLayout:
    """Layout of a run's AnomalyTruth messages for one class (class_name fixes the size)."""
    AnomalyTruth = interfaces.typestore().types[interfaces.TRUTH.msgtype]
    template = AnomalyTruth(
        header=_header(frame_id),
        trial_id=trial_id,
        sample_index=0,
        elapsed=0.0,
        class_id=class_id,
        class_name=catalog.CLASSES[class_id],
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


@dataclass(frozen=True)
class EncodedRun:
    """One run's messages as CDR bytes, in the order a simulator publishes them.

    ``trial_info`` is published once first (transient local), then per sample the sensor
    frame, the valve states and the truth. Timestamps are bag/receive times in ns.
    """

    trial_id: str
    trial_info: bytes
    start_ns: int
    timestamps: np.ndarray  # (n,) int64 ns
    sensors: np.ndarray  # (n, size) uint8
    valves: np.ndarray  # (n, size) uint8
    truth: list[bytes]  # n messages; nominal and anomalous samples differ in size

    @property
    def n_samples(self) -> int:
        return len(self.timestamps)

    def sample(self, i: int) -> tuple[bytes, bytes, bytes]:
        """The sensor, valve and truth messages of sample i."""
        return self.sensors[i].tobytes(), self.valves[i].tobytes(), self.truth[i]

    def messages(self) -> Iterator[tuple[interfaces.Topic, int, bytes]]:
        """(topic, timestamp ns, CDR bytes) in publish order."""
        yield interfaces.TRIAL, self.start_ns, self.trial_info
        for i in range(self.n_samples):
            t = int(self.timestamps[i])
            sensors, valves, truth = self.sample(i)
            yield interfaces.SENSORS, t, sensors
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
) -> EncodedRun:
    """Encode a simulated trial (``propanom_sim.simulate`` output) as the project's topics."""
    n = len(trial.time)
    sec, nsec, t_ns = stamps(start_ns, trial.time)
    common = {
        "header.stamp.sec": sec,
        "header.stamp.nanosec": nsec,
        "sample_index": np.arange(n, dtype=np.uint32),
        "elapsed": trial.time,
    }
    sensors = sensor_layout(trial_id, frame_id).encode({**common, "values": trial.sensors})
    valves = valve_layout(trial_id, frame_id).encode(
        {
            **common,
            "commanded_open": trial.valve_command,
            "position": trial.valve_position,
            "lrv_lockup": trial.lrv_lockup,
        }
    )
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
        class_name=catalog.CLASSES[class_id],
        anomaly_start=math.nan if start is None else float(start),
        anomaly_end=math.nan if end is None else float(end),
        seed=int(seed),
        settings=[Setting(key=k, value=v, text=t) for k, v, t in settings_pairs(settings)],
    )
    return bytes(store.serialize_cdr(msg, interfaces.TRIAL.msgtype))
