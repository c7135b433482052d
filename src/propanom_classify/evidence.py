"""What the monitor's checks saw at one sample: the alarm's inputs and their parts.

The detector node of a monitor card publishes it (DetectionFractions' evidence fields:
:func:`fill_message`), the monitor node reads it back (:func:`evidence_of`) and turns it into
the state; batch ``Monitor.assess`` takes its reasons from it too. Plain Python on the
message's fields: no rclpy.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from propanom_classify.instrument_faults import (
    NO_INSTRUMENT,
    instrument_names,
    instrument_of_names,
)
from propanom_classify.reasons import alarm_reason
from propanom_sim import catalog

#: Channel value of a sample with no sensor fault.
NO_CHANNEL = -1


@dataclass
class Evidence:
    """What the monitor's checks saw at one sample: the alarm's inputs and their parts.

    ``fraction`` is the causal alarm fraction without the band check (the detector's overall
    over the card's alarm threshold, the valve limit checks), 1 = alarm level; the rest are
    its parts, for the reason an alarm gives.
    """

    fraction: float
    band_fraction: float  # NaN: no band check at this sample
    sensor_channel: int  # a channel failing its sensor checks here (catalog.CHANNELS), NO_CHANNEL
    detector_channels: tuple[str, ...]
    detector_per_channel: np.ndarray  # the detector's causal fraction per channel (its cutoff)
    valve_fractions: np.ndarray | None = None  # (31,) each valve check over its limit
    valve_features: np.ndarray | None = None  # (31,) the feature each check judged
    band_channels: tuple[str, ...] = ()
    band_per_channel: np.ndarray | None = None  # each band channel's fraction, 1 = edge
    detection: Any = None  # the detector's provisional StreamFractions of the sample
    instrument: int = NO_INSTRUMENT  # a lying switch or lost telemetry here (instrument_at)
    switch_pending: bool = False  # a switch disagreement the pressures have not told yet

    @property
    def overall(self) -> float:
        """The whole causal alarm fraction (with the band check)."""
        return float(np.fmax(self.fraction, self.band_fraction))

    def reason(self, proba: np.ndarray, threshold: float) -> str:
        """Why an alarm raised here stands (:func:`reasons.alarm_reason`); ``threshold`` is
        the alarm rule's, which the detector's fractions are over."""
        return alarm_reason(
            np.asarray(self.detector_per_channel) / threshold,
            self.detector_channels,
            self.valve_fractions,
            self.valve_features,
            self.band_per_channel,
            self.band_channels,
            proba,
        )


def fill_message(msg: Any, evidence: Evidence, threshold: float) -> Any:
    """``msg`` (a DetectionFractions) with ``evidence`` in its evidence fields; ``threshold``
    is the card's alarm threshold."""
    msg.alarm_fraction = float(evidence.fraction)
    msg.alarm_threshold = float(threshold)
    msg.band_fraction = float(evidence.band_fraction)
    if evidence.band_per_channel is not None:
        msg.band_channel_names = list(evidence.band_channels)
        msg.band_per_channel = evidence.band_per_channel.tolist()
    if evidence.valve_fractions is not None:
        msg.valve_check_names = list(catalog.VALVE_FEATURES)
        msg.valve_check_fractions = evidence.valve_fractions.tolist()
        msg.valve_features = evidence.valve_features.tolist()
    if evidence.sensor_channel >= 0:
        msg.sensor_fault_channel = catalog.CHANNELS[evidence.sensor_channel]
    msg.instrument_valve, msg.instrument_switch = instrument_names(evidence.instrument)
    msg.switch_check_pending = bool(evidence.switch_pending)
    return msg


def evidence_of(msg):
    """The :class:`propanom_classify.evidence.Evidence` a provisional DetectionFractions
    carries; ValueError where it carries none (a detector run without a monitor card)."""
    if msg.final or not math.isfinite(msg.alarm_fraction):
        raise ValueError(
            "detection fractions without the monitor's evidence (run the detector node with "
            "monitor_card)"
        )
    valves = len(msg.valve_check_names) > 0
    if valves and tuple(msg.valve_check_names) != catalog.VALVE_FEATURES:
        raise ValueError(f"valve checks {list(msg.valve_check_names)} are not the catalog's")
    channel = msg.sensor_fault_channel
    if channel and channel not in catalog.CHANNELS:
        raise ValueError(f"sensor fault channel {channel!r} is not a catalog channel")
    band = len(msg.band_channel_names) > 0
    instrument = instrument_of_names(msg.instrument_valve, msg.instrument_switch)
    return Evidence(
        float(msg.alarm_fraction),
        float(msg.band_fraction),
        catalog.CHANNELS.index(channel) if channel else NO_CHANNEL,
        tuple(msg.channel_names),
        np.asarray(msg.per_channel, dtype=np.float64),
        np.asarray(msg.valve_check_fractions, dtype=np.float64) if valves else None,
        np.asarray(msg.valve_features, dtype=np.float64) if valves else None,
        tuple(msg.band_channel_names),
        np.asarray(msg.band_per_channel, dtype=np.float64) if band else None,
        instrument=instrument,
        switch_pending=bool(msg.switch_check_pending),
    )
