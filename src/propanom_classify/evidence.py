"""What the monitor's checks saw at one sample: the alarm's inputs and their parts.

The detector node of a monitor card publishes it (DetectionFractions' evidence fields), the
monitor node turns it into the state; batch ``Monitor.assess`` takes its reasons from it too.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from propanom_classify.reasons import alarm_reason


@dataclass
class Evidence:
    """What the monitor's checks saw at one sample: the alarm's inputs and their parts.

    ``fraction`` is the causal alarm fraction without the band check (the detector's overall
    over the card's alarm threshold, the valve limit checks), 1 = alarm level; the rest are
    its parts, for the reason an alarm gives.
    """

    fraction: float
    band_fraction: float  # NaN: no band check at this sample
    sensor_channel: int  # a channel failing its sensor checks here (catalog.CHANNELS), or -1
    detector_channels: tuple[str, ...]
    detector_per_channel: np.ndarray  # the detector's causal fraction per channel (its cutoff)
    valve_fractions: np.ndarray | None = None  # (31,) each valve check over its limit
    valve_features: np.ndarray | None = None  # (31,) the feature each check judged
    band_channels: tuple[str, ...] = ()
    band_per_channel: np.ndarray | None = None  # each band channel's fraction, 1 = edge
    detection: Any = None  # the detector's provisional StreamFractions of the sample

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
