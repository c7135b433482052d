"""The telemetry schema every package shares: sensor channels, valves, anomaly classes.

This module is the one place that defines these facts. Detector, classifier, nodes, bag
tools and docs import them from here; nothing else spells a channel or class name.
"""

from __future__ import annotations

from dataclasses import dataclass
from enum import IntEnum, StrEnum

import numpy as np

#: Sensor channels in output order (columns of ``trial.sensors`` and ``SensorFrame.values``).
CHANNELS: tuple[str, ...] = (
    "tower_pressure",
    "tower_temperature",
    "bottle_pressure",
    "bottle_temperature",
    "ullage_pressure",
    "ullage_temperature",
    "lox_level",
)

#: SI unit of each channel, same order as :data:`CHANNELS`.
CHANNEL_UNITS: tuple[str, ...] = ("Pa", "K", "Pa", "K", "Pa", "K", "m")

#: Valves in output order (columns of ``trial.valve_position`` and ``ValveStates``).
VALVES: tuple[str, ...] = ("SOV-TOW", "SOV-HB", "SOV-PT1", "SOV-PT2", "LRV")


class Component(StrEnum):
    """A failing component of the catalog; SOV-PT1 and SOV-PT2 fail together."""

    SOV_TOW = "SOV-TOW"
    SOV_HB = "SOV-HB"
    SOV_PT = "SOV-PT1,2"
    LRV = "LRV"


class FailureMode(StrEnum):
    """The kind of valve failure a class injects."""

    NOMINAL = "nominal"
    FAIL_CLOSED = "fail closed"
    FAIL_OPEN = "fail open"
    INTERNAL_LEAKAGE = "internal leakage"
    SLOW_OPENING = "slow opening"
    SLOW_CLOSING = "slow closing"
    HIGH_CRACK = "high crack"
    LOW_CRACK = "low crack"
    LOCKUP_FAILURE = "lockup failure"
    HIGH_RESEAT = "high reseat"
    LOW_RESEAT = "low reseat"


class Duration(StrEnum):
    """How long an injected anomaly lasts (design.md, anomaly catalog)."""

    NONE = "none"  # nominal
    SHORT = "short"  # about 1 s: fail open, fail closed
    MEDIUM = "medium"  # 40-100 s: internal leakage
    TO_END = "to end"  # from the start time to the end of the run


@dataclass(frozen=True)
class AnomalyClass:
    """One of the 25 classes: its id, component, failure mode and duration kind."""

    id: int
    component: Component | None
    mode: FailureMode
    duration: Duration

    @property
    def name(self) -> str:
        if self.component is None:
            return "nominal"
        return f"{self.component.value} {self.mode.value}"


def _duration(mode: FailureMode) -> Duration:
    if mode in (FailureMode.FAIL_OPEN, FailureMode.FAIL_CLOSED):
        return Duration.SHORT
    if mode is FailureMode.INTERNAL_LEAKAGE:
        return Duration.MEDIUM
    return Duration.TO_END


def _build() -> tuple[AnomalyClass, ...]:
    sov_modes = (
        FailureMode.FAIL_CLOSED,
        FailureMode.FAIL_OPEN,
        FailureMode.INTERNAL_LEAKAGE,
        FailureMode.SLOW_OPENING,
        FailureMode.SLOW_CLOSING,
    )
    lrv_modes = (
        FailureMode.HIGH_CRACK,
        FailureMode.LOW_CRACK,
        FailureMode.LOCKUP_FAILURE,
        FailureMode.FAIL_CLOSED,
        FailureMode.FAIL_OPEN,
        FailureMode.SLOW_OPENING,
        FailureMode.SLOW_CLOSING,
        FailureMode.HIGH_RESEAT,
        FailureMode.LOW_RESEAT,
    )
    classes = [AnomalyClass(0, None, FailureMode.NOMINAL, Duration.NONE)]
    for component in (Component.SOV_TOW, Component.SOV_HB, Component.SOV_PT):
        for mode in sov_modes:
            classes.append(AnomalyClass(len(classes), component, mode, _duration(mode)))
    for mode in lrv_modes:
        classes.append(AnomalyClass(len(classes), Component.LRV, mode, _duration(mode)))
    return tuple(classes)


#: All 25 classes; index = class id.
ANOMALY_CLASSES: tuple[AnomalyClass, ...] = _build()

#: Class names; index = class id.
CLASSES: tuple[str, ...] = tuple(c.name for c in ANOMALY_CLASSES)

NOMINAL: int = 0
N_CLASSES: int = len(CLASSES)

#: Failure modes whose post-failure residuals look alike on one component (paper lesson 4, Fig. 6).
CONFUSABLE_MODES: frozenset[FailureMode] = frozenset(
    {
        FailureMode.FAIL_OPEN,
        FailureMode.INTERNAL_LEAKAGE,
        FailureMode.SLOW_OPENING,
        FailureMode.SLOW_CLOSING,
    }
)


def confusable_set(class_id: int) -> frozenset[int]:
    """Class ids accepted for ``class_id`` after its failure has ended (itself included).

    Per component: fail open, internal leakage, slow opening and slow closing are confusable
    once the valve is no longer failed. Other classes are confusable only with themselves.
    """
    c = class_by_id(class_id)
    if c.mode not in CONFUSABLE_MODES:
        return frozenset({class_id})
    return frozenset(
        k.id for k in ANOMALY_CLASSES if k.component is c.component and k.mode in CONFUSABLE_MODES
    )


def class_by_id(class_id: int) -> AnomalyClass:
    """The class with this id; ValueError naming the id when there is none."""
    if isinstance(class_id, bool) or not isinstance(class_id, int | np.integer):
        raise ValueError(f"class_id must be an integer in 0..{N_CLASSES - 1}, got {class_id!r}")
    if not 0 <= int(class_id) < N_CLASSES:
        raise ValueError(f"class_id must be in 0..{N_CLASSES - 1}, got {class_id}")
    return ANOMALY_CLASSES[int(class_id)]


# --- Time grid and phases of a trial (design.md, "The plant") ---------------------------------

#: Samples per trial on the uniform output grid.
N_SAMPLES: int = 2721
#: Length of a trial, s.
DURATION: float = 1250.0
#: Output sample period, s (1250 / 2720).
SAMPLE_PERIOD: float = DURATION / (N_SAMPLES - 1)
#: Operation phases: (name, start s, end s).
PHASES: tuple[tuple[str, float, float], ...] = (
    ("propellant loading", 0.0, 1100.0),
    ("valve test", 1100.0, 1200.0),
    ("pre-launch pressurization", 1200.0, 1250.0),
)


def sample_times() -> np.ndarray:
    """The output grid, s: k * 1250 / 2720 for k = 0..2720 (exact at integer seconds)."""
    return np.arange(N_SAMPLES, dtype=np.float64) * DURATION / (N_SAMPLES - 1)


# --- Valve telemetry: the discrete instruments a ground system records (docs/plant.md) -------

#: Valves with a controller command (open/close); the LRV is self-actuated (relief), and only
#: its lockup is commanded.
COMMANDED_VALVES: tuple[str, ...] = ("SOV-TOW", "SOV-HB", "SOV-PT1", "SOV-PT2")

#: Limit-switch thresholds on the poppet position (0 closed .. 1 open): the closed switch is
#: made at or below the first, the open switch at or above the second.
CLOSED_SWITCH_POSITION: float = 0.02
OPEN_SWITCH_POSITION: float = 0.98

#: Time resolution of discrete-event timestamps, s (1 kHz change-of-state acquisition).
EVENT_RESOLUTION_S: float = 1.0e-3


class ValveEvent(IntEnum):
    """Kinds of discrete valve-telemetry events (``ValveStates.event_kind`` values)."""

    COMMAND_OPEN = 0
    COMMAND_CLOSE = 1
    LOCKUP = 2
    UNLOCK = 3
    CLOSED_SWITCH_BREAK = 4
    CLOSED_SWITCH_MAKE = 5
    OPEN_SWITCH_MAKE = 6
    OPEN_SWITCH_BREAK = 7


def _valve_feature_names() -> tuple[tuple[str, str], ...]:
    out: list[tuple[str, str]] = []
    for v in COMMANDED_VALVES:
        key = v.lower().replace("-", "_")
        out += [
            (f"{key}_open_delay_excess", "s"),
            (f"{key}_open_travel_excess", "s"),
            (f"{key}_close_delay_excess", "s"),
            (f"{key}_close_travel_excess", "s"),
            (f"{key}_uncommanded", "s"),
        ]
    out += [
        ("lrv_open_travel_excess", "s"),
        ("lrv_close_travel_excess", "s"),
        ("lrv_uncommanded", "s"),
        ("lrv_partial_stroke", "s"),
        ("lrv_crack_shift", "Pa"),
        ("lrv_reseat_shift", "Pa"),
    ]
    return tuple(out)


#: Features derived causally from the valve telemetry at every sample (propanom_sim.valve_features):
#: stroke-time excesses over the design stroke, uncommanded excursions, LRV crack/reseat shifts.
VALVE_FEATURES: tuple[str, ...] = tuple(n for n, _ in _valve_feature_names())
VALVE_FEATURE_UNITS: tuple[str, ...] = tuple(u for _, u in _valve_feature_names())

#: Model and detector input sets: the paper's 7 channels, or those plus the valve features.
INPUT_SETS: dict[str, tuple[str, ...]] = {
    "sensors": CHANNELS,
    "sensors+valves": CHANNELS + VALVE_FEATURES,
}
