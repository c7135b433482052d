"""The plain-Python valve-feature extractor the compiled kernel replaced
(propanom_sim.twin.valve_kernel), kept as the oracle the kernel is checked against bit for
bit (tests/test_valve_kernel.py). Not the product: propanom_sim.twin.valve_features is; its
docstring says what the features are."""

from __future__ import annotations

from collections.abc import Iterable

import numpy as np

from propanom_sim import catalog
from propanom_sim.catalog import ValveEvent
from propanom_sim.twin.instruments import ValveTelemetry
from propanom_sim.twin.stroke_reference import DEFAULT_REFERENCE, PARTIAL, STAGES, StrokeReference
from propanom_sim.twin.valve_features import (
    SLOPE_SAMPLES,
    SLOPE_SETTLE_S,
    UNCOMMANDED_MIN_S,
    UNLOCK_RELIEF_S,
)

_ULLAGE = catalog.CHANNELS.index("ullage_pressure")
_LRV = catalog.VALVES.index("LRV")
_N_SOV = len(catalog.COMMANDED_VALVES)
_PER_SOV = 5
_N_FEATURES = len(catalog.VALVE_FEATURES)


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
    telemetry = debounced(telemetry)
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


def measure_stages(telemetry: ValveTelemetry, sensors: np.ndarray) -> list[tuple[int, str, float]]:
    """Every completed stroke stage of a run as (valve index, stage, duration s)."""
    log: list[tuple[int, str, float]] = []
    valve_features(telemetry, sensors, log=log)
    return log


def debounced(telemetry: ValveTelemetry) -> ValveTelemetry:
    """``telemetry`` without its contact bounce: a break of a switch less than
    ``valve_kernel.BOUNCE_S`` after its make, with the make that ends it before then, is
    dropped (the kernel's rule, written over a whole run at once)."""
    import dataclasses

    from propanom_sim.twin.valve_kernel import BOUNCE_S

    makes = {ValveEvent.OPEN_SWITCH_MAKE: "o", ValveEvent.CLOSED_SWITCH_MAKE: "c"}
    breaks = {ValveEvent.OPEN_SWITCH_BREAK: "o", ValveEvent.CLOSED_SWITCH_BREAK: "c"}
    made = {}
    for v in range(len(catalog.VALVES)):
        made[(v, "o")] = bool(telemetry.open_switch[0, v])
        made[(v, "c")] = bool(telemetry.closed_switch[0, v])
    t_made = dict.fromkeys(made, -np.inf)
    held: dict = {}
    keep = np.ones(len(telemetry.event_time), dtype=bool)
    for i, (t, v, kind) in enumerate(
        zip(telemetry.event_time, telemetry.event_valve, telemetry.event_kind, strict=True)
    ):
        kind = ValveEvent(int(kind))
        if kind in makes:
            key = (int(v), makes[kind])
            if key in held:
                j = held.pop(key)
                if t < t_made[key] + BOUNCE_S:
                    keep[i] = keep[j] = False
                    continue
                made[key] = False
            if made[key]:
                keep[i] = False
                continue
            made[key], t_made[key] = True, t
        elif kind in breaks:
            key = (int(v), breaks[kind])
            if not made[key] or key in held:
                keep[i] = False
            elif t - t_made[key] < BOUNCE_S:
                held[key] = i
            else:
                made[key] = False
    return dataclasses.replace(
        telemetry,
        event_time=telemetry.event_time[keep],
        event_valve=telemetry.event_valve[keep],
        event_kind=telemetry.event_kind[keep],
        event_sample=telemetry.event_sample[keep],
    )
