"""Telemetry from other message types mapped onto the project's SensorFrame.

A test stand's bag has, say, sensor_msgs/FluidPressure on one topic per transducer and
sensor_msgs/Temperature in degrees Celsius. A map file says where each of the project's
channels comes from, and how to convert it to SI::

    trial_id: hotfire-2026-03-01        # default: the bag's folder name
    frame_id: test_stand                # default: ""
    sample_topic: /stand/tower/pressure # one frame per message here (default: 1st channel's)
    channels:
      tower_pressure:    {topic: /stand/tower/pressure, field: fluid_pressure}
      tower_temperature: {topic: /stand/tower/temperature, field: temperature, offset: 273.15}
      bottle_pressure:   {topic: /stand/bottle, field: data, scale: 1.0e6}   # MPa -> Pa
      ullage_pressure:   {topic: /stand/array, field: "values[2]"}

Each sample of ``sample_topic`` becomes one SensorFrame holding the latest value of every
channel (zero-order hold; NaN until a channel's first message, and for channels the map
leaves out, so the detector and classifier report them instead of guessing). A field path is
dotted, with ``[i]`` for array elements; SI value = raw * scale + offset.
"""

from __future__ import annotations

import math
import re
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from propanom_sim import catalog
from propanom_sim.errors import MapError

_INDEX = re.compile(r"^(\w+)\[(\d+)\]$")


@dataclass(frozen=True)
class ChannelSource:
    channel: str
    topic: str
    field: str
    scale: float = 1.0
    offset: float = 0.0

    def value(self, msg: Any) -> float:
        """The SI value of this channel in a decoded message; MapError if the path is wrong."""
        obj = msg
        for part in self.field.split("."):
            m = _INDEX.match(part)
            name, index = (m.group(1), int(m.group(2))) if m else (part, None)
            if not hasattr(obj, name):
                fields = [f for f in getattr(obj, "__dataclass_fields__", {}) if f != "__msgtype__"]
                raise MapError(
                    f"channel {self.channel}: {self.topic} has no field {name!r} in "
                    f"{self.field!r} (fields: {', '.join(fields) or 'none'})"
                )
            obj = getattr(obj, name)
            if index is not None:
                try:
                    obj = obj[index]
                except (IndexError, TypeError) as exc:
                    raise MapError(f"channel {self.channel}: {self.field!r}: {exc}") from None
        try:
            return float(obj) * self.scale + self.offset
        except (TypeError, ValueError):
            raise MapError(
                f"channel {self.channel}: {self.topic} field {self.field!r} is not a number"
            ) from None


@dataclass(frozen=True)
class ChannelMap:
    trial_id: str
    frame_id: str
    sample_topic: str
    sources: tuple[ChannelSource, ...]

    @property
    def topics(self) -> set[str]:
        return {s.topic for s in self.sources}

    def by_topic(self, topic: str) -> list[ChannelSource]:
        return [s for s in self.sources if s.topic == topic]


def load_map(path: Path, default_trial_id: str) -> ChannelMap:
    """Read and check a map file; MapError naming the file and entry when it is wrong."""
    from ruamel.yaml import YAML, YAMLError

    path = Path(path)
    try:
        doc = YAML(typ="safe").load(path.read_text())
    except (OSError, YAMLError) as exc:
        raise MapError(f"{path}: cannot read map file ({exc})") from None
    if not isinstance(doc, dict) or not isinstance(doc.get("channels"), dict):
        raise MapError(f"{path}: needs a 'channels' mapping of channel name to source")
    sources = []
    for channel, spec in doc["channels"].items():
        if channel not in catalog.CHANNELS:
            raise MapError(f"{path}: unknown channel {channel!r}; channels are {catalog.CHANNELS}")
        if not isinstance(spec, dict) or "topic" not in spec or "field" not in spec:
            raise MapError(f"{path}: channel {channel}: needs 'topic' and 'field'")
        try:
            scale = float(spec.get("scale", 1.0))
            offset = float(spec.get("offset", 0.0))
        except (TypeError, ValueError):
            raise MapError(f"{path}: channel {channel}: scale and offset must be numbers") from None
        if not (math.isfinite(scale) and math.isfinite(offset)):
            raise MapError(f"{path}: channel {channel}: scale and offset must be finite")
        sources.append(
            ChannelSource(channel, str(spec["topic"]), str(spec["field"]), scale, offset)
        )
    if not sources:
        raise MapError(f"{path}: maps no channel")
    return ChannelMap(
        trial_id=str(doc.get("trial_id") or default_trial_id),
        frame_id=str(doc.get("frame_id", "")),
        sample_topic=str(doc.get("sample_topic") or sources[0].topic),
        sources=tuple(sources),
    )


class FrameAssembler:
    """Latest value per channel; emits a frame's values at every sample-topic message."""

    def __init__(self, channel_map: ChannelMap) -> None:
        self.map = channel_map
        self.values = [math.nan] * len(catalog.CHANNELS)
        self.index = {c: i for i, c in enumerate(catalog.CHANNELS)}

    def update(self, topic: str, msg: Any) -> list[float] | None:
        """Take a decoded message; returns the frame values when ``topic`` is the sample topic."""
        for source in self.map.by_topic(topic):
            self.values[self.index[source.channel]] = source.value(msg)
        return list(self.values) if topic == self.map.sample_topic else None
