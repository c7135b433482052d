"""Batch decoding of the graph's per-sample CDR bytes for the console, with numpy.

The console sees every sample of the graph: six per-sample topics at up to several hundred
samples a second. Deserializing each message into a Python object (rclpy or rosbags) costs
0.1-0.3 ms a message on these cores, more than the graph itself spends per sample, so the
console learns each message layout once and decodes the rest vectorised, the way the project's
bags are encoded and read (:class:`propanom_sim.bag.telemetry.FixedLayout`).

A layout is learned from one message: it is deserialized with the typestore (the slow path),
and its strings and array lengths become a :class:`FixedLayout` for the numeric fields.
Every later message of the same size whose constant bytes (strings, lengths) agree decodes
from its offsets. Strings that change from sample to sample (the predicted class name, the
operator state name) only make more layouts (one per value: a few dozen per run at most).
No rclpy is imported here.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from propanom_sim.bag.telemetry import FixedLayout
from propanom_sim.ros import interfaces

_HEADER: tuple[tuple[str, str], ...] = (
    ("header.stamp.sec", "<i4"),
    ("header.stamp.nanosec", "<u4"),
    ("sample_index", "<u4"),
    ("elapsed", "<f8"),
)

#: The numeric fields the console reads of each per-sample type: (path, dtype, is_array).
FIELDS: dict[str, tuple[tuple[str, str, bool], ...]] = {
    interfaces.SENSORS.msgtype: (*((p, d, False) for p, d in _HEADER), ("values", "<f8", True)),
    interfaces.VALVES.msgtype: (
        *((p, d, False) for p, d in _HEADER),
        ("commanded_open", "?", True),
        ("position", "<f8", True),
        ("lrv_lockup", "?", False),
        ("open_switch", "?", True),
        ("closed_switch", "?", True),
        ("event_elapsed", "<f8", True),
        ("event_valve", "u1", True),
        ("event_kind", "u1", True),
    ),
    interfaces.DETECTION.msgtype: (
        *((p, d, False) for p, d in _HEADER),
        ("overall", "<f8", False),
        ("anomalous", "?", False),
        ("forward_backward", "<f8", True),
        ("per_channel", "<f8", True),
        # a card's evidence (every numeric field: the rest of a message is its layout)
        ("band_per_channel", "<f8", True),
        ("alarm_fraction", "<f8", False),
        ("valve_check_fractions", "<f8", True),
        ("alarm_threshold", "<f8", False),
        ("valve_features", "<f8", True),
        ("band_fraction", "<f8", False),
        ("final", "?", False),
    ),
    interfaces.CLASSIFICATION.msgtype: (
        *((p, d, False) for p, d in _HEADER),
        ("probabilities", "<f4", True),
        ("predicted_class", "u1", False),
        ("confidence", "<f4", False),
        ("context_samples", "<u4", False),
    ),
    interfaces.STATE.msgtype: (
        *((p, d, False) for p, d in _HEADER),
        ("state", "<i2", False),
        ("alarm", "?", False),
        ("alarm_fraction", "<f8", False),
        ("first_alarm_elapsed", "<f8", False),
        ("first_reported_class", "<i2", False),
        ("first_report_elapsed", "<f8", False),
        ("confidence", "<f4", False),
    ),
}


def _get(msg: Any, path: str) -> Any:
    for name in path.split("."):
        msg = getattr(msg, name)
    return msg


@dataclass
class Batch:
    """Messages of one layout: ``template`` (the decoded message that defines the layout,
    for its strings), ``index`` (positions in the decoded input) and the numeric ``columns``
    ((n,) or (n, k) arrays; an array field that is empty in this layout is (n, 0))."""

    template: Any
    index: np.ndarray
    columns: dict[str, np.ndarray]


class _Layout:
    def __init__(self, msgtype: str, template: Any, store: Any, size: int) -> None:
        self.template = template
        fields: dict[str, tuple[str, int]] = {}
        self.empty: dict[str, str] = {}
        for path, dtype, is_array in FIELDS[msgtype]:
            if not hasattr(template, path.split(".")[0]):
                self.empty[path] = dtype  # an older definition without the field
                continue
            if is_array:
                count = len(_get(template, path))
                if count == 0:  # an empty array stays constant bytes (its length)
                    self.empty[path] = dtype
                    continue
                fields[path] = (dtype, count)
            else:
                fields[path] = (dtype, 0)
        # FixedLayout sets the fields of the template it is given: build it on a copy.
        copy = store.deserialize_cdr(store.serialize_cdr(template, msgtype), msgtype)
        self.fixed = FixedLayout(msgtype, copy, fields, store)
        # The bytes two messages of this layout share: the strings and lengths. Not the zero
        # bytes: Fast DDS leaves alignment padding uninitialised (rclpy's serialized bytes
        # differ there from message to message), and a string's characters are never zero.
        self.constant = self.fixed._constant & (self.fixed.template != 0)
        # Fast DDS pads a message to a multiple of 4 bytes (the encapsulation options say by
        # how much); the typestore does not. The padding is neither field nor constant.
        extra = size - self.fixed.size
        if not 0 <= extra < 4:
            raise ValueError(f"{size} bytes, but the message re-serializes to {self.fixed.size}")
        self.constant = np.concatenate([self.constant, np.zeros(extra, dtype=bool)])
        self.reference = self.fixed.template[self.constant[: self.fixed.size]]

    def decode(self, blobs: np.ndarray) -> dict[str, np.ndarray]:
        columns = self.fixed.decode(blobs)
        for path, dtype in self.empty.items():
            columns[path] = np.zeros((len(blobs), 0), dtype=dtype)
        return columns


class StreamDecoder:
    """Decodes one per-sample message type from CDR bytes in batches (see the module doc).

    ``store`` is the typestore of the messages (the installed types by default; a bag written
    with an older definition passes its own). At most ``max_layouts`` layouts are kept (the
    oldest go first): a stream whose strings never repeat still decodes, on the slow path.
    """

    def __init__(self, msgtype: str, store: Any = None, max_layouts: int = 256) -> None:
        if msgtype not in FIELDS:
            raise ValueError(f"no console fields for {msgtype}")
        self.msgtype = msgtype
        self.store = interfaces.typestore() if store is None else store
        self.max_layouts = max_layouts
        self._layouts: dict[int, list[_Layout]] = {}
        self._count = 0
        self.slow = 0  # messages that took the slow path (learned a layout)

    def _build(self, raw: bytes) -> _Layout:
        """The layout of one message, not yet kept (see :meth:`_keep`)."""
        try:
            msg = self.store.deserialize_cdr(raw, self.msgtype)
            return _Layout(self.msgtype, msg, self.store, len(raw))
        except Exception as exc:  # rosbags and FixedLayout raise their own errors
            raise ValueError(f"{self.msgtype}: undecodable message ({exc})") from None

    def _keep(self, size: int, layout: _Layout) -> None:
        """Keep ``layout`` for messages of ``size`` bytes, dropping the oldest past the limit."""
        self._layouts.setdefault(size, []).append(layout)
        self._count += 1
        while self._count > self.max_layouts:
            oldest = next(iter(self._layouts))
            self._forget(oldest, self._layouts[oldest][0])

    def _forget(self, size: int, layout: _Layout) -> None:
        self._layouts[size].remove(layout)
        if not self._layouts[size]:
            del self._layouts[size]
        self._count -= 1

    def _columns_of(self, msg: Any) -> dict[str, np.ndarray]:
        columns = {}
        for path, dtype, is_array in FIELDS[self.msgtype]:
            try:
                value = _get(msg, path)
            except AttributeError:
                value = []
            value = np.asarray(value, dtype=dtype)
            columns[path] = value.reshape(1, -1) if is_array else value.reshape(1)
        return columns

    def decode(self, raws: Sequence[bytes]) -> list[Batch]:
        """The messages as batches of equal layout (every input in exactly one batch).

        Raises ValueError (from the typestore) for bytes that are not a message of the type.
        """
        by_size: dict[int, list[int]] = {}
        for i, raw in enumerate(raws):
            by_size.setdefault(len(raw), []).append(i)
        out: list[Batch] = []
        for size, where in by_size.items():
            rows = np.frombuffer(b"".join(raws[i] for i in where), dtype=np.uint8)
            rows = rows.reshape(len(where), size)
            todo = np.arange(len(where))
            while len(todo):
                hit = None
                pending = rows[todo]
                for layout in self._layouts.get(size, ()):
                    match = np.all(pending[:, layout.constant] == layout.reference, axis=1)
                    if match.any():
                        hit = layout, match
                        break
                if hit is None:
                    first = where[todo[0]]
                    layout = self._build(bytes(raws[first]))
                    self.slow += 1
                    if not np.array_equal(pending[0][layout.constant], layout.reference):
                        # Bytes the typestore writes otherwise (padding): this message alone.
                        msg = layout.template
                        out.append(Batch(msg, np.array([first]), self._columns_of(msg)))
                        todo = todo[1:]
                        continue
                    self._keep(size, layout)
                    match = np.all(pending[:, layout.constant] == layout.reference, axis=1)
                    hit = layout, match
                layout, match = hit
                take = todo[match]
                out.append(
                    Batch(layout.template, np.asarray(where)[take], layout.decode(rows[take]))
                )
                todo = todo[~match]
        return out
