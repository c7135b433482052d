"""What the console shows, built from the graph's CDR bytes: plain Python and numpy, no rclpy.

:class:`ConsoleModel` takes each message as it arrives (:meth:`ConsoleModel.submit`: one
append, safe from any thread, so a subscription callback costs the graph almost nothing) and
later, on the web server's thread, decodes what came in batches (:mod:`propanom_console.codec`)
into one :class:`Run` per trial: rows per stream (sensors, valves, detection, classification,
operator state) kept as JSON text, the alarm log, the run's rates and the nodes' health from
/diagnostics. :meth:`ConsoleModel.message` gives a client everything since its cursor (a delta),
or the whole current run (a snapshot) when the client is new or the run changed: a client that
was slow gets one larger delta, never a queue of stale ones.

Row layouts (JSON arrays, NaN as null; the page reads them by position):

- sensors: ``[sample, elapsed, stamp_s, v_0 .. v_6]`` (SI units, channel order of the run)
- detection: ``[sample, F_ovr, anomalous, per_channel_0 ..]`` (final values only)
- classification: ``[sample, predicted, confidence, p_0 .. p_24]`` (4 decimals)
- state: ``[sample, state, alarm, alarm_fraction, first_alarm_elapsed, first_reported_class,
  first_report_elapsed, confidence, state_name, reason]`` (state -2, a sensor fault, and -3,
  an instrument fault, where the OperatorState definition has them: their ``state_name``
  names the channel, or the valve and its switch)
- valves: ``[sample, commanded_mask, lrv_lockup, open_switch_mask, closed_switch_mask,
  [position ..], [[event_elapsed, valve, kind] ..]]`` (masks: bit k = valve k; -1 without
  limit-switch telemetry)
- log: ``[elapsed, sample, level, text]`` (level 0 info, 1 warning, 2 alarm)
"""

from __future__ import annotations

import collections
import json
import math
import time
from collections.abc import Iterable
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from propanom_console.codec import Batch, StreamDecoder
from propanom_sim import catalog
from propanom_sim.ros import interfaces

#: The per-sample streams of the page, by topic.
STREAMS: dict[str, str] = {
    interfaces.SENSORS.name: "sensors",
    interfaces.VALVES.name: "valves",
    interfaces.DETECTION.name: "detection",
    interfaces.DETECTION_PROVISIONAL.name: "detection",  # a card's: the monitor's evidence
    interfaces.CLASSIFICATION.name: "classification",
    interfaces.STATE.name: "state",
}
#: Every topic the console reads (the page's streams, the run description, health).
TOPICS: tuple[interfaces.Topic, ...] = (
    interfaces.TRIAL,
    interfaces.SENSORS,
    interfaces.VALVES,
    interfaces.DETECTION_PROVISIONAL,  # before the finals: a card's evidence decides the panel
    interfaces.DETECTION,
    interfaces.CLASSIFICATION,
    interfaces.STATE,
    interfaces.DIAGNOSTICS,
)
STREAM_NAMES = (*STREAMS.values(), "log")
#: Streams with one row per sample of a run: what is missing of them is counted (issue 23).
COUNTED_STREAMS = ("sensors", "valves", "classification", "state")
#: Rows kept per stream and run (a run of the standard grid has 2721).
MAX_ROWS = 200_000
#: Messages waiting to be decoded; past this the oldest are dropped (counted in ``dropped``).
MAX_PENDING = 500_000
LOG_INFO, LOG_WARN, LOG_ALARM = 0, 1, 2
LEVELS = {0: "OK", 1: "WARN", 2: "ERROR", 3: "STALE"}
_RUNS_KEPT = 3
#: The plant's phases of operations (s since their start), shaded on the page's charts.
PHASES = [[name, a, b] for name, a, b in catalog.PHASES]


def _json_rows(rows: list) -> str:
    """Rows as JSON array items (no brackets), non-finite numbers as null."""
    text = json.dumps(rows, separators=(",", ":"))[1:-1]
    if "N" in text or "I" in text:  # NaN, Infinity, -Infinity (the rows hold numbers only)
        text = text.replace("-Infinity", "null").replace("Infinity", "null")
        text = text.replace("NaN", "null")
    return text


def _finite(value: float) -> float | None:
    return float(value) if math.isfinite(value) else None


def _mask(bits: np.ndarray) -> np.ndarray:
    """(n, k) booleans as (n,) integers, bit j = column j; -1 where k is 0 (no telemetry)."""
    if bits.shape[1] == 0:
        return np.full(len(bits), -1, dtype=np.int64)
    return (bits.astype(np.int64) << np.arange(bits.shape[1])).sum(axis=1)


@dataclass
class Run:
    """One trial as the console holds it."""

    trial_id: str
    serial: int  # increases with every new run, so a client sees a change of run
    meta: dict[str, Any] = field(default_factory=dict)
    meta_version: int = 0  # increases when meta changes: clients get it again
    described: bool = False  # its meta came from a TrialInfo (not the default grid)
    chunks: dict[str, list[tuple[int, str]]] = field(
        default_factory=lambda: {name: [] for name in STREAM_NAMES}
    )
    rows: dict[str, int] = field(default_factory=lambda: dict.fromkeys(STREAM_NAMES, 0))
    #: The highest sample index each counted stream got (-1: none yet).
    heads: dict[str, int] = field(default_factory=lambda: dict.fromkeys(COUNTED_STREAMS, -1))
    first_sample: int | None = None
    last_sample: int = -1
    last_elapsed: float = float("nan")
    first_detector_alarm: float | None = None
    last_state: int | None = None
    alarm: bool = False
    nan_channels: set[str] = field(default_factory=set)
    recent: collections.deque = field(default_factory=lambda: collections.deque(maxlen=512))

    def add(self, stream: str, rows: list) -> None:
        room = MAX_ROWS - self.rows[stream]
        if room <= 0 or not rows:
            return
        rows = rows[:room]
        self.chunks[stream].append((self.rows[stream], _json_rows(rows)))
        self.rows[stream] += len(rows)
        if stream in self.heads:
            self.heads[stream] = max(self.heads[stream], max(int(r[0]) for r in rows))

    def missing(self) -> dict[str, int]:
        """Per counted stream that has rows, the samples before its latest one it lacks."""
        first = self.first_sample or 0
        return {
            s: max(head + 1 - first - self.rows[s], 0)
            for s, head in self.heads.items()
            if head >= 0
        }

    def starts_over(self, first_index: int) -> bool:
        """Whether sensor frames from ``first_index`` on are this run played again: a run that
        already went past its first sample is back at it (a replay whose frames came before
        its TrialInfo, or one without a TrialInfo)."""
        return self.first_sample is not None and first_index <= self.first_sample < self.last_sample

    def log(self, elapsed: float, sample: int, level: int, text: str) -> None:
        self.add("log", [[_finite(elapsed), int(sample), level, text]])

    def since(self, stream: str, cursor: int) -> str:
        """JSON array of the rows after ``cursor`` (chunks start where a client stopped)."""
        parts = [text for start, text in self.chunks[stream] if start >= cursor and text]
        return "[" + ",".join(parts) + "]"

    def rates(self) -> dict[str, float | None]:
        """Samples per second and the real-time factor over the last 5 s of sensor frames."""
        if len(self.recent) < 2:
            return {"samples_per_s": None, "real_time_factor": None}
        last_t, last_e = self.recent[-1]
        first_t, first_e = self.recent[0]
        for t, e in self.recent:
            if last_t - t <= 5.0:
                first_t, first_e = t, e
                break
        dt = last_t - first_t
        if dt <= 0:
            return {"samples_per_s": None, "real_time_factor": None}
        n = sum(1 for t, _ in self.recent if t >= first_t) - 1
        return {"samples_per_s": n / dt, "real_time_factor": (last_e - first_e) / dt}


def _info_meta(info: Any) -> dict[str, Any]:
    class_id = int(info.class_id)
    return {
        "trial_id": str(info.trial_id),
        "class_id": class_id,
        "class_name": str(info.class_name),
        "n_samples": int(info.n_samples),
        "sample_period": float(info.sample_period),
        "channel_names": [str(c) for c in info.channel_names],
        "channel_units": [str(u) for u in info.channel_units],
        "valve_names": [str(v) for v in info.valve_names],
        "anomaly_start": _finite(info.anomaly_start),
        "anomaly_end": _finite(info.anomaly_end),
        "seed": int(info.seed),
        "start_s": int(info.start.sec) + int(info.start.nanosec) / 1e9,
        "phases": PHASES,
        "class_names": list(catalog.CLASSES),
    }


def default_meta(trial_id: str) -> dict[str, Any]:
    """The run description before (or without) its TrialInfo: the standard grid."""
    return {
        "trial_id": trial_id,
        "class_id": 255,
        "class_name": "unknown",
        "n_samples": catalog.N_SAMPLES,
        "sample_period": catalog.SAMPLE_PERIOD,
        "channel_names": list(catalog.CHANNELS),
        "channel_units": list(catalog.CHANNEL_UNITS),
        "valve_names": list(catalog.VALVES),
        "anomaly_start": None,
        "anomaly_end": None,
        "seed": 0,
        "start_s": None,
        "phases": PHASES,
        "class_names": list(catalog.CLASSES),
    }


class ConsoleModel:
    """The console's view of the graph; see the module docstring.

    :meth:`submit` may be called from any thread; every other method belongs to one thread
    (the web server's), which also calls :meth:`process`.
    """

    def __init__(self, store: Any = None) -> None:
        self.store = interfaces.typestore() if store is None else store
        self._pending: collections.deque = collections.deque()
        self.received = {t.name: 0 for t in TOPICS}  # messages submitted, per topic
        self.dropped = 0
        self.errors = 0
        self.last_error = ""
        self.decoders = {
            topic: StreamDecoder(interfaces.topic_by_name(topic).msgtype, self.store)
            for topic in STREAMS
        }
        self.runs: dict[str, Run] = {}
        self.current: Run | None = None
        self.health: dict[str, dict[str, Any]] = {}
        self._serial = 0
        self._info: dict[str, dict[str, Any]] = {}  # TrialInfo by trial id, before its run

    # -- the graph's side -----------------------------------------------------------------
    def submit(self, topic: str, raw: bytes, recv_ns: int | None = None) -> None:
        """One message as it arrived (CDR bytes); O(1), from any thread."""
        if topic not in self.received:
            return
        self.received[topic] += 1
        if len(self._pending) >= MAX_PENDING:
            self._pending.popleft()
            self.dropped += 1
        self._pending.append((topic, raw, time.time_ns() if recv_ns is None else recv_ns))

    @property
    def pending(self) -> int:
        return len(self._pending)

    # -- decoding (the server's thread) ---------------------------------------------------
    def process(self) -> int:
        """Decode what was submitted since the last call; returns how many messages."""
        items = []
        pop = self._pending.popleft
        try:
            while True:
                items.append(pop())
        except IndexError:
            pass
        if not items:
            return 0
        # One batch per topic (the order within a topic is kept): run descriptions first, so
        # a new run exists before its frames; runs are told apart by trial id, so the late
        # outputs of the previous run still go to it.
        by_topic: dict[str, list] = {t.name: [] for t in TOPICS}
        for item in items:
            by_topic[item[0]].append(item)
        for topic, batch in by_topic.items():
            if batch:
                try:
                    self._take(topic, batch)
                except Exception as exc:  # a bug here must cost one batch, not the console
                    self._error(f"{topic}: {type(exc).__name__}: {exc}")
        return len(items)

    def _error(self, text: str) -> None:
        self.errors += 1
        self.last_error = text

    def _take(self, topic: str, items: list[tuple[str, bytes, int]]) -> None:
        if topic == interfaces.TRIAL.name:
            for _, raw, _ in items:
                self._on_trial(raw)
            return
        if topic == interfaces.DIAGNOSTICS.name:
            for _, raw, recv in items:
                self._on_diagnostics(raw, recv)
            return
        raws = [raw for _, raw, _ in items]
        recv = np.array([r for _, _, r in items], dtype=np.float64) / 1e9
        try:
            batches = self.decoders[topic].decode(raws)
        except ValueError as exc:
            self._error(f"{topic}: {exc}")
            return
        stream = STREAMS[topic]
        for batch in sorted(batches, key=lambda b: int(b.index[0])):
            trial_id = str(batch.template.trial_id)
            if not trial_id or len(trial_id) > 256:
                self._error(f"{topic}: a message without a valid trial id")
                continue
            run = self._run(trial_id)
            if stream == "sensors" and run.starts_over(int(batch.columns["sample_index"][0])):
                run = self._run_again(run)
            getattr(self, f"_on_{stream}")(run, batch, recv[batch.index])

    def _run(self, trial_id: str) -> Run:
        run = self.runs.get(trial_id)
        if run is None:
            self._serial += 1
            run = Run(trial_id, self._serial)
            info = self._info.pop(trial_id, None)
            run.meta = info or default_meta(trial_id)
            run.described = info is not None
            self.runs[trial_id] = run
            while len(self.runs) > _RUNS_KEPT:
                del self.runs[next(iter(self.runs))]
            self.current = run
        return run

    def _run_again(self, run: Run) -> Run:
        """A new run of the page for ``run`` played again, described as before until its own
        TrialInfo arrives."""
        del self.runs[run.trial_id]
        again = self._run(run.trial_id)
        again.meta = dict(run.meta)
        return again

    def _on_trial(self, raw: bytes) -> None:
        try:
            info = self.store.deserialize_cdr(raw, interfaces.TRIAL.msgtype)
            meta = _info_meta(info)
        except Exception as exc:  # rosbags raises its own errors for bytes it cannot read
            self._error(f"{interfaces.TRIAL.name}: undecodable TrialInfo ({exc})")
            return
        trial_id = meta["trial_id"]
        if not trial_id or len(trial_id) > 256 or not 1 <= meta["n_samples"] <= 10**6:
            self._error(f"{interfaces.TRIAL.name}: TrialInfo ignored (bad id or n_samples)")
            return
        run = self.runs.get(trial_id)
        if run is not None and (not run.described or not run.rows["sensors"]):
            # The run's own description, late: the TrialInfo is latched on a topic of its
            # own, so its first frames can arrive before it. Those frames stay.
            run.meta = {**run.meta, **meta}
            run.meta_version += 1
            run.described = True
            return
        if run is not None:  # the same run described again (a replay): a new run of the page
            del self.runs[trial_id]
        self._info[trial_id] = meta
        run = self._run(trial_id)
        run.log(0.0, 0, LOG_INFO, f"run {trial_id}: {meta['n_samples']} samples")

    def _on_diagnostics(self, raw: bytes, recv_ns: int) -> None:
        try:
            array = self.store.deserialize_cdr(raw, interfaces.DIAGNOSTICS.msgtype)
        except Exception as exc:
            self._error(f"{interfaces.DIAGNOSTICS.name}: undecodable ({exc})")
            return
        for status in array.status[:64]:
            name = str(status.name)[:200]
            level = status.level
            level = int.from_bytes(level, "little") if isinstance(level, bytes) else int(level)
            values = {str(kv.key)[:100]: str(kv.value)[:200] for kv in status.values[:32]}
            before = self.health.get(name)
            self.health[name] = {
                "name": name,
                "level": level,
                "message": str(status.message)[:300],
                "values": values,
                "at": recv_ns / 1e9,
            }
            changed = before is None or before["level"] != level
            if changed and self.current is not None and (level or before is not None):
                run = self.current
                run.log(
                    run.last_elapsed,
                    run.last_sample,
                    LOG_WARN if level else LOG_INFO,
                    f"{name}: {LEVELS.get(level, level)} {status.message}"[:300],
                )
            while len(self.health) > 64:
                del self.health[next(iter(self.health))]

    # -- one batch per stream -------------------------------------------------------------
    def _on_sensors(self, run: Run, batch: Batch, recv: np.ndarray) -> None:
        c = batch.columns
        idx = c["sample_index"].astype(np.float64)
        stamp = c["header.stamp.sec"] + c["header.stamp.nanosec"] / 1e9
        rows = np.column_stack([idx, c["elapsed"], stamp, c["values"]])
        run.add("sensors", rows.tolist())
        if run.first_sample is None:
            run.first_sample = int(idx[0])
        run.last_sample = int(idx[-1])
        run.last_elapsed = float(c["elapsed"][-1])
        run.recent.extend(zip(recv.tolist(), c["elapsed"].tolist(), strict=True))
        names = [str(n) for n in batch.template.channel_names]
        if run.meta.get("sensor_channels") != names:  # the channels of this run
            run.meta["sensor_channels"] = names
            run.meta_version += 1
        bad = ~np.isfinite(c["values"])
        if bad.any():
            names = run.meta.get("sensor_channels") or run.meta["channel_names"]
            for j in np.flatnonzero(bad.any(axis=0)).tolist():
                name = names[j] if j < len(names) else f"channel {j}"
                if name not in run.nan_channels:
                    run.nan_channels.add(name)
                    at = int(np.flatnonzero(bad[:, j])[0])
                    run.log(
                        float(c["elapsed"][at]),
                        int(idx[at]),
                        LOG_WARN,
                        f"sensor fault: {name} has no valid reading",
                    )

    def _on_detection(self, run: Run, batch: Batch, recv: np.ndarray) -> None:
        """The detector panel's rows: a monitor card's evidence (what the state was made
        from: the alarm fraction, 1 = alarm level, and the detector per channel over the
        alarm level) where the graph publishes it; else the finals' F_ovr (cutoff 1)."""
        c = batch.columns
        final = c["final"].astype(bool)
        evidence = ~final & np.isfinite(c["alarm_fraction"])
        if evidence.any():
            if run.meta.get("detection_kind") != "monitor":
                run.meta["detection_kind"] = "monitor"
                run.meta_version += 1
            rows = evidence
            threshold = c["alarm_threshold"][rows][:, None]
            overall = np.fmax(c["alarm_fraction"][rows], c["band_fraction"][rows])
            per_channel = c["per_channel"][rows] / threshold
        elif final.any() and run.meta.get("detection_kind") != "monitor":
            rows = final
            overall = c["overall"][rows]
            per_channel = c["per_channel"][rows]
        else:
            return
        idx = c["sample_index"][rows].astype(np.float64)
        anomalous = (overall > 1.0).astype(np.float64)
        run.add("detection", np.column_stack([idx, overall, anomalous, per_channel]).tolist())
        names = [str(n) for n in batch.template.channel_names]
        if run.meta.get("detection_channels") != names:
            run.meta["detection_channels"] = names
            run.meta_version += 1
        if evidence.any():  # the state's own log line says why its alarm stands
            return
        if run.first_detector_alarm is None and anomalous.any():
            k = int(np.flatnonzero(anomalous)[0])
            elapsed = c["elapsed"][rows][k]
            run.first_detector_alarm = float(elapsed)
            names = run.meta["detection_channels"]
            worst = ""
            if per_channel.shape[1] and np.isfinite(per_channel[k]).any():
                j = int(np.nanargmax(per_channel[k]))
                worst = f"; highest channel {names[j] if j < len(names) else j}"
            run.log(
                float(elapsed),
                int(idx[k]),
                LOG_WARN,
                f"detector: F_ovr {overall[k]:.2f} > 1{worst}",
            )

    def _on_classification(self, run: Run, batch: Batch, recv: np.ndarray) -> None:
        c = batch.columns
        rows = np.column_stack(
            [
                c["sample_index"].astype(np.float64),
                c["predicted_class"].astype(np.float64),
                np.round(c["confidence"].astype(np.float64), 4),
                np.round(c["probabilities"].astype(np.float64), 4),
            ]
        )
        run.add("classification", rows.tolist())
        names = [str(n) for n in batch.template.class_names]
        if names and run.meta.get("class_names") != names:
            run.meta["class_names"] = names
            run.meta_version += 1

    def _on_state(self, run: Run, batch: Batch, recv: np.ndarray) -> None:
        c = batch.columns
        state = c["state"].astype(np.int64)
        rows = np.column_stack(
            [
                c["sample_index"].astype(np.float64),
                state.astype(np.float64),
                c["alarm"].astype(np.float64),
                c["alarm_fraction"],
                c["first_alarm_elapsed"],
                c["first_reported_class"].astype(np.float64),
                c["first_report_elapsed"],
                np.round(c["confidence"].astype(np.float64), 4),
            ]
        ).tolist()
        name = str(batch.template.state_name)  # one state name (and reason) per layout
        reason = str(getattr(batch.template, "reason", ""))  # "" in bags before it
        for row in rows:
            row.extend((name, reason))
        run.add("state", rows)
        alarm = c["alarm"].astype(bool)
        previous = run.last_state
        for k in np.flatnonzero(np.diff(state, prepend=-99 if previous is None else previous)):
            s = int(state[k])
            if previous is None and s == 0:
                previous = s
                continue
            level = LOG_ALARM if s != 0 else LOG_INFO
            text = f"state: {name}" + (f" ({c['confidence'][k]:.2f})" if s > 0 else "")
            run.log(float(c["elapsed"][k]), int(c["sample_index"][k]), level, text)
            previous = s
        if not run.alarm and alarm.any():
            k = int(np.flatnonzero(alarm)[0])
            run.alarm = True
            run.log(
                float(c["elapsed"][k]),
                int(c["sample_index"][k]),
                LOG_ALARM,
                f"ALARM latched (alarm fraction {c['alarm_fraction'][k]:.2f})"
                + (f": {reason}" if reason else ""),
            )
        run.last_state = int(state[-1])

    def _on_valves(self, run: Run, batch: Batch, recv: np.ndarray) -> None:
        c = batch.columns
        n = len(c["sample_index"])
        idx = c["sample_index"].tolist()
        cmd = _mask(c["commanded_open"]).tolist()
        lock = c["lrv_lockup"].astype(int).tolist()
        opened = _mask(c["open_switch"]).tolist()
        closed = _mask(c["closed_switch"]).tolist()
        position = np.round(c["position"], 4).tolist()
        if c["event_kind"].shape[1]:
            events = np.stack(
                [
                    np.round(c["event_elapsed"], 3),
                    c["event_valve"].astype(np.float64),
                    c["event_kind"].astype(np.float64),
                ],
                axis=2,
            ).tolist()
        else:
            events = [[] for _ in range(n)]
        rows = [
            [idx[k], cmd[k], lock[k], opened[k], closed[k], position[k], events[k]]
            for k in range(n)
        ]
        run.add("valves", rows)
        names = [str(v) for v in batch.template.valve_names]
        if names and run.meta.get("valve_names") != names:
            run.meta["valve_names"] = names
            run.meta_version += 1

    # -- what clients get -----------------------------------------------------------------
    def status(self, now_s: float | None = None) -> dict[str, Any]:
        """The small part sent with every message: counts, rates, health."""
        now_s = time.time() if now_s is None else now_s
        run = self.current
        health = [
            {**h, "age_s": round(now_s - h["at"], 2), "values": h["values"]}
            for h in self.health.values()
        ]
        out: dict[str, Any] = {
            "now": now_s,
            "received": dict(self.received),
            "pending": self.pending,
            "dropped": self.dropped,
            "errors": self.errors,
            "last_error": self.last_error,
            "health": health,
        }
        if run is not None:
            out.update(
                {
                    "samples": run.rows["sensors"],
                    "missing": run.missing(),
                    "last_sample": run.last_sample,
                    "last_elapsed": _finite(run.last_elapsed),
                    **run.rates(),
                }
            )
        return out

    def message(self, cursor: tuple | None) -> tuple[str, tuple]:
        """(JSON text, new cursor): a snapshot of the current run for a new client (or one
        whose run changed), else a delta of the rows since ``cursor`` (with the run's
        description again where it changed)."""
        run = self.current
        status = json.dumps(self.status(), allow_nan=False, default=str)
        if run is None:
            return '{"type":"idle","status":' + status + "}", None
        if cursor is None or cursor[0] != run.serial:
            kind, start = "snapshot", dict.fromkeys(STREAM_NAMES, 0)
        else:
            kind, start = "delta", cursor[1]
        streams = ",".join(f'"{s}":{run.since(s, start[s])}' for s in STREAM_NAMES)
        head = f'{{"type":"{kind}","serial":{run.serial}'
        if kind == "snapshot" or cursor[2] != run.meta_version:
            head += ',"meta":' + json.dumps(run.meta, allow_nan=False, default=str)
        text = head + ',"streams":{' + streams + '},"status":' + status + "}"
        return text, (run.serial, dict(run.rows), run.meta_version)

    def has_news(self, cursor: tuple | None) -> bool:
        """Whether :meth:`message` would give ``cursor`` a new row or another run."""
        run = self.current
        if run is None:
            return False
        if cursor is None or cursor[0] != run.serial or cursor[2] != run.meta_version:
            return True
        return any(run.rows[s] != cursor[1][s] for s in STREAM_NAMES)


def load_messages(model: ConsoleModel, messages: Iterable[tuple[str, bytes, int]]) -> int:
    """Submit (topic, CDR bytes, receive time ns) messages and decode them; returns the count."""
    n = 0
    for topic, raw, recv_ns in messages:
        model.submit(topic, raw, recv_ns)
        n += 1
        if model.pending >= 20_000:
            model.process()
    model.process()
    return n
