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
    """The trained class with this id; ValueError naming the id when there is none.

    Out-of-catalog fault ids (:data:`NOVEL`, 100 up) are not trained classes: they raise too,
    with a message that points to :func:`novel_by_id`.
    """
    if isinstance(class_id, bool) or not isinstance(class_id, int | np.integer):
        raise ValueError(f"class_id must be an integer in 0..{N_CLASSES - 1}, got {class_id!r}")
    if not 0 <= int(class_id) < N_CLASSES:
        if is_novel(class_id):
            raise ValueError(
                f"class_id {int(class_id)} is the out-of-catalog fault "
                f"{_NOVEL_BY_ID[int(class_id)].name!r} (catalog.novel_by_id), "
                f"not a trained class in 0..{N_CLASSES - 1}"
            )
        raise ValueError(f"class_id must be in 0..{N_CLASSES - 1}, got {class_id}")
    return ANOMALY_CLASSES[int(class_id)]


# --- Out-of-catalog faults: for evaluation only (docs/plant.md) ------------------------------


class NovelKind(StrEnum):
    """Where an out-of-catalog fault acts: on a measured sensor, on the plant itself, or on
    a valve's instruments (its limit switches, its telemetry; the valve itself is healthy)."""

    SENSOR = "sensor"
    PLANT = "plant"
    INSTRUMENT = "instrument"


class NovelMode(StrEnum):
    """The failure an out-of-catalog fault injects."""

    BIAS = "bias"
    DRIFT = "drift"
    STUCK = "stuck"
    NOISE_BURST = "noise burst"
    DROPOUT = "dropout"
    BOTTLE_LEAK = "bottle external leak"
    ULLAGE_LEAK = "ullage external leak"
    SOURCE_SAG = "source pressure sag"
    PT1_FAIL_CLOSED = "SOV-PT1 fail closed alone"
    LOX_SLOW = "LO2 loading slow"
    LOX_FAST = "LO2 loading fast"
    SWITCH_BROKEN = "switch broken"
    SWITCH_STUCK = "switch stuck made"
    SWITCH_CHATTER = "switch chatter"
    VALVE_TELEMETRY_DROPOUT = "valve telemetry dropout"


class Switch(StrEnum):
    """A valve's limit switches: made at the open end or on the seat."""

    OPEN = "open"
    CLOSED = "closed"


#: The limit switches in code order (``Switch``: 1 open, 2 closed; 0 none).
SWITCHES: tuple[Switch, ...] = (Switch.OPEN, Switch.CLOSED)


#: Sensor fault modes in id order: id = NOVEL_SENSOR_BASE + 5 * channel index + mode index.
SENSOR_FAULT_MODES: tuple[NovelMode, ...] = (
    NovelMode.BIAS,
    NovelMode.DRIFT,
    NovelMode.STUCK,
    NovelMode.NOISE_BURST,
    NovelMode.DROPOUT,
)
#: Plant fault modes in id order: id = NOVEL_PLANT_BASE + index.
PLANT_FAULT_MODES: tuple[NovelMode, ...] = (
    NovelMode.BOTTLE_LEAK,
    NovelMode.ULLAGE_LEAK,
    NovelMode.SOURCE_SAG,
    NovelMode.PT1_FAIL_CLOSED,
    NovelMode.LOX_SLOW,
    NovelMode.LOX_FAST,
)
#: Instrument fault modes of one limit switch, in id order:
#: id = NOVEL_INSTRUMENT_BASE + 6 * valve index + 3 * switch index + mode index; the valve
#: telemetry dropout (all of ValveStates missing for a span) follows them.
SWITCH_FAULT_MODES: tuple[NovelMode, ...] = (
    NovelMode.SWITCH_BROKEN,
    NovelMode.SWITCH_STUCK,
    NovelMode.SWITCH_CHATTER,
)
NOVEL_SENSOR_BASE: int = 100
NOVEL_PLANT_BASE: int = 140
NOVEL_INSTRUMENT_BASE: int = 150
_N_SENSOR_FAULTS = len(CHANNELS) * len(SENSOR_FAULT_MODES)

_SENSOR_SHORT = {
    NovelMode.BIAS: "bias",
    NovelMode.DRIFT: "drift",
    NovelMode.STUCK: "stuck",
    NovelMode.NOISE_BURST: "noise",
    NovelMode.DROPOUT: "dropout",
}
_PLANT_SHORT = {
    NovelMode.BOTTLE_LEAK: "bottle leak",
    NovelMode.ULLAGE_LEAK: "ullage leak",
    NovelMode.SOURCE_SAG: "source sag",
    NovelMode.PT1_FAIL_CLOSED: "PT1 closed",
    NovelMode.LOX_SLOW: "LO2 slow",
    NovelMode.LOX_FAST: "LO2 fast",
}
_INSTRUMENT_SHORT = {
    NovelMode.SWITCH_BROKEN: "broken",
    NovelMode.SWITCH_STUCK: "stuck",
    NovelMode.SWITCH_CHATTER: "chatter",
}


@dataclass(frozen=True)
class NovelFault:
    """An out-of-catalog fault: never trained on, simulated for evaluation only.

    ``kind``: "sensor" (the measured value of ``channel`` is wrong, the plant is healthy),
    "plant" (the physics changes; ``channel`` is None) or "instrument" (``switch`` of
    ``valve`` reads wrong, or, with neither, the valve telemetry is missing; the valves are
    healthy). ``mode``: a :class:`NovelMode` value.
    """

    id: int
    name: str
    kind: str
    channel: str | None
    mode: str
    valve: str | None = None
    switch: str | None = None

    @property
    def short_name(self) -> str:
        """A short label for plots and tables, e.g. "bias P_bottle", "bottle leak",
        "broken SOV-HB closed"."""
        mode = NovelMode(self.mode)
        if self.kind == NovelKind.INSTRUMENT:
            if self.switch is None:
                return "valve telemetry dropout"
            return f"{_INSTRUMENT_SHORT[mode]} {self.valve} {self.switch}"
        if self.channel is None:
            return _PLANT_SHORT[mode]
        return f"{_SENSOR_SHORT[mode]} {CHANNEL_SHORT[self.channel]}"

    @property
    def channel_index(self) -> int | None:
        """Index of ``channel`` in :data:`CHANNELS` (None for plant faults)."""
        return None if self.channel is None else CHANNELS.index(self.channel)


#: Short channel labels for display.
CHANNEL_SHORT: dict[str, str] = {
    "tower_pressure": "P_tower",
    "tower_temperature": "T_tower",
    "bottle_pressure": "P_bottle",
    "bottle_temperature": "T_bottle",
    "ullage_pressure": "P_ullage",
    "ullage_temperature": "T_ullage",
    "lox_level": "LO2 level",
}


def _build_novel() -> tuple[NovelFault, ...]:
    out = []
    for c, channel in enumerate(CHANNELS):
        for m, mode in enumerate(SENSOR_FAULT_MODES):
            out.append(
                NovelFault(
                    NOVEL_SENSOR_BASE + len(SENSOR_FAULT_MODES) * c + m,
                    f"{channel} sensor {mode.value}",
                    NovelKind.SENSOR.value,
                    channel,
                    mode.value,
                )
            )
    for m, mode in enumerate(PLANT_FAULT_MODES):
        out.append(
            NovelFault(NOVEL_PLANT_BASE + m, mode.value, NovelKind.PLANT.value, None, mode.value)
        )
    for valve in VALVES:
        for switch in SWITCHES:
            for mode in SWITCH_FAULT_MODES:
                out.append(
                    NovelFault(
                        switch_fault_id(valve, switch, mode),
                        f"{valve} {switch.value} {mode.value}",
                        NovelKind.INSTRUMENT.value,
                        None,
                        mode.value,
                        valve,
                        switch.value,
                    )
                )
    mode = NovelMode.VALVE_TELEMETRY_DROPOUT
    out.append(
        NovelFault(VALVE_TELEMETRY_DROPOUT_ID, mode.value, NovelKind.INSTRUMENT.value, None, mode)
    )
    return tuple(out)


def switch_fault_id(valve: str, switch: str, mode: str) -> int:
    """Id of the instrument fault ``mode`` (a :data:`SWITCH_FAULT_MODES` value) of one
    limit ``switch`` ("open" or "closed") of ``valve``."""
    return (
        NOVEL_INSTRUMENT_BASE
        + len(SWITCHES) * len(SWITCH_FAULT_MODES) * VALVES.index(valve)
        + len(SWITCH_FAULT_MODES) * SWITCHES.index(Switch(switch))
        + SWITCH_FAULT_MODES.index(NovelMode(mode))
    )


#: Id of the valve telemetry dropout (ValveStates missing for a span).
VALVE_TELEMETRY_DROPOUT_ID: int = NOVEL_INSTRUMENT_BASE + 5 * 2 * 3


#: The out-of-catalog faults (ids 100-134 sensor faults, 140-145 plant faults, 150-180
#: instrument faults: 30 limit-switch faults, then the valve telemetry dropout). The classifier
#: is never trained on them and model selection never sees them: dataset writers, the
#: generator and training refuse their ids (:func:`require_trained`).
NOVEL: tuple[NovelFault, ...] = _build_novel()
_NOVEL_BY_ID: dict[int, NovelFault] = {f.id: f for f in NOVEL}
#: Ids of :data:`NOVEL`, in order.
NOVEL_IDS: tuple[int, ...] = tuple(f.id for f in NOVEL)


def is_novel(class_id: object) -> bool:
    """Whether ``class_id`` is the id of an out-of-catalog fault (:data:`NOVEL`)."""
    if isinstance(class_id, bool) or not isinstance(class_id, int | np.integer):
        return False
    return int(class_id) in _NOVEL_BY_ID


def novel_by_id(class_id: int) -> NovelFault:
    """The out-of-catalog fault with this id; ValueError naming the id when there is none."""
    if not is_novel(class_id):
        raise ValueError(
            f"class_id {class_id!r} is not an out-of-catalog fault "
            f"(ids {NOVEL_SENSOR_BASE}-{NOVEL_SENSOR_BASE + _N_SENSOR_FAULTS - 1} sensor, "
            f"{NOVEL_PLANT_BASE}-{NOVEL_PLANT_BASE + len(PLANT_FAULT_MODES) - 1} plant, "
            f"{NOVEL_INSTRUMENT_BASE}-{VALVE_TELEMETRY_DROPOUT_ID} instrument)"
        )
    return _NOVEL_BY_ID[int(class_id)]


def sensor_fault_id(channel: str, mode: str) -> int:
    """Id of the sensor fault ``mode`` (a :class:`NovelMode` value) on ``channel``."""
    return (
        NOVEL_SENSOR_BASE
        + len(SENSOR_FAULT_MODES) * CHANNELS.index(channel)
        + SENSOR_FAULT_MODES.index(NovelMode(mode))
    )


def class_name(class_id: int) -> str:
    """Name of a trained class (0..24) or of an out-of-catalog fault (100 up)."""
    if is_novel(class_id):
        return _NOVEL_BY_ID[int(class_id)].name
    return class_by_id(class_id).name


def require_trained(class_id: object, where: str = "") -> int:
    """``class_id`` as an int if it is a trained class (0..24); ValueError naming it if not.

    Training, dataset and model-selection entry points call this: an out-of-catalog fault id
    is refused with a message saying those faults are for evaluation only.
    """
    prefix = f"{where}: " if where else ""
    if is_novel(class_id):
        f = _NOVEL_BY_ID[int(class_id)]  # type: ignore[arg-type]
        raise ValueError(
            f"{prefix}class_id {f.id} is the out-of-catalog fault {f.name!r}: novel faults are "
            f"for evaluation only, never for training, datasets or model selection "
            f"(trained classes are 0..{N_CLASSES - 1})"
        )
    if isinstance(class_id, bool) or not isinstance(class_id, int | np.integer):
        raise ValueError(
            f"{prefix}class_id must be an integer in 0..{N_CLASSES - 1}, got {class_id!r}"
        )
    if not 0 <= int(class_id) < N_CLASSES:
        raise ValueError(f"{prefix}class_id must be in 0..{N_CLASSES - 1}, got {class_id}")
    return int(class_id)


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


#: Gas volumes that valves can hold closed: (name, pressure channel, the valves that close it).
#: Their pressure slopes while closed are valve features (propanom_sim.twin.valve_features).
ISOLATED_VOLUMES: tuple[tuple[str, str, tuple[str, ...]], ...] = (
    ("tower", "tower_pressure", ("SOV-TOW", "SOV-HB")),
    ("bottle", "bottle_pressure", ("SOV-HB", "SOV-PT1", "SOV-PT2")),
)


def valve_key(valve: str) -> str:
    """A valve's name as it prefixes its features and parameters ("SOV-PT1" -> "sov_pt1")."""
    return valve.lower().replace("-", "_")


def _valve_feature_names() -> tuple[tuple[str, str], ...]:
    out: list[tuple[str, str]] = []
    for v in COMMANDED_VALVES:
        key = valve_key(v)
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
        ("lrv_unlock_delay_excess", "s"),
        ("lrv_uncommanded", "s"),
        ("lrv_partial_stroke", "s"),
        ("lrv_crack_shift", "Pa"),
        ("lrv_reseat_shift", "Pa"),
    ]
    for name, _, _ in ISOLATED_VOLUMES:
        out += [(f"{name}_isolated_slope", "Pa/s"), (f"{name}_isolated_age", "s")]
    return tuple(out)


#: Features derived causally from the valve telemetry at every sample
#: (propanom_sim.twin.valve_features):
#: stroke-time excesses over the design stroke, uncommanded excursions, LRV crack/reseat shifts,
#: the pressure slopes of the volumes the valves hold closed.
VALVE_FEATURES: tuple[str, ...] = tuple(n for n, _ in _valve_feature_names())
VALVE_FEATURE_UNITS: tuple[str, ...] = tuple(u for _, u in _valve_feature_names())

#: The switch checks at every sample (propanom_sim.twin.valve_features): per valve, 0 its
#: switches agree with its command and the pressures, -1 a disagreement the pressures have
#: not told yet, 1 its open switch lies, 2 its closed switch lies; then 1 where the sample's
#: valve telemetry was lost. Monitor inputs (not the model's): they make the operator state.
SWITCH_CHECKS: tuple[str, ...] = (
    *(f"{valve_key(v)}_switch_check" for v in VALVES),
    "valve_telemetry_lost",
)

#: Model and detector input sets: the paper's 7 channels, or those plus the valve features.
INPUT_SETS: dict[str, tuple[str, ...]] = {
    "sensors": CHANNELS,
    "sensors+valves": CHANNELS + VALVE_FEATURES,
}
