"""A sample's monitor inputs from its telemetry messages: SensorFrame + ValveStates -> the
44 values of ``monitor.ALL_INPUTS`` (the sensors by name, the valve features, the switch
checks); a sensor frame whose ValveStates never came is a sample of lost valve telemetry.

Plain Python on decoded messages (rclpy or rosbags); what a monitor card's detector node
does with each pair, checked: every refusal is a ValueError saying why.
"""

from __future__ import annotations

import math

import numpy as np

from propanom_sim import catalog
from propanom_sim.bag import telemetry
from propanom_sim.twin.stroke_reference import StrokeReference

_ULLAGE = catalog.CHANNELS.index("ullage_pressure")
_EVENT_KINDS = {int(kind) for kind in catalog.ValveEvent}


def check_valves(msg) -> None:
    """ValueError unless a ValveStates message has the catalog's valves and sound events."""
    n = len(catalog.VALVES)
    if tuple(msg.valve_names) != catalog.VALVES:
        raise ValueError(f"valves {list(msg.valve_names)} are not {list(catalog.VALVES)}")
    if len(msg.commanded_open) != n:
        raise ValueError(f"{len(msg.commanded_open)} commanded states for {n} valves")
    if not math.isfinite(msg.elapsed):
        raise ValueError(f"elapsed is {msg.elapsed}")
    events = (len(msg.event_elapsed), len(msg.event_valve), len(msg.event_kind))
    if len(set(events)) > 1:
        raise ValueError(f"event fields of different lengths {events}")
    if not np.isfinite(np.asarray(msg.event_elapsed, dtype=np.float64)).all():
        raise ValueError("non-finite event times")
    if any(v >= n for v in msg.event_valve):
        raise ValueError(f"event valve index past the {n} valves: {list(msg.event_valve)}")
    if not set(msg.event_kind) <= _EVENT_KINDS:
        raise ValueError(f"unknown event kinds in {list(msg.event_kind)}")


class TelemetryInputs:
    """One run's inputs, sample by sample, from its sensor frames and valve states.

    ``dropouts``: a non-finite sensor value is a transducer dropout the monitor names (a card
    with sensor checks), else bad input. The valve history goes on past other bad channels,
    and past an ullage dropout with the last good ullage pressure.
    """

    def __init__(self, reference: StrokeReference | None, dropouts: bool) -> None:
        self._order = telemetry.ChannelOrder(catalog.CHANNELS)
        self._features = telemetry.ValveFeatureStream(reference)
        self.dropouts = dropouts
        self.reset()

    def reset(self) -> None:
        """A new run."""
        self._features.reset()
        self._last_ullage = math.nan

    def push(self, frame, valves) -> np.ndarray:
        """The (len(ALL_INPUTS),) inputs of a sample (``valves`` None: its ValveStates were
        lost, the features held); ValueError saying why there are none."""
        order = self._order(frame.channel_names)
        values = np.asarray(frame.values, dtype=np.float64)
        if len(values) != len(order):
            raise ValueError(f"{len(values)} values for {len(order)} channels")
        sensors = values[order]
        finite = np.isfinite(sensors)
        if not finite.all() and not self.dropouts:
            bad = [c for c, ok in zip(catalog.CHANNELS, finite, strict=True) if not ok]
            raise ValueError(f"non-finite values in {bad}")
        ullage = float(sensors[_ULLAGE]) if finite[_ULLAGE] else self._last_ullage
        if not np.isfinite(ullage):
            raise ValueError("no ullage pressure yet for the LRV shifts")
        held = sensors.copy()
        held[_ULLAGE] = ullage
        if valves is None:
            features = self._features.push_lost(float(frame.elapsed), held)
        else:
            features = self._features.push(valves, held)
        if features is None:
            raise ValueError("valve states without limit-switch telemetry")
        self._last_ullage = ullage
        return np.concatenate([sensors, features, self._features.checks])
