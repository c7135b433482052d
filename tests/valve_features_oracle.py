"""The plain-Python valve-feature extractor the compiled kernel replaced, kept as the oracle
the kernel is checked against bit for bit (tests/test_valve_kernel.py). Not the product:
propanom_sim.twin.valve_features is.

Causal features of the valve telemetry, one vector per sample (catalog.VALVE_FEATURES).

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
from propanom_sim.catalog import ValveEvent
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


class _Valve:
    """Stroke bookkeeping of one valve."""

    def __init__(
        self,
        v: int,
        commanded: bool,
        opened: bool,
        closed: bool,
        reference: StrokeReference,
        log: list | None = None,
    ) -> None:
        self.v = v
        self.cmd = commanded
        self.opened = opened
        self.closed = closed
        self.nominal = dict(zip(STAGES, reference.nominal_s[v], strict=True))
        self.band = dict(zip(STAGES, reference.band_s[v], strict=True))
        self.tol = reference.tolerance(v)
        #: A partial stroke no longer than this is the family's own simmer and reads 0 (s).
        self.partial_limit = reference.partial_s
        #: Where completed stages are logged as (valve, stage, duration s), if anywhere.
        self.log = log
        self.pending: dict[str, float] = {}  # stage -> time it started
        self.held = dict.fromkeys(
            ("open_delay", "open_travel", "close_delay", "close_travel", "unlock_delay"), 0.0
        )
        self.held["uncommanded"] = 0.0
        self.held["partial"] = 0.0
        self.unc_start: float | None = None
        self.unc_sign = 1.0  # +1 off the closed seat, -1 off the open stop

    def _finish(self, stage: str, t: float) -> None:
        t0 = self.pending.pop(stage, None)
        if t0 is not None:
            if self.log is not None:
                self.log.append((self.v, stage, t - t0))
            excess = t - t0 - self.nominal[stage]
            self.held[stage] = excess if abs(excess) > self.band[stage] else 0.0

    def _end_uncommanded(self, t: float) -> None:
        if self.unc_start is not None:
            if t - self.unc_start >= UNCOMMANDED_MIN_S:
                self.held["uncommanded"] = self.unc_sign * (t - self.unc_start)
            self.unc_start = None

    def command(self, t: float, open_: bool) -> None:
        self.cmd = open_
        self._end_uncommanded(t)
        if open_:
            if "close_delay" in self.pending:  # reversed before it left open
                self._finish("close_delay", t)
            if self.closed:
                self.pending["open_delay"] = t
        else:
            if "open_delay" in self.pending:  # reversed before it left its seat
                self._finish("open_delay", t)
            if self.opened:
                self.pending["close_delay"] = t

    def switch(self, t: float, kind: int, locked: bool) -> None:
        lrv = self.v == _LRV
        if kind == ValveEvent.CLOSED_SWITCH_BREAK:
            self.closed = False
            if "open_delay" in self.pending:
                self._finish("open_delay", t)
            elif "unlock_delay" in self.pending:
                self._finish("unlock_delay", t)
            elif (locked if lrv else not self.cmd) and self.unc_start is None:
                self.unc_start, self.unc_sign = t, 1.0
            self.pending["open_travel"] = t
        elif kind == ValveEvent.OPEN_SWITCH_MAKE:
            self.opened = True
            self._finish("open_travel", t)
            self.pending.pop("close_travel", None)  # a closing reversed before it seated
            if not lrv and self.cmd:
                self._end_uncommanded(t)
        elif kind == ValveEvent.OPEN_SWITCH_BREAK:
            self.opened = False
            if "close_delay" in self.pending:
                self._finish("close_delay", t)
            elif not lrv and self.cmd and self.unc_start is None:
                self.unc_start, self.unc_sign = t, -1.0
            self.pending["close_travel"] = t
        elif kind == ValveEvent.CLOSED_SWITCH_MAKE:
            self.closed = True
            self._finish("close_travel", t)
            t0 = self.pending.pop("open_travel", None)
            if t0 is not None:
                self.held["partial"] = t - t0 if t - t0 > self.partial_limit else 0.0
                if self.log is not None:
                    self.log.append((self.v, PARTIAL, t - t0))
            if lrv or not self.cmd:
                self._end_uncommanded(t)

    def values(self, t: float) -> dict[str, float]:
        """Held values, with strokes and excursions still running shown as they stand."""
        out = dict(self.held)
        for stage, t0 in self.pending.items():
            running = t - t0 - self.nominal[stage]
            if running > self.tol:
                out[stage] = running
        if self.unc_start is not None and t - self.unc_start >= UNCOMMANDED_MIN_S:
            out["uncommanded"] = self.unc_sign * (t - self.unc_start)
        return out


class _IsolatedVolume:
    """Pressure slope of one gas volume while its valves hold it closed."""

    def __init__(self, channel: str, valves: tuple[str, ...]) -> None:
        self.channel = catalog.CHANNELS.index(channel)
        self.valves = [catalog.VALVES.index(v) for v in valves]
        self.times: list[float] = []
        self.pressures: list[float] = []
        self.last_event = np.nan

    def event(self, t: float, v: int) -> None:
        if v in self.valves:
            self.last_event = t

    def push(self, t: float, pressure: float, valves: list[_Valve]) -> tuple[float, float]:
        """(slope Pa/s, isolation age s) at time t; (0, 0) while not isolated and settled."""
        if np.isnan(self.last_event):
            self.last_event = t  # nothing is known of the run before its first sample
        self.times.append(t)
        self.pressures.append(pressure)
        if len(self.times) > SLOPE_SAMPLES:
            del self.times[0], self.pressures[0]
        age = t - self.last_event
        if (
            len(self.times) < SLOPE_SAMPLES
            or self.times[0] - self.last_event < SLOPE_SETTLE_S
            or not all(valves[v].closed and not valves[v].pending for v in self.valves)
        ):
            return 0.0, 0.0
        p = np.array(self.pressures)
        if not np.isfinite(p).all():
            return 0.0, 0.0
        dt = np.array(self.times) - np.mean(self.times)
        return float(dt @ (p - p.mean()) / (dt @ dt)), float(age)


class ValveFeatureExtractor:
    """Turns one run's valve telemetry, sample by sample, into catalog.VALVE_FEATURES.

    ``push`` takes sample k: its time, its sensor values (catalog.CHANNELS order, SI; the
    pressures of the ullage and the isolated volumes are used), the switch and command states
    (used only to start, at the first sample) and the events carried by the sample; it
    returns the (31,) feature vector. The batch path (:func:`valve_features`) is this
    same loop, so live and offline features are the same numbers. Stroke stages are measured
    against ``reference`` (default: the twin design's prior); with ``log``, every completed
    stage is appended to it as (valve index, stage, duration s).
    """

    def __init__(self, reference: StrokeReference | None = None, log: list | None = None) -> None:
        self.reference = DEFAULT_REFERENCE if reference is None else reference
        self.log = log
        self.reset()

    def reset(self) -> None:
        self._valves: list[_Valve] | None = None
        self._locked = False
        self._t_unlock = -np.inf
        self._p_prev = np.nan
        self._p_now = np.nan
        self._first_crack = np.nan
        self._first_reseat = np.nan
        self._crack_shift = 0.0
        self._reseat_shift = 0.0
        self._skip_reseat = False
        self._volumes = [_IsolatedVolume(c, v) for _, c, v in catalog.ISOLATED_VOLUMES]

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
        if self._valves is None:
            self._locked = bool(lrv_lockup)
            self._valves = [
                _Valve(
                    v,
                    bool(commanded_open[v]),
                    bool(open_switch[v]),
                    bool(closed_switch[v]),
                    self.reference,
                    self.log,
                )
                for v in range(len(catalog.VALVES))
            ]
            # Events of the first sample happened at or before it: start from before them.
            self._p_prev = float(sensors[_ULLAGE])
        ullage_pressure_pa = float(sensors[_ULLAGE])
        self._p_now = ullage_pressure_pa
        for t, v, kind in events:
            self._event(float(t), int(v), int(kind))
        if np.isfinite(ullage_pressure_pa):
            self._p_prev = ullage_pressure_pa
        t = float(elapsed)
        slopes = [vol.push(t, float(sensors[vol.channel]), self._valves) for vol in self._volumes]
        return self._vector(t, slopes)

    def _event(self, t: float, v: int, kind: int) -> None:
        valves = self._valves
        assert valves is not None
        for vol in self._volumes:
            vol.event(t, v)
        if kind in (ValveEvent.COMMAND_OPEN, ValveEvent.COMMAND_CLOSE):
            if v != _LRV:
                valves[v].command(t, kind == ValveEvent.COMMAND_OPEN)
            return
        if kind == ValveEvent.LOCKUP:
            self._locked = True
            valves[_LRV].pending.pop("unlock_delay", None)
            if not valves[_LRV].closed:
                self._skip_reseat = True  # forced closed: not a reseat at the reseat pressure
            return
        if kind == ValveEvent.UNLOCK:
            self._locked = False
            self._t_unlock = t
            valves[_LRV]._end_uncommanded(t)
            if valves[_LRV].closed and self._p_prev > self._first_crack:  # NaN: no crack yet
                valves[_LRV].pending["unlock_delay"] = t
            return
        lrv = valves[_LRV]
        if v == _LRV and not self._locked and np.isfinite(self._p_prev):
            if kind == ValveEvent.CLOSED_SWITCH_BREAK and t - self._t_unlock > UNLOCK_RELIEF_S:
                if np.isnan(self._first_crack):
                    self._first_crack = self._p_prev
                self._crack_shift = self._p_prev - self._first_crack
            elif kind == ValveEvent.CLOSED_SWITCH_MAKE and np.isfinite(self._p_now):
                if self._skip_reseat:
                    self._skip_reseat = False
                else:
                    if np.isnan(self._first_reseat):
                        self._first_reseat = self._p_now
                    self._reseat_shift = self._p_now - self._first_reseat
        elif v == _LRV and kind == ValveEvent.CLOSED_SWITCH_MAKE:
            self._skip_reseat = False
        (lrv if v == _LRV else valves[v]).switch(t, kind, self._locked)

    def _vector(self, t: float, slopes: list[tuple[float, float]]) -> np.ndarray:
        valves = self._valves
        assert valves is not None
        out = np.empty(_N_FEATURES)
        for v in range(_N_SOV):
            d = valves[v].values(t)
            i = v * _PER_SOV
            out[i : i + _PER_SOV] = (
                d["open_delay"],
                d["open_travel"],
                d["close_delay"],
                d["close_travel"],
                d["uncommanded"],
            )
        d = valves[_LRV].values(t)
        out[_N_SOV * _PER_SOV :] = (
            d["open_travel"],
            d["close_travel"],
            d["unlock_delay"],
            d["uncommanded"],
            d["partial"],
            self._crack_shift,
            self._reseat_shift,
            *(x for pair in slopes for x in pair),
        )
        return out


def valve_features(
    telemetry: ValveTelemetry,
    sensors: np.ndarray,
    reference: StrokeReference | None = None,
    *,
    log: list | None = None,
) -> np.ndarray:
    """(T, 31) features of a whole run from its telemetry and its (T, 7) sensor values
    (catalog.CHANNELS order), strokes measured against ``reference`` (default: the twin
    design's prior): :class:`ValveFeatureExtractor` over every sample."""
    sensors = np.asarray(sensors, dtype=np.float64)
    if sensors.shape != (telemetry.n_samples, len(catalog.CHANNELS)):
        raise ValueError(
            f"sensors must be ({telemetry.n_samples}, {len(catalog.CHANNELS)}) in "
            f"catalog.CHANNELS order, got {sensors.shape}"
        )
    ex = ValveFeatureExtractor(reference, log)
    n = telemetry.n_samples
    out = np.empty((n, _N_FEATURES))
    ev = np.column_stack(
        (telemetry.event_time, telemetry.event_valve, telemetry.event_kind)
    ).tolist()
    bounds = np.searchsorted(telemetry.event_sample, np.arange(n + 1))
    for k in range(n):
        out[k] = ex.push(
            telemetry.time[k],
            sensors[k],
            telemetry.open_switch[k],
            telemetry.closed_switch[k],
            telemetry.commanded_open[k],
            bool(telemetry.lrv_lockup[k]),
            ev[bounds[k] : bounds[k + 1]],
        )
    return out


def trial_valve_features(trial, reference: StrokeReference | None = None) -> np.ndarray:
    """(T, 31) valve features of a simulated Trial (its instruments, its noisy sensors)."""
    return valve_features(ValveTelemetry.from_trial(trial), trial.sensors, reference)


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
