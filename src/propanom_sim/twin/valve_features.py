"""Causal features of the valve telemetry, one vector per sample (catalog.VALVE_FEATURES).

What an engineer reads off discrete valve telemetry, as numbers a detector and a model can use:

- per commanded valve (the four SOVs), the excess over the design stroke (s) of the last
  *open delay* (open command -> closed switch breaks), *open travel* (closed switch breaks ->
  open switch makes), *close delay* (close command -> open switch breaks) and *close travel*
  (open switch breaks -> closed switch makes); and the length (s) of the last *uncommanded*
  excursion (the valve left the end position it was commanded to, without a command);
- for the LRV (self-actuated, only its lockup commanded): open and close travel excess, the
  uncommanded excursion (off its seat while locked up), the length of the last *partial
  stroke* (it left the seat and reseated without reaching full open), and the *crack* and
  *reseat shifts* (Pa): the ullage pressure at the last crack (seat switch breaks) or reseat
  (seat switch makes) minus that at the run's first. The ullage pressure moves slowly before a
  crack and after a reseat and fast in between, so a crack is read from the last analog
  sample before the switch change and a reseat from the first sample after it.

Each value holds until the next measurement of its kind; while a stroke or excursion is
still in progress past the design stroke plus a tolerance, the running value is shown
instead, so a valve that does not move when commanded is seen at once. In nominal runs every
timing feature is exactly 0 (an excess inside :data:`TIMING_DEADBAND_S` reads 0), as are
the uncommanded and partial-stroke features; 0 also stands for "not measured yet".
"""

from __future__ import annotations

from collections.abc import Iterable

import numpy as np

from propanom_sim import catalog
from propanom_sim.catalog import ValveEvent
from propanom_sim.twin import plant_design as pd
from propanom_sim.twin.instruments import ValveTelemetry

_SPAN = catalog.OPEN_SWITCH_POSITION - catalog.CLOSED_SWITCH_POSITION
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
#: Acceptance band of a measured stroke time: an excess within it is reported as 0 (s). Ten
#: times the switch jitter, a tenth of the SOVs' 50 ms design stroke; the smallest injected
#: slow opening (25 ms on SOV-PT) is five times it.
TIMING_DEADBAND_S = 0.005


def _tolerance(v: int) -> float:
    """How long past its design time a stroke may run before it shows as in progress (s)."""
    return max(pd.VALVE_OPEN_TIME_S[v], pd.VALVE_CLOSE_TIME_S[v])


class _Valve:
    """Stroke bookkeeping of one valve."""

    def __init__(self, v: int, commanded: bool, opened: bool, closed: bool) -> None:
        self.v = v
        self.cmd = commanded
        self.opened = opened
        self.closed = closed
        t_open, t_close = pd.VALVE_OPEN_TIME_S[v], pd.VALVE_CLOSE_TIME_S[v]
        self.nominal = {
            "open_delay": catalog.CLOSED_SWITCH_POSITION * t_open,
            "open_travel": _SPAN * t_open,
            "close_delay": (1.0 - catalog.OPEN_SWITCH_POSITION) * t_close,
            "close_travel": _SPAN * t_close,
        }
        self.tol = _tolerance(v)
        self.pending: dict[str, float] = {}  # stage -> time it started
        self.held = dict.fromkeys(("open_delay", "open_travel", "close_delay", "close_travel"), 0.0)
        self.held["uncommanded"] = 0.0
        self.held["partial"] = 0.0
        self.unc_start: float | None = None

    def _finish(self, stage: str, t: float) -> None:
        t0 = self.pending.pop(stage, None)
        if t0 is not None:
            excess = t - t0 - self.nominal[stage]
            self.held[stage] = excess if abs(excess) > TIMING_DEADBAND_S else 0.0

    def _end_uncommanded(self, t: float) -> None:
        if self.unc_start is not None:
            if t - self.unc_start >= UNCOMMANDED_MIN_S:
                self.held["uncommanded"] = t - self.unc_start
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
            elif (locked if lrv else not self.cmd) and self.unc_start is None:
                self.unc_start = t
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
                self.unc_start = t
            self.pending["close_travel"] = t
        elif kind == ValveEvent.CLOSED_SWITCH_MAKE:
            self.closed = True
            self._finish("close_travel", t)
            t0 = self.pending.pop("open_travel", None)
            if t0 is not None:
                self.held["partial"] = t - t0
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
            out["uncommanded"] = t - self.unc_start
        return out


class ValveFeatureExtractor:
    """Turns one run's valve telemetry, sample by sample, into catalog.VALVE_FEATURES.

    ``push`` takes sample k: its time, the ullage pressure (Pa), the switch and command
    states (used only to start, at the first sample) and the events carried by the sample;
    it returns the (26,) feature vector. The batch path (:func:`valve_features`) is this
    same loop, so live and offline features are the same numbers.
    """

    def __init__(self) -> None:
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

    def push(
        self,
        elapsed: float,
        ullage_pressure_pa: float,
        open_switch: np.ndarray,
        closed_switch: np.ndarray,
        commanded_open: np.ndarray,
        lrv_lockup: bool,
        events: Iterable[tuple[float, int, int]],
    ) -> np.ndarray:
        if self._valves is None:
            self._locked = bool(lrv_lockup)
            self._valves = [
                _Valve(v, bool(commanded_open[v]), bool(open_switch[v]), bool(closed_switch[v]))
                for v in range(len(catalog.VALVES))
            ]
            # Events of the first sample happened at or before it: start from before them.
            self._p_prev = float(ullage_pressure_pa)
        self._p_now = float(ullage_pressure_pa)
        for t, v, kind in events:
            self._event(float(t), int(v), int(kind))
        if np.isfinite(ullage_pressure_pa):
            self._p_prev = float(ullage_pressure_pa)
        return self._vector(float(elapsed))

    def _event(self, t: float, v: int, kind: int) -> None:
        valves = self._valves
        assert valves is not None
        if kind in (ValveEvent.COMMAND_OPEN, ValveEvent.COMMAND_CLOSE):
            if v != _LRV:
                valves[v].command(t, kind == ValveEvent.COMMAND_OPEN)
            return
        if kind == ValveEvent.LOCKUP:
            self._locked = True
            if not valves[_LRV].closed:
                self._skip_reseat = True  # forced closed: not a reseat at the reseat pressure
            return
        if kind == ValveEvent.UNLOCK:
            self._locked = False
            self._t_unlock = t
            valves[_LRV]._end_uncommanded(t)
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

    def _vector(self, t: float) -> np.ndarray:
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
            d["uncommanded"],
            d["partial"],
            self._crack_shift,
            self._reseat_shift,
        )
        return out


def valve_features(telemetry: ValveTelemetry, ullage_pressure_pa: np.ndarray) -> np.ndarray:
    """(T, 26) features of a whole run: :class:`ValveFeatureExtractor` over every sample."""
    ex = ValveFeatureExtractor()
    n = telemetry.n_samples
    out = np.empty((n, _N_FEATURES))
    ev = np.column_stack(
        (telemetry.event_time, telemetry.event_valve, telemetry.event_kind)
    ).tolist()
    bounds = np.searchsorted(telemetry.event_sample, np.arange(n + 1))
    for k in range(n):
        out[k] = ex.push(
            telemetry.time[k],
            ullage_pressure_pa[k],
            telemetry.open_switch[k],
            telemetry.closed_switch[k],
            telemetry.commanded_open[k],
            bool(telemetry.lrv_lockup[k]),
            ev[bounds[k] : bounds[k + 1]],
        )
    return out


_ULLAGE = catalog.CHANNELS.index("ullage_pressure")


def trial_valve_features(trial) -> np.ndarray:
    """(T, 26) valve features of a simulated Trial (its instruments, its noisy ullage)."""
    return valve_features(ValveTelemetry.from_trial(trial), trial.sensors[:, _ULLAGE])


#: Valve features checked against limits rather than a nominal ensemble (all of them). The
#: timing, uncommanded and partial-stroke features are exactly 0 in a nominal run, so any value
#: beyond its band is a fault. The LRV's crack and reseat shifts vary from run to run: their
#: limits are the nominal family's range (:func:`fit_shift_bounds`), like a redline. They are
#: kept out of the M-distance ensemble because before a run's second crack every nominal run
#: reads exactly 0, a window with no dispersion where any deviation would be "infinitely" far.
SHIFT_FEATURES: tuple[str, ...] = ("lrv_crack_shift", "lrv_reseat_shift")
_BAND_INDEX = np.array([i for i, n in enumerate(catalog.VALVE_FEATURES) if n not in SHIFT_FEATURES])
_BANDS = np.array(
    [
        TIMING_DEADBAND_S if "excess" in n else UNCOMMANDED_MIN_S
        for n in catalog.VALVE_FEATURES
        if n not in SHIFT_FEATURES
    ]
)
_SHIFT_INDEX = np.array([catalog.VALVE_FEATURES.index(n) for n in SHIFT_FEATURES])


def fit_shift_bounds(nominal_features: np.ndarray, margin: float = 0.25) -> list[list[float]]:
    """[[low, high]] (Pa) per shift feature: the nominal runs' range widened by ``margin``."""
    f = np.asarray(nominal_features)[..., _SHIFT_INDEX].reshape(-1, len(SHIFT_FEATURES))
    lo, hi = f.min(axis=0), f.max(axis=0)
    pad = margin * (hi - lo)
    return [[float(a), float(b)] for a, b in zip(lo - pad, hi + pad, strict=True)]


def limit_fractions(features: np.ndarray, shift_bounds: list[list[float]]) -> np.ndarray:
    """(..., 26) each feature over its limit: above 1 exactly where a limit is exceeded.

    Banded features: |x| / band. Shifts: x / high above 0, x / low below 0 (low < 0 < high).
    """
    f = np.asarray(features)
    out = np.empty(f.shape)
    out[..., _BAND_INDEX] = np.abs(f[..., _BAND_INDEX]) / _BANDS
    bounds = np.asarray(shift_bounds, dtype=np.float64)
    if bounds.shape != (len(SHIFT_FEATURES), 2) or not (
        np.all(bounds[:, 0] < 0) and np.all(bounds[:, 1] > 0)
    ):
        raise ValueError(f"shift_bounds must be [[low < 0, high > 0]] x 2, got {shift_bounds}")
    x = f[..., _SHIFT_INDEX]
    out[..., _SHIFT_INDEX] = np.where(x >= 0, x / bounds[:, 1], x / bounds[:, 0])
    return out
