"""Trial settings: Monte Carlo dispersions and anomaly draws (paper Table A.1), validated.

``propanom_sim.twin.sampling.sample_settings(class_id, seed)`` draws one trial (that module: it
runs the fault-free plant, so it sits above the kernel, and this module, the value type the
kernel reads, below it). Every random setting is a bounded normal
at 3 sigma (mean = mid-range, sigma = half-range / 3, truncated to the range by rejection).
The dispersions come from the stream ``SeedSequence([seed, 0])`` and do not depend on the
class, so the nominal trial of a seed is the anomalous trial with the fault removed; anomaly
draws come from ``[seed, 1, class_id]`` and the sensor-noise seed from ``[seed, 2]``.
Nothing depends on how many workers draw trials.

Start times are drawn where the fault is exercised (see docs/plant.md and ``sampling``): the
dispersed plant is first run without a fault, and the draw uses that run's valve events (e.g. a
fail closed starts while its valve opens; a slow closing starts before a close command).

Internal-leak fractions are drawn from Table A.1 raised to the twin's measured minimum
detectable leak (``leak_bounds="detectable"``, the default; ``"table-a1"`` draws the paper's
bounds as printed): see :func:`generator_leak_log10_bounds` and docs/detectability.md.
``overrides`` sets anomaly fields for studies (e.g. a given leak at a given start).

Out-of-catalog faults (``catalog.NOVEL``, ids 100 up, evaluation only) are drawn by the same
``sample_settings(class_id, seed)``: same dispersions, their own fields (NaN for every other
class, and left out of :meth:`TrialSettings.to_dict` where unused), ranges in the
``NOVEL_*`` constants below and in docs/plant.md, "Out-of-catalog faults (evaluation only)".
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, fields
from typing import Any

import numpy as np

from propanom_sim import catalog
from propanom_sim.catalog import Component, Duration, FailureMode, NovelMode
from propanom_sim.twin.design import DEFAULT_DESIGN, PlantDesign
from propanom_sim.twin.plant_design import SENSOR_NOISE_SIGMA, TANK_VOLUME_M3

# --- Dispersion ranges: (low, high) of each bounded normal; also the validation range. -------
DISPERSIONS: dict[str, tuple[float, float]] = {
    "source_pressure_pa": (39.5e6, 42.5e6),
    "source_temperature_k": (280.0, 300.0),
    "ambient_temperature_k": (283.0, 303.0),
    "tower_band_high_pa": (35.5e6, 37.0e6),
    "tower_band_width_pa": (1.0e6, 2.0e6),
    "bottle_band_high_pa": (28.0e6, 30.0e6),
    "bottle_band_width_pa": (1.0e6, 2.0e6),
    "lrv_crack_pa": (172.0e3, 188.0e3),
    "lrv_band_width_pa": (8.0e3, 11.0e3),
    "valve_test_band_high_pa": (290.0e3, 310.0e3),
    "valve_test_band_width_pa": (10.0e3, 20.0e3),
    "prelaunch1_band_high_pa": (225.0e3, 235.0e3),
    "prelaunch2_band_high_pa": (265.0e3, 275.0e3),
    "prelaunch3_band_high_pa": (305.0e3, 315.0e3),
    "prelaunch_band_width_pa": (8.0e3, 12.0e3),
    "bottle_pressure0_pa": (18.0e6, 24.0e6),
    "tower_temperature0_k": (275.0, 310.0),
    "bottle_temperature0_k": (275.0, 310.0),
    "ullage_temperature0_k": (240.0, 290.0),
    "tank_wall_temperature0_k": (220.0, 270.0),
    "wall_temperature_offset_k": (-5.0, 5.0),
    "lox_initial_volume_m3": (0.3, 0.8),
    "lox_slow_fill_rate_m3s": (0.003, 0.006),
    "lox_slow_fill_end_s": (60.0, 120.0),
    "lox_final_ullage_fraction": (0.06, 0.09),
    "lox_fill_end_s": (990.0, 1090.0),
}

#: Validation ranges of the stored settings (the draws above land inside them).
RANGES: dict[str, tuple[float, float]] = {
    "source_pressure_pa": (30.0e6, 45.0e6),
    "source_temperature_k": (250.0, 330.0),
    "ambient_temperature_k": (250.0, 330.0),
    "tower_band_low_pa": (20.0e6, 40.0e6),
    "tower_band_high_pa": (20.0e6, 40.0e6),
    "bottle_band_low_pa": (10.0e6, 35.0e6),
    "bottle_band_high_pa": (10.0e6, 35.0e6),
    "lrv_crack_pa": (130.0e3, 400.0e3),
    "lrv_reseat_pa": (120.0e3, 400.0e3),
    "valve_test_band_low_pa": (150.0e3, 500.0e3),
    "valve_test_band_high_pa": (150.0e3, 500.0e3),
    "prelaunch1_band_low_pa": (150.0e3, 500.0e3),
    "prelaunch1_band_high_pa": (150.0e3, 500.0e3),
    "prelaunch2_band_low_pa": (150.0e3, 500.0e3),
    "prelaunch2_band_high_pa": (150.0e3, 500.0e3),
    "prelaunch3_band_low_pa": (150.0e3, 500.0e3),
    "prelaunch3_band_high_pa": (150.0e3, 500.0e3),
    "tower_pressure0_pa": (15.0e6, 42.0e6),
    "tower_temperature0_k": (250.0, 330.0),
    "bottle_pressure0_pa": (5.0e6, 35.0e6),
    "bottle_temperature0_k": (250.0, 330.0),
    "ullage_pressure0_pa": (120.0e3, 400.0e3),
    "ullage_temperature0_k": (150.0, 330.0),
    "tower_wall_temperature0_k": (250.0, 330.0),
    "bottle_wall_temperature0_k": (250.0, 330.0),
    "tank_wall_temperature0_k": (150.0, 330.0),
    "lox_initial_volume_m3": (0.0, 5.0),
    "lox_slow_fill_rate_m3s": (0.0, 0.05),
    "lox_slow_fill_end_s": (0.0, 300.0),
    "lox_fill_rate_m3s": (0.005, 0.1),
    "lox_final_ullage_fraction": (0.03, 0.5),
}

#: Table A.1 ranges per component: fail-open fraction, slow opening and slow closing delay (s).
FAIL_OPEN_FRACTION = {
    Component.SOV_TOW: (0.1, 0.3),
    Component.SOV_HB: (0.1, 0.3),
    Component.SOV_PT: (0.1, 0.3),
    Component.LRV: (0.1, 0.5),
}
SLOW_OPENING_DELAY_S = {
    Component.SOV_TOW: (0.1, 0.25),
    Component.SOV_HB: (0.1, 0.25),
    Component.SOV_PT: (0.025, 0.1),
    Component.LRV: (1.0, 3.0),
}
SLOW_CLOSING_DELAY_S = {
    Component.SOV_TOW: (5.0, 10.0),
    Component.SOV_HB: (1.0, 2.5),
    Component.SOV_PT: (1.5, 3.0),
    Component.LRV: (5.5, 7.5),
}
#: Crack/reseat shifts as multiples of the dispersed crack-reseat band width (not in the paper).
HIGH_CRACK_SHIFT = (0.5, 1.5)
LOW_CRACK_SHIFT = (0.3, 0.7)
HIGH_RESEAT_SHIFT = (0.3, 0.7)
LOW_RESEAT_SHIFT = (0.5, 1.5)
#: Durations (s) of short (fail open/closed) and medium (internal leakage) anomalies.
SHORT_DURATION_S = (0.8, 1.6)
MEDIUM_DURATION_S = (40.0, 100.0)
#: Start time H(t) switch of the internal-leak bounds (Table A.1).
LEAK_SWITCH_S = 1000.0
#: Seconds kept clear at both ends of the run for start times.
START_MARGIN_S = 5.0


#: Physical envelope of log10(leak area fraction) that validation accepts (any version of the
#: generator bounds, and the detectability sweep of docs/detectability.md, lie inside it).
LEAK_LOG10_LIMITS = (-6.0, -1.0)

#: Which internal-leak bounds ``sample_settings`` draws from: "table-a1" (the paper's Table A.1
#: as printed, the "before" of docs/detectability.md) or "detectable" (Table A.1 raised to the
#: twin's measured minimum detectable leak, :data:`DETECTABLE_LEAK_LOG10_LOWER`).
LEAK_BOUND_VERSIONS = ("table-a1", "detectable")
DEFAULT_LEAK_BOUNDS = "detectable"

#: log10 width kept above a raised lower bound (Table A.1's widths are 0.3-1.0) ...
MIN_LEAK_LOG10_WIDTH = 0.5
#: ... except at the cap LEAK_LOG10_LIMITS[1], where a raised lower bound stops this far below.
LEAK_CAP_LOG10_WIDTH = 0.2

#: Measured minimum detectable log10(leak area fraction) + margin as a step table in start
#: time: (edges s, lower bounds), lower[i] on [edges[i], edges[i+1]) (docs/detectability.md).
#: Produced by (detector fitted on 300 nominal runs, seeds 300000-300299, 5-fold cutoffs):
#:   propanom-detectability sweep --detector det300.npz --seeds 10 --out sweep.npz \
#:       --log10-fractions=-4.5,-4.25,...,-1   (15 values, step 0.25)
#:   propanom-detectability table --sweep sweep.npz --margin 0.25
# fmt: off
_LEAK_TABLE_EDGES_S = (
    0, 50, 100, 150, 200, 250, 300, 350, 400, 450, 500, 550, 600, 650, 700, 750, 800, 850,
    900, 950, 1000, 1050, 1100, 1125, 1150, 1175, 1205, 1250,
)
DETECTABLE_LEAK_LOG10_LOWER: dict[Component, tuple[tuple[float, ...], tuple[float, ...]]] = {
    Component.SOV_TOW: (_LEAK_TABLE_EDGES_S, (
        -1.25, -1.25, -1.25, -1.29, -1.37, -1.62, -1.80, -1.83, -2.27, -2.30, -2.28,
        -2.25, -2.25, -2.27, -2.29, -2.37, -2.50, -2.50, -2.56, -2.27, -2.04, -2.03,
        -2.03, -2.04, -2.04, -1.28, -1.28,
    )),
    Component.SOV_HB: (_LEAK_TABLE_EDGES_S, (
        -1.25, -1.25, -1.28, -1.37, -1.75, -1.87, -2.02, -2.03, -2.28, -2.52, -2.27,
        -2.27, -2.27, -2.27, -2.31, -2.50, -2.52, -2.53, -2.62, -2.28, -2.12, -2.12,
        -2.25, -2.27, -2.27, -1.30, -1.30,
    )),
    Component.SOV_PT: (_LEAK_TABLE_EDGES_S, (
        -1.05, -0.77, -0.75, -0.75, -1.28, -1.54, -1.55, -1.58, -1.87, -2.04, -1.81,
        -1.81, -1.79, -1.79, -1.87, -2.03, -2.03, -2.06, -2.28, -2.03, -2.03, -2.12,
        -2.33, -2.52, -2.54, -1.87, -1.87,
    )),
}
# fmt: on


def leak_log10_bounds(component: Component, start_s: float) -> tuple[float, float]:
    """Table A.1 bounds of log10(leak area fraction) for a leak starting at ``start_s``."""
    h = 1.0 if start_s > LEAK_SWITCH_S else 0.0
    if component is Component.SOV_TOW:
        return (-2.8 - 1.2 * h, -1.8 - 1.2 * h)
    if component is Component.SOV_HB:
        return (-2.3 - 0.7 * h, -1.7 - 0.3 * h)
    if component is Component.SOV_PT:
        return (-2.52, -2.0)
    raise ValueError(f"component {component.value} has no internal-leakage mode")


#: The one anomaly parameter field each failure mode uses (None: no parameter).
MODE_PARAMETER: dict[FailureMode, str | None] = {
    FailureMode.NOMINAL: None,
    FailureMode.FAIL_CLOSED: None,
    FailureMode.FAIL_OPEN: "fail_open_fraction",
    FailureMode.INTERNAL_LEAKAGE: "leak_area_fraction",
    FailureMode.SLOW_OPENING: "slow_opening_delay_s",
    FailureMode.SLOW_CLOSING: "slow_closing_delay_s",
    FailureMode.HIGH_CRACK: "lrv_anomalous_crack_pa",
    FailureMode.LOW_CRACK: "lrv_anomalous_crack_pa",
    FailureMode.LOCKUP_FAILURE: None,
    FailureMode.HIGH_RESEAT: "lrv_anomalous_reseat_pa",
    FailureMode.LOW_RESEAT: "lrv_anomalous_reseat_pa",
}
ANOMALY_PARAMETERS: tuple[str, ...] = (
    "fail_open_fraction",
    "leak_area_fraction",
    "slow_opening_delay_s",
    "slow_closing_delay_s",
    "lrv_anomalous_crack_pa",
    "lrv_anomalous_reseat_pa",
)

NAN = float("nan")

# --- Out-of-catalog faults (evaluation only; docs/plant.md) -----------------------------------
#: Sensor faults are sized in the channel's noise sigma (plant_design.SENSOR_NOISE_SIGMA):
#: bias step |b| (random sign), from its start to the end of the run.
NOVEL_BIAS_SIGMAS = (3.0, 20.0)
#: Drift: a ramp of random sign that reaches NOVEL_DRIFT_SIGMAS in NOVEL_DRIFT_TIME_S (s),
#: then keeps going to the end of the run.
NOVEL_DRIFT_SIGMAS = (5.0, 20.0)
NOVEL_DRIFT_TIME_S = (120.0, 600.0)
#: Noise burst: extra white noise of NOVEL_NOISE_FACTOR x sigma for NOVEL_NOISE_DURATION_S.
NOVEL_NOISE_FACTOR = (3.0, 10.0)
NOVEL_NOISE_DURATION_S = (20.0, 120.0)
#: Dropout to NaN for NOVEL_DROPOUT_DURATION_S.
NOVEL_DROPOUT_DURATION_S = (5.0, 60.0)
#: Start times (uniform, s) of the faults that last to the end: bias and stuck, drift.
NOVEL_STEP_START_S = (START_MARGIN_S, 1200.0)
NOVEL_DRIFT_START_S = (START_MARGIN_S, 1000.0)
#: External leak to ambient, log10 of its CdA (m^2): Helium Bottle, ullage; start uniform.
NOVEL_BOTTLE_LEAK_LOG10_CDA = (-8.5, -7.0)
NOVEL_ULLAGE_LEAK_LOG10_CDA = (-6.0, -5.0)
NOVEL_LEAK_START_S = (START_MARGIN_S, 1150.0)
#: Source pressure sag: depth (Pa) reached linearly over the ramp (s), held to the end.
NOVEL_SAG_PA = (2.0e6, 6.0e6)
NOVEL_SAG_RAMP_S = (60.0, 300.0)
#: Off-nominal LO2 loading: fast-fill rate factor from the start time (slow, fast).
NOVEL_LOX_SLOW_FACTOR = (0.70, 0.85)
NOVEL_LOX_FAST_FACTOR = (1.15, 1.30)
#: Limit-switch chatter: the made contact of a healthy valve opens for 5-30 ms (uniform)
#: at random moments, NOVEL_CHATTER_INTERVAL_S apart on average (exponential), for
#: NOVEL_CHATTER_DURATION_S; a contact worn or loose in its mount.
NOVEL_CHATTER_OPEN_S = (0.005, 0.030)
NOVEL_CHATTER_INTERVAL_S = 2.0
NOVEL_CHATTER_DURATION_S = (20.0, 120.0)
#: Valve telemetry dropout: no ValveStates message for NOVEL_VALVE_DROPOUT_DURATION_S.
NOVEL_VALVE_DROPOUT_DURATION_S = (5.0, 60.0)

#: The parameter fields of each out-of-catalog mode.
NOVEL_MODE_PARAMETERS: dict[NovelMode, tuple[str, ...]] = {
    NovelMode.BIAS: ("sensor_bias",),
    NovelMode.DRIFT: ("sensor_drift_rate_per_s",),
    NovelMode.STUCK: (),
    NovelMode.NOISE_BURST: ("sensor_noise_sigma",),
    NovelMode.DROPOUT: (),
    NovelMode.BOTTLE_LEAK: ("external_leak_cda_m2",),
    NovelMode.ULLAGE_LEAK: ("external_leak_cda_m2",),
    NovelMode.SOURCE_SAG: ("source_sag_pa", "source_sag_ramp_s"),
    NovelMode.PT1_FAIL_CLOSED: (),
    NovelMode.LOX_SLOW: ("lox_rate_factor",),
    NovelMode.LOX_FAST: ("lox_rate_factor",),
    NovelMode.SWITCH_BROKEN: (),
    NovelMode.SWITCH_STUCK: (),
    NovelMode.SWITCH_CHATTER: (),
    NovelMode.VALVE_TELEMETRY_DROPOUT: (),
}
NOVEL_PARAMETERS: tuple[str, ...] = (
    "sensor_bias",
    "sensor_drift_rate_per_s",
    "sensor_noise_sigma",
    "external_leak_cda_m2",
    "source_sag_pa",
    "source_sag_ramp_s",
    "lox_rate_factor",
)
#: Out-of-catalog modes that last a window; every other one lasts to the end of the run.
NOVEL_WINDOWED = (
    NovelMode.NOISE_BURST,
    NovelMode.DROPOUT,
    NovelMode.SWITCH_CHATTER,
    NovelMode.VALVE_TELEMETRY_DROPOUT,
)
#: Validation envelopes (what overrides may set; the draws lie inside): sensor faults in
#: noise sigmas of their channel, leaks in log10 CdA.
NOVEL_LIMITS: dict[str, tuple[float, float]] = {
    "sensor_bias": (0.5, 100.0),
    "sensor_drift_rate_per_s": (1.0e-4, 1.0),
    "sensor_noise_sigma": (0.5, 100.0),
    "external_leak_cda_m2": (-10.0, -3.0),
    "source_sag_pa": (1.0e5, 15.0e6),
    "source_sag_ramp_s": (1.0, catalog.DURATION),
}
NOVEL_LOX_LIMITS = {NovelMode.LOX_SLOW: (0.3, 0.99), NovelMode.LOX_FAST: (1.01, 2.0)}


@dataclass(frozen=True)
class TrialSettings:
    """Everything that defines one trial. Pressures Pa, temperatures K, times s, volumes m^3.

    Anomaly fields are NaN where they do not apply (all of them for the nominal class);
    ``anomaly_start_s``/``anomaly_end_s`` are NaN for nominal trials. Validated on creation:
    a bad value raises ValueError naming the field.
    """

    seed: int
    class_id: int
    noise_seed: int
    source_pressure_pa: float
    source_temperature_k: float
    ambient_temperature_k: float
    tower_band_low_pa: float
    tower_band_high_pa: float
    bottle_band_low_pa: float
    bottle_band_high_pa: float
    lrv_crack_pa: float
    lrv_reseat_pa: float
    valve_test_band_low_pa: float
    valve_test_band_high_pa: float
    prelaunch1_band_low_pa: float
    prelaunch1_band_high_pa: float
    prelaunch2_band_low_pa: float
    prelaunch2_band_high_pa: float
    prelaunch3_band_low_pa: float
    prelaunch3_band_high_pa: float
    tower_pressure0_pa: float
    tower_temperature0_k: float
    bottle_pressure0_pa: float
    bottle_temperature0_k: float
    ullage_pressure0_pa: float
    ullage_temperature0_k: float
    tower_wall_temperature0_k: float
    bottle_wall_temperature0_k: float
    tank_wall_temperature0_k: float
    lox_initial_volume_m3: float
    lox_slow_fill_rate_m3s: float
    lox_slow_fill_end_s: float
    lox_fill_rate_m3s: float
    lox_final_ullage_fraction: float
    anomaly_start_s: float = NAN
    anomaly_end_s: float = NAN
    fail_open_fraction: float = NAN
    leak_area_fraction: float = NAN
    slow_opening_delay_s: float = NAN
    slow_closing_delay_s: float = NAN
    lrv_anomalous_crack_pa: float = NAN
    lrv_anomalous_reseat_pa: float = NAN
    # Out-of-catalog faults (catalog.NOVEL, evaluation only): channel units for sensor faults.
    sensor_bias: float = NAN
    sensor_drift_rate_per_s: float = NAN
    sensor_noise_sigma: float = NAN
    external_leak_cda_m2: float = NAN
    source_sag_pa: float = NAN
    source_sag_ramp_s: float = NAN
    lox_rate_factor: float = NAN
    #: The build of the plant the trial runs on (the twin's design numbers by default).
    design: PlantDesign = DEFAULT_DESIGN

    def __post_init__(self) -> None:
        _validate(self)

    @property
    def anomaly(self) -> catalog.AnomalyClass | catalog.NovelFault:
        """The trained class (0..24), or the out-of-catalog fault for a novel id (100 up)."""
        return self.novel or catalog.class_by_id(self.class_id)

    @property
    def novel(self) -> catalog.NovelFault | None:
        """The out-of-catalog fault of this trial, None for trained classes."""
        return catalog.novel_by_id(self.class_id) if catalog.is_novel(self.class_id) else None

    @property
    def is_novel(self) -> bool:
        return catalog.is_novel(self.class_id)

    @property
    def trained_class(self) -> catalog.AnomalyClass:
        """The trained class; ValueError for an out-of-catalog fault."""
        return catalog.class_by_id(self.class_id)

    @property
    def lox_fill_end_s(self) -> float:
        """Time the fast fill reaches the final ullage fraction (then replenish holds level)."""
        v_target = (1.0 - self.lox_final_ullage_fraction) * TANK_VOLUME_M3
        v_slow = self.lox_initial_volume_m3 + self.lox_slow_fill_rate_m3s * self.lox_slow_fill_end_s
        return self.lox_slow_fill_end_s + (v_target - v_slow) / self.lox_fill_rate_m3s

    def to_dict(self) -> dict[str, Any]:
        """JSON-safe dict (NaN written as None; unused out-of-catalog fields left out; the
        design only where it is not the default one, as a nested dict)."""
        out: dict[str, Any] = {}
        for f in fields(self):
            v = getattr(self, f.name)
            if f.name == "design":
                if not v.is_default:
                    out["design"] = v.to_dict()
                continue
            if isinstance(v, float) and math.isnan(v):
                if f.name in NOVEL_PARAMETERS:
                    continue
                v = None
            out[f.name] = v
        return out

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> TrialSettings:
        """Inverse of :meth:`to_dict`; unknown or missing keys raise ValueError."""
        names = {f.name for f in fields(cls)}
        unknown = sorted(set(data) - names)
        if unknown:
            raise ValueError(f"unknown settings field(s): {', '.join(unknown)}")
        kwargs: dict[str, Any] = {}
        for f in fields(cls):
            if f.name not in data:
                if f.default is dataclasses.MISSING:
                    raise ValueError(f"settings field {f.name} is missing")
                continue
            v = data[f.name]
            if f.name == "design":
                kwargs["design"] = v if isinstance(v, PlantDesign) else PlantDesign.from_dict(v)
            elif f.type == "int":
                kwargs[f.name] = v
            else:
                kwargs[f.name] = NAN if v is None else v
        return cls(**kwargs)

    def anomaly_items(self) -> list[tuple[str, str]]:
        """Key/value strings of the anomaly settings (for TrialInfo messages)."""
        novel = self.novel
        if novel is not None:
            items = [
                ("class_id", str(self.class_id)),
                ("class_name", novel.name),
                ("novel", "true"),
                ("kind", novel.kind),
                ("channel", novel.channel or "none"),
                ("mode", novel.mode),
                ("anomaly_start_s", repr(float(self.anomaly_start_s))),
                ("anomaly_end_s", repr(float(self.anomaly_end_s))),
            ]
            for name in NOVEL_MODE_PARAMETERS[NovelMode(novel.mode)]:
                items.append((name, repr(float(getattr(self, name)))))
            return items
        c = self.trained_class
        items = [
            ("class_id", str(self.class_id)),
            ("class_name", c.name),
            ("component", c.component.value if c.component else "none"),
            ("mode", c.mode.value),
            ("duration", c.duration.value),
            ("anomaly_start_s", repr(float(self.anomaly_start_s))),
            ("anomaly_end_s", repr(float(self.anomaly_end_s))),
        ]
        name = MODE_PARAMETER[c.mode]
        if name is not None:
            items.append((name, repr(float(getattr(self, name)))))
        return items


def _check_int(name: str, v: Any) -> None:
    if isinstance(v, bool) or not isinstance(v, int | np.integer) or not 0 <= int(v) < 2**63:
        raise ValueError(f"{name} must be a non-negative integer, got {v!r}")


def _check_float(name: str, v: Any, lo: float, hi: float) -> None:
    if isinstance(v, bool) or not isinstance(v, int | float | np.floating | np.integer):
        raise ValueError(f"{name} must be a number, got {v!r}")
    if not math.isfinite(float(v)):
        raise ValueError(f"{name} must be finite, got {v!r}")
    if not lo <= float(v) <= hi:
        raise ValueError(f"{name} must be in [{lo:g}, {hi:g}], got {float(v):g}")


def _validate(s: TrialSettings) -> None:
    _check_int("seed", s.seed)
    if not isinstance(s.design, PlantDesign):
        raise ValueError(f"design must be a PlantDesign, got {type(s.design).__name__}")
    _check_int("noise_seed", s.noise_seed)
    if isinstance(s.class_id, bool) or not isinstance(s.class_id, int | np.integer):
        raise ValueError(f"class_id must be an integer, got {s.class_id!r}")
    novel = s.novel
    cls = catalog.class_by_id(s.class_id) if novel is None else None
    for name, (lo, hi) in RANGES.items():
        _check_float(name, getattr(s, name), lo, hi)
    for lo_name, hi_name in (
        ("tower_band_low_pa", "tower_band_high_pa"),
        ("bottle_band_low_pa", "bottle_band_high_pa"),
        ("lrv_reseat_pa", "lrv_crack_pa"),
        ("valve_test_band_low_pa", "valve_test_band_high_pa"),
        ("prelaunch1_band_low_pa", "prelaunch1_band_high_pa"),
        ("prelaunch2_band_low_pa", "prelaunch2_band_high_pa"),
        ("prelaunch3_band_low_pa", "prelaunch3_band_high_pa"),
    ):
        if not getattr(s, lo_name) < getattr(s, hi_name):
            raise ValueError(f"{lo_name} must be below {hi_name}")
    if s.tower_band_high_pa >= s.source_pressure_pa:
        raise ValueError("tower_band_high_pa must be below source_pressure_pa")
    if s.bottle_band_high_pa >= s.tower_band_low_pa:
        raise ValueError("bottle_band_high_pa must be below tower_band_low_pa")
    fill_end = s.lox_fill_end_s
    if not s.lox_slow_fill_end_s < fill_end < catalog.PHASES[0][2]:
        raise ValueError(
            f"lox_fill_rate_m3s gives a fill end of {fill_end:.1f} s, outside "
            f"({s.lox_slow_fill_end_s:g}, {catalog.PHASES[0][2]:g}) s"
        )
    # Anomaly settings.
    if novel is not None:
        _validate_novel(s, novel)
        return
    assert cls is not None
    for name in NOVEL_PARAMETERS:
        if not math.isnan(getattr(s, name)):
            raise ValueError(f"{name} must be NaN (unused) for class {cls.id} ({cls.name})")
    param = MODE_PARAMETER[cls.mode]
    for name in ANOMALY_PARAMETERS:
        v = getattr(s, name)
        if name != param and not (isinstance(v, float) and math.isnan(v)):
            raise ValueError(f"{name} must be NaN (unused) for class {cls.id} ({cls.name})")
    if cls.mode is FailureMode.NOMINAL:
        for name in ("anomaly_start_s", "anomaly_end_s"):
            v = getattr(s, name)
            if not (isinstance(v, float) and math.isnan(v)):
                raise ValueError(f"{name} must be NaN for the nominal class")
        return
    _check_float("anomaly_start_s", s.anomaly_start_s, 0.0, catalog.DURATION)
    _check_float("anomaly_end_s", s.anomaly_end_s, 0.0, catalog.DURATION)
    dur = s.anomaly_end_s - s.anomaly_start_s
    if cls.duration is Duration.SHORT:
        _check_float("anomaly_end_s - anomaly_start_s", dur, *SHORT_DURATION_S)
    elif cls.duration is Duration.MEDIUM:
        _check_float("anomaly_end_s - anomaly_start_s", dur, *MEDIUM_DURATION_S)
    elif s.anomaly_end_s != catalog.DURATION:
        raise ValueError(
            f"anomaly_end_s must be {catalog.DURATION:g} (lasts to the end of the run)"
        )
    if param is None:
        return
    v = getattr(s, param)
    comp = cls.component
    assert comp is not None
    if param == "fail_open_fraction":
        _check_float(param, v, *FAIL_OPEN_FRACTION[comp])
    elif param == "slow_opening_delay_s":
        _check_float(param, v, *SLOW_OPENING_DELAY_S[comp])
    elif param == "slow_closing_delay_s":
        _check_float(param, v, *SLOW_CLOSING_DELAY_S[comp])
    elif param == "leak_area_fraction":
        _check_float(param, v, -math.inf, math.inf)
        if v <= 0.0:
            raise ValueError(f"leak_area_fraction must be positive (a leak area), got {v:g}")
        lo, hi = LEAK_LOG10_LIMITS
        if not lo <= math.log10(v) <= hi:
            raise ValueError(
                f"leak_area_fraction must have log10 in [{lo:g}, {hi:g}], got {math.log10(v):g}"
            )
    elif param == "lrv_anomalous_crack_pa":
        width = s.lrv_crack_pa - s.lrv_reseat_pa
        if cls.mode is FailureMode.HIGH_CRACK:
            lo, hi = s.lrv_crack_pa + 0.1 * width, s.lrv_crack_pa + 3.0 * width
        else:
            lo, hi = s.lrv_reseat_pa + 0.1 * width, s.lrv_crack_pa - 0.1 * width
        _check_float(param, v, lo, hi)
    elif param == "lrv_anomalous_reseat_pa":
        width = s.lrv_crack_pa - s.lrv_reseat_pa
        if cls.mode is FailureMode.HIGH_RESEAT:
            lo, hi = s.lrv_reseat_pa + 0.1 * width, s.lrv_crack_pa - 0.1 * width
        else:
            lo, hi = max(s.lrv_reseat_pa - 3.0 * width, 110.0e3), s.lrv_reseat_pa - 0.1 * width
        _check_float(param, v, lo, hi)


def _validate_novel(s: TrialSettings, f: catalog.NovelFault) -> None:
    """Validate the anomaly fields of an out-of-catalog fault trial."""
    mode = NovelMode(f.mode)
    used = NOVEL_MODE_PARAMETERS[mode]
    for name in ANOMALY_PARAMETERS + NOVEL_PARAMETERS:
        v = getattr(s, name)
        if name not in used and not (isinstance(v, float) and math.isnan(v)):
            raise ValueError(f"{name} must be NaN (unused) for class {f.id} ({f.name})")
    _check_float("anomaly_start_s", s.anomaly_start_s, 0.0, catalog.DURATION)
    _check_float("anomaly_end_s", s.anomaly_end_s, 0.0, catalog.DURATION)
    if mode in NOVEL_WINDOWED:
        if not s.anomaly_end_s > s.anomaly_start_s:
            raise ValueError("anomaly_end_s must be after anomaly_start_s")
    elif s.anomaly_end_s != catalog.DURATION:
        raise ValueError(
            f"anomaly_end_s must be {catalog.DURATION:g} (lasts to the end of the run)"
        )
    sigma = SENSOR_NOISE_SIGMA[f.channel_index] if f.channel is not None else 1.0
    for name in used:
        v = getattr(s, name)
        _check_float(name, v, -math.inf, math.inf)
        v = float(v)
        if name == "lox_rate_factor":
            _check_float(name, v, *NOVEL_LOX_LIMITS[mode])
        elif name == "external_leak_cda_m2":
            if v <= 0.0:
                raise ValueError(f"{name} must be positive (a leak area), got {v:g}")
            lo, hi = NOVEL_LIMITS[name]
            if not lo <= math.log10(v) <= hi:
                raise ValueError(f"{name} must have log10 in [{lo:g}, {hi:g}], got {v:g}")
        elif name.startswith("sensor_"):
            lo, hi = NOVEL_LIMITS[name]
            if name == "sensor_noise_sigma" and v <= 0.0:
                raise ValueError(f"{name} must be positive, got {v:g}")
            if not lo <= abs(v) / sigma <= hi:
                raise ValueError(
                    f"{name} must be {lo:g} to {hi:g} noise sigmas of {f.channel} "
                    f"({sigma:g}) in magnitude, got {v:g}"
                )
        else:
            _check_float(name, v, *NOVEL_LIMITS[name])
    if mode is NovelMode.SOURCE_SAG and s.source_pressure_pa - s.source_sag_pa < 5.0e6:
        raise ValueError("source_sag_pa must leave the source above 5 MPa")
    if mode in (NovelMode.LOX_SLOW, NovelMode.LOX_FAST) and not (
        s.lox_slow_fill_end_s <= s.anomaly_start_s < s.lox_fill_end_s
    ):
        raise ValueError(
            f"anomaly_start_s must be inside the fast fill [{s.lox_slow_fill_end_s:g}, "
            f"{s.lox_fill_end_s:g}) s for {f.name}, got {s.anomaly_start_s:g}"
        )


def bounded_normal(rng: np.random.Generator, lo: float, hi: float) -> float:
    """Normal with mean (lo+hi)/2 and sigma (hi-lo)/6, truncated to [lo, hi] by rejection."""
    mid = 0.5 * (lo + hi)
    sigma = (hi - lo) / 6.0
    while True:
        x = float(rng.normal(mid, sigma))
        if lo <= x <= hi:
            return x


def nominal_settings(seed: int, design: PlantDesign | None = None) -> TrialSettings:
    """The dispersed nominal trial of ``seed`` (class 0) on ``design`` (default: the twin's)."""
    _check_int("seed", seed)
    rng = np.random.default_rng(np.random.SeedSequence([int(seed), 0]))
    d = {name: bounded_normal(rng, lo, hi) for name, (lo, hi) in DISPERSIONS.items()}
    noise_seed = int(np.random.SeedSequence([int(seed), 2]).generate_state(1, np.uint64)[0] >> 1)
    tow_hi = d["tower_band_high_pa"]
    tow_lo = tow_hi - d["tower_band_width_pa"]
    hb_hi = d["bottle_band_high_pa"]
    hb_lo = hb_hi - d["bottle_band_width_pa"]
    crack = d["lrv_crack_pa"]
    reseat = crack - d["lrv_band_width_pa"]
    pl_w = d["prelaunch_band_width_pa"]
    u = rng.uniform(size=2)
    v_target = (1.0 - d["lox_final_ullage_fraction"]) * TANK_VOLUME_M3
    v_slow = d["lox_initial_volume_m3"] + d["lox_slow_fill_rate_m3s"] * d["lox_slow_fill_end_s"]
    fill_rate = (v_target - v_slow) / (d["lox_fill_end_s"] - d["lox_slow_fill_end_s"])
    off = d["wall_temperature_offset_k"]
    return TrialSettings(
        seed=int(seed),
        class_id=0,
        noise_seed=noise_seed,
        source_pressure_pa=d["source_pressure_pa"],
        source_temperature_k=d["source_temperature_k"],
        ambient_temperature_k=d["ambient_temperature_k"],
        tower_band_low_pa=tow_lo,
        tower_band_high_pa=tow_hi,
        bottle_band_low_pa=hb_lo,
        bottle_band_high_pa=hb_hi,
        lrv_crack_pa=crack,
        lrv_reseat_pa=reseat,
        valve_test_band_low_pa=d["valve_test_band_high_pa"] - d["valve_test_band_width_pa"],
        valve_test_band_high_pa=d["valve_test_band_high_pa"],
        prelaunch1_band_low_pa=d["prelaunch1_band_high_pa"] - pl_w,
        prelaunch1_band_high_pa=d["prelaunch1_band_high_pa"],
        prelaunch2_band_low_pa=d["prelaunch2_band_high_pa"] - pl_w,
        prelaunch2_band_high_pa=d["prelaunch2_band_high_pa"],
        prelaunch3_band_low_pa=d["prelaunch3_band_high_pa"] - pl_w,
        prelaunch3_band_high_pa=d["prelaunch3_band_high_pa"],
        tower_pressure0_pa=tow_lo + u[0] * (tow_hi - tow_lo),
        tower_temperature0_k=d["tower_temperature0_k"],
        bottle_pressure0_pa=d["bottle_pressure0_pa"],
        bottle_temperature0_k=d["bottle_temperature0_k"],
        ullage_pressure0_pa=reseat + u[1] * (crack - reseat),
        ullage_temperature0_k=d["ullage_temperature0_k"],
        tower_wall_temperature0_k=d["ambient_temperature_k"] + off,
        bottle_wall_temperature0_k=d["ambient_temperature_k"] - off,
        tank_wall_temperature0_k=d["tank_wall_temperature0_k"],
        lox_initial_volume_m3=d["lox_initial_volume_m3"],
        lox_slow_fill_rate_m3s=d["lox_slow_fill_rate_m3s"],
        lox_slow_fill_end_s=d["lox_slow_fill_end_s"],
        lox_fill_rate_m3s=fill_rate,
        lox_final_ullage_fraction=d["lox_final_ullage_fraction"],
        design=DEFAULT_DESIGN if design is None else design,
    )


def generator_leak_log10_bounds(
    component: Component, start_s: float, version: str = DEFAULT_LEAK_BOUNDS
) -> tuple[float, float]:
    """Bounds ``sample_settings`` draws log10(leak area fraction) from, for ``version``.

    "table-a1": :func:`leak_log10_bounds`. "detectable": the lower bound raised to the
    measured minimum detectable leak plus a margin (:data:`DETECTABLE_LEAK_LOG10_LOWER`, a
    step function of start time), at most :data:`LEAK_CAP_LOG10_WIDTH` below the cap
    ``LEAK_LOG10_LIMITS[1]``; where it is raised, the upper bound is raised to keep
    :data:`MIN_LEAK_LOG10_WIDTH` above it (capped). Elsewhere Table A.1 is unchanged.
    """
    lo, hi = leak_log10_bounds(component, start_s)
    if version == "table-a1":
        return lo, hi
    if version != "detectable":
        raise ValueError(f"version must be one of {LEAK_BOUND_VERSIONS}, got {version!r}")
    edges, lower = DETECTABLE_LEAK_LOG10_LOWER[component]
    i = min(max(int(np.searchsorted(edges, start_s, side="right")) - 1, 0), len(lower) - 1)
    cap = LEAK_LOG10_LIMITS[1]
    raised = min(lower[i], cap - LEAK_CAP_LOG10_WIDTH)
    if raised <= lo:
        return lo, hi
    return raised, min(max(hi, raised + MIN_LEAK_LOG10_WIDTH), cap)
