"""The valve instruments a ground system records, derived from the twin's exact valve motion.

Per valve, an open and a closed limit switch (made at ``catalog.OPEN_SWITCH_POSITION`` and
``catalog.CLOSED_SWITCH_POSITION`` of the poppet travel); per commanded valve the controller's
open/close command; for the LRV its lockup command (the LRV itself is self-actuated: its relief
"command" is internal to the valve and not measured). Discrete changes are time-stamped by
change-of-state acquisition at ``catalog.EVENT_RESOLUTION_S`` (1 ms), far finer than the
2.18 Hz analog grid: a timestamp is the first acquisition tick at or after the change, and a
switch adds a small positive actuation jitter (|N(0, 0.5 ms)|, seeded by the trial's noise
seed). docs/plant.md, "Valve telemetry", says why these instruments and this resolution.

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
        for v, (t, kind) in _switch_crossings(trial.strokes, time[-1]):
            jitter = abs(float(rng.standard_normal())) * SWITCH_JITTER_S
            events.append((_tick(t + jitter), v, int(kind)))
        # Commands sort before switch changes stamped at the same tick (cause before effect).
        events.sort(key=lambda e: (e[0], e[2] > ValveEvent.UNLOCK))
        ev = np.array(events, dtype=np.float64).reshape(-1, 3)
        ev_time = np.ascontiguousarray(ev[:, 0])
        ev_valve = ev[:, 1].astype(np.uint8)
        ev_kind = ev[:, 2].astype(np.uint8)
        ev_sample = np.searchsorted(time, ev_time, side="left").astype(np.int64)
        ev_sample = np.minimum(ev_sample, time.shape[0] - 1)
        open_sw, closed_sw = _switch_states(
            x0 >= catalog.OPEN_SWITCH_POSITION,
            x0 <= catalog.CLOSED_SWITCH_POSITION,
            ev_valve,
            ev_kind,
            ev_sample,
            time.shape[0],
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
        )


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
