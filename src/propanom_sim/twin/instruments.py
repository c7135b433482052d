"""The valve instruments a ground system records, derived from the twin's exact valve motion.

Per valve, an open and a closed limit switch (made at ``catalog.OPEN_SWITCH_POSITION`` and
``catalog.CLOSED_SWITCH_POSITION`` of the poppet travel); per commanded valve the controller's
open/close command; for the LRV its lockup command (the LRV itself is self-actuated: its relief
"command" is internal to the valve and not measured). Discrete changes are time-stamped by
change-of-state acquisition at ``catalog.EVENT_RESOLUTION_S`` (1 ms), far finer than the
2.18 Hz analog grid: a timestamp is the first acquisition tick at or after the change, and a
switch adds a small positive actuation jitter (|N(0, 0.5 ms)|, seeded by the trial's noise
seed). Each make bounces, as a real contact does: it breaks and makes again, 1 ms apart,
for :func:`bounce_s` (median 1.5 ms, at most 6 ms; Ganssle's measurements of 18 switches,
docs/plant.md); the monitor's features debounce it (``valve_kernel.BOUNCE_S``).
docs/plant.md, "Valve telemetry", says why these instruments and this resolution.

An out-of-catalog instrument fault (``catalog.NovelKind.INSTRUMENT``; evaluation only) acts
here and nowhere else: the valve moves as it should, its switch reads wrong (broken: never
made from the fault's start; stuck made: always made; chatter: its made contact opens for
5-30 ms now and then), or no ValveStates message reaches the ground for a span
(:attr:`ValveTelemetry.lost`).

Events between two analog samples belong to the later one: sample k carries the events in
``(t[k-1], t[k]]`` (sample 0 those at or before ``t[0]``), which is how ``ValveStates``
messages and bags carry them.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from propanom_sim import catalog
from propanom_sim.catalog import ValveEvent

if TYPE_CHECKING:
    from propanom_sim.twin.simulate import Trial

#: 1-sigma of the limit switches' actuation jitter, s (added as its absolute value).
SWITCH_JITTER_S: float = 0.5e-3
#: Contact bounce at a make, s: lognormal with this median and log-sigma, capped at the
#: longest (Ganssle, "A Guide to Debouncing", 2004: 18 switches, 1.6 ms on average, 6.2 ms
#: the longest bar two outliers).
BOUNCE_MEDIAN_S: float = 1.5e-3
BOUNCE_LOG_SIGMA: float = 0.6
BOUNCE_MAX_S: float = 6.0e-3
_MAKES = (ValveEvent.OPEN_SWITCH_MAKE, ValveEvent.CLOSED_SWITCH_MAKE)
_BREAK_OF = {
    ValveEvent.OPEN_SWITCH_MAKE: ValveEvent.OPEN_SWITCH_BREAK,
    ValveEvent.CLOSED_SWITCH_MAKE: ValveEvent.CLOSED_SWITCH_BREAK,
}

_COMMAND_KIND = {
    "open": ValveEvent.COMMAND_OPEN,
    "close": ValveEvent.COMMAND_CLOSE,
    "lockup": ValveEvent.LOCKUP,
    "unlock": ValveEvent.UNLOCK,
}


@dataclass(frozen=True)
class ValveTelemetry:
    """The valve instruments of one run on its sample grid.

    ``open_switch``/``closed_switch`` (T, 5) bool: switch states at each sample time, in
    ``catalog.VALVES`` order. ``commanded_open`` (T, 5) and ``lrv_lockup`` (T,): commands in
    force at each sample (the LRV column of ``commanded_open`` is the twin's internal relief
    state, not an instrument; nothing downstream reads it). Events, in time order:
    ``event_time`` (E,) s, ``event_valve`` (E,) index into VALVES, ``event_kind`` (E,)
    :class:`~propanom_sim.catalog.ValveEvent`, ``event_sample`` (E,) the sample carrying it.
    ``lost`` (T,) bool: samples whose ValveStates never reached the ground (a valve
    telemetry dropout; their events are not in the event arrays), None when none is.
    """

    time: np.ndarray
    open_switch: np.ndarray
    closed_switch: np.ndarray
    commanded_open: np.ndarray
    lrv_lockup: np.ndarray
    event_time: np.ndarray
    event_valve: np.ndarray
    event_kind: np.ndarray
    event_sample: np.ndarray
    lost: np.ndarray | None = None

    @property
    def n_samples(self) -> int:
        return int(self.time.shape[0])

    def sample_events(self, k: int) -> slice:
        """Slice of the event arrays carried by sample ``k``."""
        lo, hi = np.searchsorted(self.event_sample, [k, k + 1])
        return slice(int(lo), int(hi))

    @classmethod
    def from_trial(cls, trial: Trial) -> ValveTelemetry:
        """The instruments of a simulated trial (exact strokes, quantized and jittered)."""
        time = np.asarray(trial.time, dtype=np.float64)
        rng = np.random.default_rng(np.random.SeedSequence([int(trial.settings.noise_seed), 7]))
        events: list[tuple[float, int, int]] = []
        for t, valve, kind in trial.events:
            k = _COMMAND_KIND.get(kind)
            if k is None:  # LRV crack/reseat: the valve's own relief logic, not measured
                continue
            events.append((_tick(t), catalog.VALVES.index(valve), int(k)))
        x0 = np.asarray(trial.valve_position[0], dtype=np.float64)
        bounce_rng = np.random.default_rng(
            np.random.SeedSequence([int(trial.settings.noise_seed), 8])
        )
        switches: list[tuple[float, int, int]] = []
        for v, (t, kind) in _switch_crossings(trial.strokes, time[-1]):
            jitter = abs(float(rng.standard_normal())) * SWITCH_JITTER_S
            switches.append((_tick(t + jitter), v, int(kind)))
        bounces = []
        for i, make in enumerate(switches):
            if make[2] in _MAKES:  # the bounce ends where the switch really breaks again
                brk = _BREAK_OF[ValveEvent(make[2])]
                later = [e[0] for e in switches[i + 1 :] if e[1] == make[1] and e[2] == brk]
                until = min(later, default=math.inf)
                bounces += [e for e in _bounce(make, bounce_s(bounce_rng)) if e[0] < until]
        switches += bounces
        open0 = x0 >= catalog.OPEN_SWITCH_POSITION
        closed0 = x0 <= catalog.CLOSED_SWITCH_POSITION
        fault = trial.settings.novel
        lost = None
        if fault is not None and fault.kind == catalog.NovelKind.INSTRUMENT:
            start, end = float(trial.settings.anomaly_start_s), float(trial.settings.anomaly_end_s)
            if fault.valve is None:
                lost = (time >= start) & (time <= end)
            else:
                switches = _faulty_switch(
                    switches, open0, closed0, fault, start, end, time[-1], trial.settings.noise_seed
                )
        events += switches
        # Commands sort before switch changes stamped at the same tick (cause before effect).
        events.sort(key=lambda e: (e[0], e[2] > ValveEvent.UNLOCK))
        ev = np.array(events, dtype=np.float64).reshape(-1, 3)
        ev_time = np.ascontiguousarray(ev[:, 0])
        ev_valve = ev[:, 1].astype(np.uint8)
        ev_kind = ev[:, 2].astype(np.uint8)
        ev_sample = np.searchsorted(time, ev_time, side="left").astype(np.int64)
        ev_sample = np.minimum(ev_sample, time.shape[0] - 1)
        open_sw, closed_sw = _switch_states(
            open0, closed0, ev_valve, ev_kind, ev_sample, time.shape[0]
        )
        if lost is not None:  # a dropout: the events its samples carried never arrived
            kept = ~lost[ev_sample]
            ev_time, ev_valve, ev_kind, ev_sample = (
                np.ascontiguousarray(a[kept]) for a in (ev_time, ev_valve, ev_kind, ev_sample)
            )
        return cls(
            time=time,
            open_switch=open_sw,
            closed_switch=closed_sw,
            commanded_open=np.asarray(trial.valve_command, dtype=bool),
            lrv_lockup=np.asarray(trial.lrv_lockup, dtype=bool),
            event_time=ev_time,
            event_valve=ev_valve,
            event_kind=ev_kind,
            event_sample=ev_sample,
            lost=lost,
        )


def bounce_s(rng: np.random.Generator) -> float:
    """How long one make of a limit switch bounces, s (see :data:`BOUNCE_MEDIAN_S`)."""
    return min(BOUNCE_MEDIAN_S * math.exp(BOUNCE_LOG_SIGMA * rng.standard_normal()), BOUNCE_MAX_S)


def _bounce(make: tuple[float, int, int], duration: float) -> list[tuple[float, int, int]]:
    """The break and make again, one acquisition tick apart, of a make's bounce."""
    t, v, kind = make
    res = catalog.EVENT_RESOLUTION_S
    out = []
    for j in range(int(duration / (2.0 * res) + 0.5)):
        out.append((t + (2 * j + 1) * res, v, int(_BREAK_OF[ValveEvent(kind)])))
        out.append((t + (2 * j + 2) * res, v, kind))
    return out


def _faulty_switch(
    switches: list[tuple[float, int, int]],
    open0: np.ndarray,
    closed0: np.ndarray,
    fault: catalog.NovelFault,
    start: float,
    end: float,
    t_end: float,
    noise_seed: int,
) -> list[tuple[float, int, int]]:
    """The switch events of a run with ``fault`` (an instrument fault of one limit switch)
    acting on its switch from ``start`` (to ``end``, for chatter)."""
    v = catalog.VALVES.index(fault.valve)
    is_open = fault.switch == catalog.Switch.OPEN
    make = ValveEvent.OPEN_SWITCH_MAKE if is_open else ValveEvent.CLOSED_SWITCH_MAKE
    brk = _BREAK_OF[make]
    mine = sorted(e for e in switches if e[1] == v and e[2] in (make, brk))
    rest = [e for e in switches if not (e[1] == v and e[2] in (make, brk))]
    made = bool(open0[v] if is_open else closed0[v])
    t0 = _tick(start)
    before = [e for e in mine if e[0] < t0]
    for e in before:
        made = e[2] == make
    after = [e for e in mine if e[0] >= t0]
    mode = catalog.NovelMode(fault.mode)
    if mode is catalog.NovelMode.SWITCH_BROKEN:
        out = before + ([(t0, v, int(brk))] if made else [])
    elif mode is catalog.NovelMode.SWITCH_STUCK:
        out = before + ([] if made else [(t0, v, int(make))])
    else:  # chatter: while the healthy switch is made, its contact opens for 5-30 ms
        from propanom_sim.twin.settings import NOVEL_CHATTER_INTERVAL_S, NOVEL_CHATTER_OPEN_S

        rng = np.random.default_rng(np.random.SeedSequence([int(noise_seed), 9, int(fault.id)]))
        spans, state, t_prev = [], made, t0
        for e in [*after, (min(end, t_end), v, -1)]:
            if e[0] > min(end, t_end):
                e = (min(end, t_end), v, -1)
            if state:
                spans.append((t_prev, e[0]))
            if e[2] == -1:
                break
            state, t_prev = e[2] == make, e[0]
        out = list(mine)
        n_mine = len(out)
        t = t0 + float(rng.exponential(NOVEL_CHATTER_INTERVAL_S))
        while t < min(end, t_end):
            width = float(rng.uniform(*NOVEL_CHATTER_OPEN_S))
            tb, tm = _tick(t), _tick(t + width)
            if any(a < tb and tm + catalog.EVENT_RESOLUTION_S < b for a, b in spans):
                out += [(tb, v, int(brk)), (tm, v, int(make))]
            t += float(rng.exponential(NOVEL_CHATTER_INTERVAL_S))
        if len(out) == n_mine and spans:  # none fell while made: one, mid the longest span
            a, b = max(spans, key=lambda s: s[1] - s[0])
            width = float(rng.uniform(*NOVEL_CHATTER_OPEN_S))
            tb = _tick(0.5 * (a + b - width))
            if a < tb and tb + width + 2 * catalog.EVENT_RESOLUTION_S < b:
                out += [(tb, v, int(brk)), (_tick(tb + width), v, int(make))]
        return rest + out
    return rest + out


def _tick(t: float) -> float:
    """The first acquisition tick at or after ``t`` (s)."""
    res = catalog.EVENT_RESOLUTION_S
    return math.ceil(t / res - 1e-9) * res


def _switch_crossings(strokes, t_end: float) -> list[tuple[int, tuple[float, ValveEvent]]]:
    """Exact switch transition times from the twin's linear strokes.

    A stroke (start, valve, from, to, duration) holds until the valve's next stroke starts
    (a retarget interrupts it); a threshold crossed inside that span is a switch event.
    """
    c_lvl, o_lvl = catalog.CLOSED_SWITCH_POSITION, catalog.OPEN_SWITCH_POSITION
    by_valve: dict[int, list[tuple[float, float, float, float]]] = {}
    for t0, valve, x0, x1, dur in strokes:
        by_valve.setdefault(catalog.VALVES.index(valve), []).append((t0, x0, x1, dur))
    out: list[tuple[int, tuple[float, ValveEvent]]] = []
    for v, lst in by_valve.items():
        lst.sort(key=lambda s: s[0])
        for i, (t0, x0, x1, dur) in enumerate(lst):
            t_stop = lst[i + 1][0] if i + 1 < len(lst) else math.inf
            if dur <= 0 or x0 == x1:
                continue
            rate = abs(x1 - x0) / dur

            def at(level: float, t0=t0, x0=x0, rate=rate) -> float:
                return t0 + abs(level - x0) / rate

            if x1 > x0:
                crossings = []
                if x0 <= c_lvl < x1:
                    crossings.append((at(c_lvl), ValveEvent.CLOSED_SWITCH_BREAK))
                if x0 < o_lvl <= x1:
                    crossings.append((at(o_lvl), ValveEvent.OPEN_SWITCH_MAKE))
            else:
                crossings = []
                if x1 < o_lvl <= x0:
                    crossings.append((at(o_lvl), ValveEvent.OPEN_SWITCH_BREAK))
                if x1 <= c_lvl < x0:
                    crossings.append((at(c_lvl), ValveEvent.CLOSED_SWITCH_MAKE))
            for t, kind in crossings:
                if t <= t_stop and t <= t_end:
                    out.append((v, (t, kind)))
    return out


def _switch_states(open0, closed0, ev_valve, ev_kind, ev_sample, n: int):
    """Switch states at every sample from the initial states and the event stream."""
    open_sw = np.empty((n, len(catalog.VALVES)), dtype=bool)
    closed_sw = np.empty_like(open_sw)
    o = np.array(open0, dtype=bool)
    c = np.array(closed0, dtype=bool)
    j = 0
    for k in range(n):
        while j < len(ev_kind) and ev_sample[j] == k:
            kind, v = int(ev_kind[j]), int(ev_valve[j])
            if kind == ValveEvent.OPEN_SWITCH_MAKE:
                o[v] = True
            elif kind == ValveEvent.OPEN_SWITCH_BREAK:
                o[v] = False
            elif kind == ValveEvent.CLOSED_SWITCH_MAKE:
                c[v] = True
            elif kind == ValveEvent.CLOSED_SWITCH_BREAK:
                c[v] = False
            j += 1
        open_sw[k] = o
        closed_sw[k] = c
    return open_sw, closed_sw
