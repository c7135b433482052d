"""Causal features of the valve telemetry, one vector per sample (catalog.VALVE_FEATURES).

What an engineer reads off discrete valve telemetry, as numbers a detector and a model can use:

- per commanded valve (the four SOVs), the excess over the design stroke (s) of the last
  *open delay* (open command -> closed switch breaks), *open travel* (closed switch breaks ->
  open switch makes), *close delay* (close command -> open switch breaks) and *close travel*
  (open switch breaks -> closed switch makes); and the length (s) of the last *uncommanded*
  excursion (the valve left the end position it was commanded to, without a command), signed
  by its direction: positive when a valve commanded closed opened, negative when a valve
  commanded open closed (a fail open and a fail closed of an open valve are opposite faults);
- for the LRV (self-actuated, only its lockup commanded): open and close travel excess, the
  *unlock delay* excess (unlock -> seat switch breaks, when the tank stands above the crack
  pressure the run has shown: the relief must open at once), the uncommanded excursion (off
  its seat while locked up), the length of the last *partial
  stroke* (it left the seat and reseated without reaching full open; 0 when no longer than
  the reference's ``partial_s``, the nominal family's own simmer), and the *crack* and
  *reseat shifts* (Pa): the ullage pressure at the last crack (seat switch breaks) or reseat
  (seat switch makes) minus that at the run's first. The ullage pressure moves slowly before a
  crack and after a reseat and fast in between, so a crack is read from the last analog
  sample before the switch change and a reseat from the first sample after it;
- per *isolated volume* (the Tower between SOV-TOW and SOV-HB, the Helium Bottle between
  SOV-HB and the SOV-PTs): while all its valves sit on their closed switches, the
  least-squares *slope* (Pa/s) of its pressure over the last :data:`SLOPE_SAMPLES` samples and
  the *isolation age* (s since its valves' last event), both 0 until the whole window lies
  :data:`SLOPE_SETTLE_S` past that event. A closed volume's pressure only relaxes thermally
  (a few kPa/s, fading over minutes); an internal leak of a valve into or out of it moves it
  by 10-70 kPa/s (docs/plant.md, "Valve telemetry").

The *switch checks* (catalog.SWITCH_CHECKS; monitor inputs, not the model's) hold the
switches to account, the redundancy a control room uses to tell a failed instrument from a
failed valve (docs/monitor.md, "Instrument faults"). A switch's make bounces for a few ms: a
break within ``valve_kernel.BOUNCE_S`` of its make is held back, and forgotten when the switch
makes again. Then per valve: both switches made is impossible, and the one the command
contradicts lies (on the LRV, the venting tells); neither made (the valve claims to be
between its ends) is a suspect (-1) until the pressure the valve moves (its SIGNATURE_*)
tells whether gas passed: a valve that shows it stayed where a switch says it left, or got
where a switch says it never did, has a lying switch (1 open, 2 closed); one that shows it
moved is a valve fault, left to the rest of the monitor. An SOV commanded open for
``OPEN_NEVER_MADE_S`` that left its seat and never made its open switch has an open switch
that lies; a valve the pressures saw seated while its closed switch said otherwise, and that
then made its open switch, a closed switch that lies; an excursion off an end shorter than
``CHATTER_S`` with no command near it is a chattering switch. From a verdict on, the
valve's features read 0 (and the slopes of the volumes it closes): the other valves stay
watched. A sample whose ValveStates never arrived holds the last features and reads 1 in
``valve_telemetry_lost``; the next message's switch states start the history again.

Each value holds until the next measurement of its kind; while a stroke or excursion is
still in progress past the design stroke plus a tolerance, the running value is shown
instead, so a valve that does not move when commanded is seen at once. Stroke stages are
measured against a :class:`~propanom_sim.twin.stroke_reference.StrokeReference` (the
monitor's, fitted on a nominal family): an excess inside its stage's band reads 0, so in
nominal runs every timing feature is 0, as are the uncommanded and partial-stroke features;
0 also stands for "not measured yet".
"""

from __future__ import annotations

from collections.abc import Iterable

import numpy as np

from propanom_sim import catalog
from propanom_sim.twin import valve_kernel
from propanom_sim.twin.instruments import ValveTelemetry
from propanom_sim.twin.stroke_reference import (
    DEFAULT_REFERENCE,
    MEASURED,
    PARTIAL,
    STAGES,
    StrokeReference,
    timing_feature_bands,
)

_ULLAGE = catalog.CHANNELS.index("ullage_pressure")
_LRV = catalog.VALVES.index("LRV")
_N_SOV = len(catalog.COMMANDED_VALVES)
#: Features per commanded valve and for the LRV, in catalog.VALVE_FEATURES order.
_PER_SOV = 5
_N_FEATURES = len(catalog.VALVE_FEATURES)
_N_OUT = _N_FEATURES + valve_kernel.N_CHECKS
#: A switch change within this time after an LRV unlock is the scheduled relief of the
#: locked-up tank, not a crack at the crack pressure (s).
UNLOCK_RELIEF_S = 1.0
#: Uncommanded excursions shorter than this are switch chatter, not a moving valve (s).
UNCOMMANDED_MIN_S = 0.01
#: Samples in the isolated-volume pressure slope (9 s): the noise floor of the slope is
#: 0.84 kPa/s at the transducers' 10 kPa noise, a twentieth of a typical leak's.
SLOPE_SAMPLES = 20
#: Settling after a valve event before a volume's slope is taken (s).
SLOPE_SETTLE_S = 5.0


_PARAMS = np.array([UNCOMMANDED_MIN_S, UNLOCK_RELIEF_S, SLOPE_SETTLE_S, SLOPE_SAMPLES], float)
_VOLUME_CHANNELS = np.array([catalog.CHANNELS.index(c) for _, c, _ in catalog.ISOLATED_VOLUMES])
_VOLUME_MEMBERS = np.array(
    [[v in valves for v in catalog.VALVES] for _, _, valves in catalog.ISOLATED_VOLUMES]
)
#: What the kernel's stage numbers are called in a stroke log (stroke_reference.MEASURED).
_LOG_NAMES = (*STAGES, PARTIAL)


def _reference_arrays(reference: StrokeReference) -> tuple:
    """The stroke reference as the kernel reads it."""
    return (
        np.array(reference.nominal_s, dtype=np.float64),
        np.array(reference.band_s, dtype=np.float64),
        np.array([reference.tolerance(v) for v in range(len(catalog.VALVES))]),
        float(reference.partial_s),
        _VOLUME_MEMBERS,
    )


def _append_log(log: list, rows: np.ndarray) -> None:
    log.extend((int(v), _LOG_NAMES[int(s)], float(d)) for v, s, d in rows)


class ValveFeatureExtractor:
    """Turns one run's valve telemetry, sample by sample, into catalog.VALVE_FEATURES.

    ``push`` takes sample k: its time, its sensor values (catalog.CHANNELS order, SI; the
    pressures of the ullage and the isolated volumes are used), the switch and command states
    (used only to start, at the first sample) and the events carried by the sample; it
    returns the (31,) feature vector. It runs the compiled kernel
    (:mod:`~propanom_sim.twin.valve_kernel`) on one sample; the batch path
    (:func:`valve_features`) runs the same kernel over every sample, so live and offline
    features are the same bits. Stroke stages are measured against ``reference`` (default:
    the twin design's prior); with ``log``, every completed stage is appended to it as
    (valve index, stage, duration s).
    """

    def __init__(self, reference: StrokeReference | None = None, log: list | None = None) -> None:
        self.reference = DEFAULT_REFERENCE if reference is None else reference
        self._ref = _reference_arrays(self.reference)
        self.log = log
        self.reset()

    def reset(self) -> None:
        self._state = valve_kernel.new_state(len(catalog.ISOLATED_VOLUMES), SLOPE_SAMPLES)
        self._log = np.zeros((64, 3))
        self._log_n = np.zeros(1, dtype=np.int64)
        #: The switch checks of the last sample pushed (catalog.SWITCH_CHECKS).
        self.checks = np.zeros(valve_kernel.N_CHECKS)

    def push_lost(self, elapsed: float, sensors: np.ndarray) -> np.ndarray:
        """A sample whose valve telemetry never arrived: the last features, held."""
        out = np.empty(_N_OUT)
        none = np.zeros(len(catalog.VALVES), dtype=np.bool_)
        valve_kernel.push_sample(
            self._state, self._ref, _VOLUME_CHANNELS, _PARAMS, float(elapsed),
            np.asarray(sensors, dtype=np.float64), none, none, none, False,
            np.zeros(0), np.zeros(0, dtype=np.int64), np.zeros(0, dtype=np.int64),
            out, self._log, self._log_n, True,
        )  # fmt: skip
        self.checks = out[_N_FEATURES:].copy()
        return out[:_N_FEATURES]

    def push(
        self,
        elapsed: float,
        sensors: np.ndarray,
        open_switch: np.ndarray,
        closed_switch: np.ndarray,
        commanded_open: np.ndarray,
        lrv_lockup: bool,
        events: Iterable[tuple[float, int, int]],
    ) -> np.ndarray:
        ev = np.asarray(list(events), dtype=np.float64).reshape(-1, 3)
        out = np.empty(_N_OUT)
        self._log_n[0] = 0
        if len(ev) > len(self._log):
            self._log = np.zeros((len(ev), 3))
        valve_kernel.push_sample(
            self._state,
            self._ref,
            _VOLUME_CHANNELS,
            _PARAMS,
            float(elapsed),
            np.asarray(sensors, dtype=np.float64),
            np.asarray(open_switch, dtype=np.bool_),
            np.asarray(closed_switch, dtype=np.bool_),
            np.asarray(commanded_open, dtype=np.bool_),
            bool(lrv_lockup),
            ev[:, 0].copy(),
            ev[:, 1].astype(np.int64),
            ev[:, 2].astype(np.int64),
            out,
            self._log,
            self._log_n,
            False,
        )
        if self.log is not None and self._log_n[0]:
            _append_log(self.log, self._log[: self._log_n[0]])
        self.checks = out[_N_FEATURES:].copy()
        return out[:_N_FEATURES]


def valve_features(
    telemetry: ValveTelemetry,
    sensors: np.ndarray,
    reference: StrokeReference | None = None,
    *,
    log: list | None = None,
    checks: bool = False,
) -> np.ndarray:
    """(T, 31) features of a whole run from its telemetry and its (T, 7) sensor values
    (catalog.CHANNELS order), strokes measured against ``reference`` (default: the twin
    design's prior): :class:`ValveFeatureExtractor`'s kernel over every sample, compiled.
    ``checks``: (T, 31 + 6), the switch checks (catalog.SWITCH_CHECKS) after them."""
    sensors = np.asarray(sensors, dtype=np.float64)
    if sensors.shape != (telemetry.n_samples, len(catalog.CHANNELS)):
        raise ValueError(
            f"sensors must be ({telemetry.n_samples}, {len(catalog.CHANNELS)}) in "
            f"catalog.CHANNELS order, got {sensors.shape}"
        )
    reference = DEFAULT_REFERENCE if reference is None else reference
    n = telemetry.n_samples
    out = np.empty((n, _N_OUT))
    n_events = len(telemetry.event_time)
    stages = np.zeros((max(n_events, 1), 3))
    n_logged = np.zeros(1, dtype=np.int64)
    valve_kernel.run_samples(
        valve_kernel.new_state(len(catalog.ISOLATED_VOLUMES), SLOPE_SAMPLES),
        _reference_arrays(reference),
        _VOLUME_CHANNELS,
        _PARAMS,
        np.ascontiguousarray(telemetry.time, dtype=np.float64),
        np.ascontiguousarray(sensors),
        np.ascontiguousarray(telemetry.open_switch, dtype=np.bool_),
        np.ascontiguousarray(telemetry.closed_switch, dtype=np.bool_),
        np.ascontiguousarray(telemetry.commanded_open, dtype=np.bool_),
        np.ascontiguousarray(telemetry.lrv_lockup, dtype=np.bool_),
        np.ascontiguousarray(telemetry.event_time, dtype=np.float64),
        np.ascontiguousarray(telemetry.event_valve, dtype=np.int64),
        np.ascontiguousarray(telemetry.event_kind, dtype=np.int64),
        np.searchsorted(telemetry.event_sample, np.arange(n + 1)).astype(np.int64),
        out,
        stages,
        n_logged,
        np.zeros(n, dtype=np.bool_) if telemetry.lost is None else telemetry.lost,
    )
    if log is not None:
        _append_log(log, stages[: min(n_logged[0], len(stages))])
    return out if checks else out[:, :_N_FEATURES]


def trial_valve_features(
    trial, reference: StrokeReference | None = None, *, checks: bool = False
) -> np.ndarray:
    """(T, 31) valve features of a simulated Trial (its instruments, its noisy sensors);
    ``checks``: (T, 37), its switch checks after them."""
    return valve_features(ValveTelemetry.from_trial(trial), trial.sensors, reference, checks=checks)


def measure_stages(telemetry: ValveTelemetry, sensors: np.ndarray) -> list[tuple[int, str, float]]:
    """Every completed stroke stage of a run as (valve index, stage, duration s)."""
    log: list[tuple[int, str, float]] = []
    valve_features(telemetry, sensors, log=log)
    return log


def stroke_durations(runs: Iterable[tuple[object, np.ndarray]]) -> np.ndarray:
    """Measured stage times of nominal runs given as (ValveTelemetry, (T, 7) sensors) pairs:
    an object array (valves, stroke_reference.MEASURED: the stages and the LRV's partial
    strokes) holding, per run, the float array (s) of every completed one in that run."""
    logs = [measure_stages(telemetry, sensors) for telemetry, sensors in runs]
    out = np.empty((len(catalog.VALVES), len(MEASURED)), dtype=object)
    for v in range(len(catalog.VALVES)):
        for j, stage in enumerate(MEASURED):
            out[v, j] = [
                np.array([d for w, s, d in log if w == v and s == stage], dtype=np.float64)
                for log in logs
            ]
    return out


#: Valve features checked against limits rather than a nominal ensemble (all of them). The
#: timing features read 0 inside their stage's band (the monitor's stroke reference, fitted on
#: a nominal family), the uncommanded and partial-stroke ones are 0 in a nominal run, so any
#: value beyond its band is a fault. The LRV's crack and reseat shifts vary from run to run: their
#: limits are the nominal family's range (:func:`fit_shift_bounds`), like a redline. They are
#: kept out of the M-distance ensemble because before a run's second crack every nominal run
#: reads exactly 0, a window with no dispersion where any deviation would be "infinitely" far.
SHIFT_FEATURES: tuple[str, ...] = ("lrv_crack_shift", "lrv_reseat_shift")
#: Isolated-volume slopes, limited by the nominal family's range at the same isolation age
#: (:func:`fit_slope_bounds`: thermal relaxation after a stroke is larger the more recent the
#: stroke); their ages carry no limit.
SLOPE_FEATURES: tuple[str, ...] = tuple(
    f"{n}_isolated_slope" for n, _, _ in catalog.ISOLATED_VOLUMES
)
AGE_FEATURES: tuple[str, ...] = tuple(f"{n}_isolated_age" for n, _, _ in catalog.ISOLATED_VOLUMES)
#: Isolation-age bins of the slope limits (s): [edge, next edge), the last one open.
SLOPE_AGE_EDGES_S: tuple[float, ...] = (0.0, 30.0, 60.0, 120.0, 240.0, 480.0)
#: A bin with fewer nominal samples than this gets no slope limit.
SLOPE_MIN_SAMPLES = 30
_FITTED = SHIFT_FEATURES + SLOPE_FEATURES + AGE_FEATURES
_BAND_INDEX = np.array([i for i, n in enumerate(catalog.VALVE_FEATURES) if n not in _FITTED])
_BANDED = [n for n in catalog.VALVE_FEATURES if n not in _FITTED]
_TIMING = [n for n in _BANDED if n.endswith("_excess")]
_TIMING_POS = np.array([_BANDED.index(n) for n in _TIMING])


def feature_bands(reference: StrokeReference | None = None) -> np.ndarray:
    """The band of each banded feature (:data:`_BAND_INDEX` order): the timing features' and
    the LRV partial stroke's from ``reference`` (default: the twin design's prior), the rest
    :data:`UNCOMMANDED_MIN_S`."""
    reference = DEFAULT_REFERENCE if reference is None else reference
    bands = np.full(len(_BANDED), UNCOMMANDED_MIN_S)
    bands[_TIMING_POS] = timing_feature_bands(reference, _TIMING)
    bands[_BANDED.index("lrv_partial_stroke")] = reference.partial_s
    return bands


_BANDS = feature_bands()
_SHIFT_INDEX = np.array([catalog.VALVE_FEATURES.index(n) for n in SHIFT_FEATURES])
_SLOPE_INDEX = np.array([catalog.VALVE_FEATURES.index(n) for n in SLOPE_FEATURES])
_AGE_INDEX = np.array([catalog.VALVE_FEATURES.index(n) for n in AGE_FEATURES])


def fit_shift_bounds(nominal_features: np.ndarray, margin: float = 0.25) -> list[list[float]]:
    """[[low, high]] (Pa) per shift feature: the nominal runs' range widened by ``margin``."""
    f = np.asarray(nominal_features)[..., _SHIFT_INDEX].reshape(-1, len(SHIFT_FEATURES))
    lo, hi = f.min(axis=0), f.max(axis=0)
    pad = margin * (hi - lo)
    return [[float(a), float(b)] for a, b in zip(lo - pad, hi + pad, strict=True)]


def _age_bin(age: np.ndarray) -> np.ndarray:
    return np.searchsorted(np.asarray(SLOPE_AGE_EDGES_S), age, side="right") - 1


def fit_slope_bounds(
    nominal_features: np.ndarray, margin: float = 0.25
) -> list[list[list[float] | None]]:
    """Per slope feature, per isolation-age bin: [low, high] (Pa/s), the nominal runs' range
    of the slope at that age widened by ``margin`` on each side; None for a bin with fewer than
    :data:`SLOPE_MIN_SAMPLES` isolated samples (no limit there)."""
    f = np.asarray(nominal_features).reshape(-1, len(catalog.VALVE_FEATURES))
    out = []
    for i_slope, i_age in zip(_SLOPE_INDEX, _AGE_INDEX, strict=True):
        age, slope = f[:, i_age], f[:, i_slope]
        armed = age > 0
        bins = _age_bin(age[armed])
        row: list[list[float] | None] = []
        for b in range(len(SLOPE_AGE_EDGES_S)):
            x = slope[armed][bins == b]
            if len(x) < SLOPE_MIN_SAMPLES:
                row.append(None)
                continue
            lo, hi = float(x.min()), float(x.max())
            pad = margin * (hi - lo)
            row.append([lo - pad, hi + pad])
        out.append(row)
    return out


def limit_fractions(
    features: np.ndarray,
    shift_bounds: list[list[float]],
    slope_bounds: list[list[list[float] | None]] | np.ndarray | None = None,
    bands: np.ndarray | None = None,
) -> np.ndarray:
    """(..., 31) each feature over its limit: above 1 exactly where a limit is exceeded.

    Banded features: |x| / band (``bands``: :func:`feature_bands` of the stroke reference the
    features were measured against; default the twin design's prior). Shifts: x / high
    above 0, x / low below 0 (low < 0 < high).
    Slopes (with ``slope_bounds``, else 0): the distance from the middle of the age bin's
    [low, high] over its half width; 0 where the volume is not isolated or its bin has no
    limit. Ages: 0.
    """
    f = np.asarray(features)
    out = np.zeros(f.shape)
    out[..., _BAND_INDEX] = np.abs(f[..., _BAND_INDEX]) / (_BANDS if bands is None else bands)
    bounds = np.asarray(shift_bounds, dtype=np.float64)
    if bounds.shape != (len(SHIFT_FEATURES), 2) or not (
        np.all(bounds[:, 0] < 0) and np.all(bounds[:, 1] > 0)
    ):
        raise ValueError(f"shift_bounds must be [[low < 0, high > 0]] x 2, got {shift_bounds}")
    x = f[..., _SHIFT_INDEX]
    out[..., _SHIFT_INDEX] = np.where(x >= 0, x / bounds[:, 1], x / bounds[:, 0])
    if slope_bounds is not None:
        table = slope_table(slope_bounds)
        for j, (i_slope, i_age) in enumerate(zip(_SLOPE_INDEX, _AGE_INDEX, strict=True)):
            age = f[..., i_age]
            b = np.clip(_age_bin(age), 0, len(SLOPE_AGE_EDGES_S) - 1)
            lo, hi = table[j, b, 0], table[j, b, 1]
            frac = np.abs(f[..., i_slope] - 0.5 * (lo + hi)) / (0.5 * (hi - lo))
            out[..., i_slope] = np.where((age > 0) & np.isfinite(frac), frac, 0.0)
    return out


def slope_table(slope_bounds) -> np.ndarray:
    """``slope_bounds`` validated, as the (slopes, age bins, 2) array :func:`limit_fractions`
    uses (NaN: no limit); an array from here passes through, so a caller checking every
    sample builds it once."""
    n_bins = len(SLOPE_AGE_EDGES_S)
    if isinstance(slope_bounds, np.ndarray) and slope_bounds.shape == (
        len(SLOPE_FEATURES),
        n_bins,
        2,
    ):
        return slope_bounds
    if len(slope_bounds) != len(SLOPE_FEATURES) or any(len(r) != n_bins for r in slope_bounds):
        raise ValueError(
            f"slope_bounds must be {len(SLOPE_FEATURES)} rows of {n_bins} age bins "
            f"([low, high] or None), got {slope_bounds}"
        )
    table = np.full((len(SLOPE_FEATURES), n_bins, 2), np.nan)
    for j, row in enumerate(slope_bounds):
        for b, lim in enumerate(row):
            if lim is not None:
                if not (len(lim) == 2 and lim[0] < lim[1]):
                    raise ValueError(f"slope_bounds[{j}][{b}] must be [low < high], got {lim}")
                table[j, b] = lim
    return table
