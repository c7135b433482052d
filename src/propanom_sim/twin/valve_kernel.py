"""The valve-feature extractor's arithmetic, compiled (numba): one sample at a time.

:mod:`~propanom_sim.twin.valve_features` describes what the features are; this module is how
they are computed. The live extractor (``ValveFeatureExtractor.push``) calls
:func:`push_sample` once per sample and the batch path (``valve_features``) calls
:func:`run_samples`, which is the same function in a compiled loop, so live and batch give
the same bits. The state of a run lives in a few arrays (:func:`new_state`); the stroke
reference in others (:func:`reference_arrays`). Sums follow numpy's order (the isolated-volume
slope's mean is numpy's pairwise sum, its dot products BLAS's, as ``np.dot`` in numba calls
it), so the numbers are those of the plain-numpy implementation this replaced.
"""

from __future__ import annotations

import numpy as np
from numba import njit

from propanom_sim import catalog
from propanom_sim.catalog import ValveEvent
from propanom_sim.twin import plant_design as pd

N_VALVES = len(catalog.VALVES)
LRV = catalog.VALVES.index("LRV")
ULLAGE = catalog.CHANNELS.index("ullage_pressure")
N_SOV = len(catalog.COMMANDED_VALVES)
N_FEATURES = len(catalog.VALVE_FEATURES)
_PER_SOV = 5  # features per commanded valve, then the LRV's seven
_LRV_FEATURES = 7
#: Stage columns (stroke_reference.STAGES order), then the held excursion and partial stroke.
OPEN_DELAY, OPEN_TRAVEL, CLOSE_DELAY, CLOSE_TRAVEL, UNLOCK_DELAY = range(5)
N_STAGES = 5
UNCOMMANDED, PARTIAL = 5, 6
#: Per-valve float state: pending stage start times (NaN: not pending), held values, the
#: uncommanded excursion's start (NaN: none) and sign.
_PENDING, _HELD, _UNC_START, _UNC_SIGN = 0, N_STAGES, N_STAGES + 7, N_STAGES + 8
_VALVE_FLOATS = N_STAGES + 9
#: Per-valve flags: commanded open, open switch made, closed switch made.
_CMD, _OPENED, _CLOSED = 0, 1, 2
#: Run-wide scalars.
_STARTED, _LOCKED, _T_UNLOCK, _P_PREV, _P_NOW = 0, 1, 2, 3, 4
_FIRST_CRACK, _FIRST_RESEAT, _CRACK_SHIFT, _RESEAT_SHIFT, _SKIP_RESEAT = 5, 6, 7, 8, 9
_RESYNC = 10  # the valve telemetry was lost: start again from the next message's states
_N_SCALARS = 11

# --- The switch checks (instrument faults): see propanom_sim.twin.valve_features ----------
#: A break of a switch within this time after its make is contact bounce, not a move (s):
#: above the longest bounce measured on real switches (6.2 ms, instruments.BOUNCE_MAX_S).
BOUNCE_S = 0.010
#: An excursion off an end shorter than this, with no command of the valve near it and the
#: other switch never made, is a chattering switch: no valve failure of the catalog is that
#: brief (a fail open or closed lasts 0.8-1.6 s), and none was seen in 300 runs of its
#: classes (s).
CHATTER_S = 0.1
#: How long a suspect switch may wait for the pressures to tell (s) before it is let go
#: (while other valves of its volume move, they cannot).
SUSPECT_WAIT_S = 10.0
#: An SOV commanded open this long that left its seat and never made its open switch has an
#: open switch that lies: the catalog's slowest opening adds 0.25 s to a 50 ms stroke, and
#: a fail closed returns the valve to its seat at once (s).
OPEN_NEVER_MADE_S = 0.5
#: An LRV or uncommanded SOV off its seat this long that then made its open switch, while
#: the pressures showed no gas passing, was seated all along: its closed switch lies (s).
SEATED_LIMBO_S = 1.0
#: Samples after the suspect sample before "no flow" is concluded.
NO_FLOW_SAMPLES = 2
#: A valve off its seat with no flow is a seat switch that lies only once it has been off
#: longer than the catalog's brief faults (fail open and fail closed last 0.8-1.6 s, and a
#: slightly lifted poppet passes little gas): s.
OFF_SEAT_S = 2.5
#: Per valve (catalog.VALVES order): the pressure that moves when it passes gas, as weights
#: on catalog.CHANNELS: for SOV-TOW the helium of Tower and Bottle together (the Bottle's
#: pressure by its volume over the Tower's: SOV-HB only moves gas between them), for SOV-HB
#: the Bottle, for the SOV-PTs the ullage and, falling, for the LRV; the rate of change
#: (Pa/s, beyond the signature's trend) that is flow, and the valves that must sit closed
#: for it to tell (else the check waits). Full open moves them by 0.8-1.6 MPa/s (SOV-TOW,
#: SOV-HB), 120 kPa/s (an SOV-PT) and 6 kPa/s (the LRV); a catalog fail open, at 10-30 % of
#: the stroke, by a tenth of that or more; a closed volume's thermal relaxation, the LO2
#: fill's compression of the ullage and its recovery after a reseat by a few percent of it.
_TOWER, _BOTTLE = (
    catalog.CHANNELS.index("tower_pressure"),
    catalog.CHANNELS.index("bottle_pressure"),
)
SIGNATURE = np.zeros((N_VALVES, len(catalog.CHANNELS)))
SIGNATURE[0, _TOWER] = 1.0
SIGNATURE[0, _BOTTLE] = pd.BOTTLE_VOLUME_M3 / pd.TOWER_VOLUME_M3
SIGNATURE[1, _BOTTLE] = 1.0
SIGNATURE[2, ULLAGE] = SIGNATURE[3, ULLAGE] = 1.0
SIGNATURE[4, ULLAGE] = -1.0
FLOW_PA_S = np.array([150.0e3, 150.0e3, 8.0e3, 8.0e3, 2.0e3])
#: A rate under this fraction of FLOW_PA_S is no flow.
NO_FLOW_FRACTION = 0.3
SIGNATURE_CLOSED = np.array(
    [[v in req for v in catalog.VALVES] for req in
     (("SOV-PT1", "SOV-PT2"), ("SOV-PT1", "SOV-PT2"), ("LRV",), ("LRV",),
      ("SOV-PT1", "SOV-PT2"))]
)  # fmt: skip
#: Switch check codes (the kernel's checks output): the switch that disagrees.
CHECK_OK, CHECK_PENDING, CHECK_OPEN, CHECK_CLOSED = 0.0, -1.0, 1.0, 2.0
N_CHECKS = N_VALVES + 1  # one per valve, then the valve telemetry lost
#: Per-valve instrument floats: last accepted make of each switch, a break held as bounce,
#: the limbo (neither switch made: its start, which switch left, the command then, how long
#: it lasted, whether the same switch made again), the suspect state (kind, start time and
#: signature, trend, samples, the rate the pressures last told, done), the verdict, the last
#: command, and when the valves that confound its signature last moved.
_T_MADE_O, _T_MADE_C, _PEND_O, _PEND_C = 0, 1, 2, 3
_LIMBO_T, _LIMBO_FROM, _SUSP, _SUSP_P0, _SUSP_K, _SUSP_T, _SUSP_DONE = 4, 5, 6, 7, 8, 9, 10
_VERDICT, _T_CMD, _SUSP_TS, _SUSP_SLOPE = 11, 12, 13, 14
_LIMBO_LEN, _LIMBO_BACK, _LIMBO_CMD, _T_LOUD, _SUSP_FLAST, _SUSP_TOLD = 15, 16, 17, 18, 19, 20
_BOTH_SEEN = 21
_N_INST = 22
#: Samples of each valve's signature kept to take its trend before a suspect: the change a
#: valve at rest would have shown anyway. Only the SOV-PTs' signature drifts toward what
#: flow looks like (the ullage rises as the LO2 fills); the others' drift away from it (a
#: filled volume cools, a filling tank's ullage rises against the LRV's), where a trend
#: extrapolated past a change of regime (the fill's end) would only invent flow.
TREND_SAMPLES = 6
TREND_CORRECTED = np.array([v in ("SOV-PT1", "SOV-PT2") for v in catalog.VALVES])
#: Suspect kinds: both switches made; neither, since the closed one broke; since the open.
_SUSP_BOTH, _SUSP_FROM_CLOSED, _SUSP_FROM_OPEN = 1.0, 2.0, 3.0

_COMMAND_OPEN = int(ValveEvent.COMMAND_OPEN)
_COMMAND_CLOSE = int(ValveEvent.COMMAND_CLOSE)
_LOCKUP = int(ValveEvent.LOCKUP)
_UNLOCK = int(ValveEvent.UNLOCK)
_CLOSED_BREAK = int(ValveEvent.CLOSED_SWITCH_BREAK)
_CLOSED_MAKE = int(ValveEvent.CLOSED_SWITCH_MAKE)
_OPEN_MAKE = int(ValveEvent.OPEN_SWITCH_MAKE)
_OPEN_BREAK = int(ValveEvent.OPEN_SWITCH_BREAK)


def new_state(n_volumes: int, slope_samples: int) -> tuple:
    """The arrays of a fresh run: (valve floats, valve flags, scalars, volume times, volume
    pressures, volume counts, volume last events, instrument floats, previous outputs, the
    valves' signature histories)."""
    vf = np.full((N_VALVES, _VALVE_FLOATS), np.nan)
    vf[:, _HELD : _HELD + 7] = 0.0
    vf[:, _UNC_SIGN] = 1.0
    flags = np.zeros((N_VALVES, 3), dtype=np.bool_)
    g = np.zeros(_N_SCALARS)
    g[_T_UNLOCK] = -np.inf
    g[_P_PREV] = g[_P_NOW] = g[_FIRST_CRACK] = g[_FIRST_RESEAT] = np.nan
    vol_t = np.zeros((n_volumes, slope_samples))
    vol_p = np.zeros((n_volumes, slope_samples))
    vol_n = np.zeros(n_volumes, dtype=np.int64)
    vol_last = np.full(n_volumes, np.nan)
    inst = np.full((N_VALVES, _N_INST), np.nan)
    inst[:, _T_MADE_O] = inst[:, _T_MADE_C] = -np.inf
    inst[:, _SUSP] = inst[:, _VERDICT] = inst[:, _BOTH_SEEN] = 0.0
    inst[:, _T_CMD] = -np.inf
    inst[:, _T_LOUD] = -np.inf
    last = np.zeros(N_FEATURES + N_CHECKS)
    trend = np.full((N_VALVES, TREND_SAMPLES, 2), np.nan)  # (time s, signature Pa), oldest first
    return vf, flags, g, vol_t, vol_p, vol_n, vol_last, inst, last, trend


@njit(cache=True)
def _pairwise_mean(a: np.ndarray) -> float:
    """numpy's ``a.mean()`` for a contiguous 1-D float64 array of at most 128 values."""
    n = a.shape[0]
    if n < 8:
        s = 0.0
        for i in range(n):
            s += a[i]
        return s / n
    r = np.empty(8)
    for j in range(8):
        r[j] = a[j]
    m = n - n % 8
    for i in range(8, m, 8):
        for j in range(8):
            r[j] += a[i + j]
    s = ((r[0] + r[1]) + (r[2] + r[3])) + ((r[4] + r[5]) + (r[6] + r[7]))
    for i in range(m, n):
        s += a[i]
    return s / n


@njit(cache=True)
def _log(log, log_n, v, stage, duration):
    k = log_n[0]
    if k < log.shape[0]:
        log[k, 0] = v
        log[k, 1] = stage
        log[k, 2] = duration
    log_n[0] = k + 1


@njit(cache=True)
def _finish(vf, v, stage, t, nominal, band, log, log_n):
    t0 = vf[v, _PENDING + stage]
    if not np.isnan(t0):
        vf[v, _PENDING + stage] = np.nan
        _log(log, log_n, v, stage, t - t0)
        excess = t - t0 - nominal[v, stage]
        vf[v, _HELD + stage] = excess if abs(excess) > band[v, stage] else 0.0


@njit(cache=True)
def _end_uncommanded(vf, v, t, min_s):
    start = vf[v, _UNC_START]
    if not np.isnan(start):
        if t - start >= min_s:
            vf[v, _HELD + UNCOMMANDED] = vf[v, _UNC_SIGN] * (t - start)
        vf[v, _UNC_START] = np.nan


@njit(cache=True)
def _command(vf, flags, v, t, open_, nominal, band, log, log_n, min_s):
    flags[v, _CMD] = open_
    _end_uncommanded(vf, v, t, min_s)
    if open_:
        if not np.isnan(vf[v, _PENDING + CLOSE_DELAY]):  # reversed before it left open
            _finish(vf, v, CLOSE_DELAY, t, nominal, band, log, log_n)
        if flags[v, _CLOSED]:
            vf[v, _PENDING + OPEN_DELAY] = t
    else:
        if not np.isnan(vf[v, _PENDING + OPEN_DELAY]):  # reversed before it left its seat
            _finish(vf, v, OPEN_DELAY, t, nominal, band, log, log_n)
        if flags[v, _OPENED]:
            vf[v, _PENDING + CLOSE_DELAY] = t


@njit(cache=True)
def _switch(vf, flags, v, t, kind, locked, nominal, band, partial_limit, log, log_n, min_s):
    lrv = v == LRV
    cmd = flags[v, _CMD]
    if kind == _CLOSED_BREAK:
        flags[v, _CLOSED] = False
        if not np.isnan(vf[v, _PENDING + OPEN_DELAY]):
            _finish(vf, v, OPEN_DELAY, t, nominal, band, log, log_n)
        elif not np.isnan(vf[v, _PENDING + UNLOCK_DELAY]):
            _finish(vf, v, UNLOCK_DELAY, t, nominal, band, log, log_n)
        elif (locked if lrv else not cmd) and np.isnan(vf[v, _UNC_START]):
            vf[v, _UNC_START] = t
            vf[v, _UNC_SIGN] = 1.0
        vf[v, _PENDING + OPEN_TRAVEL] = t
    elif kind == _OPEN_MAKE:
        flags[v, _OPENED] = True
        _finish(vf, v, OPEN_TRAVEL, t, nominal, band, log, log_n)
        vf[v, _PENDING + CLOSE_TRAVEL] = np.nan  # a closing reversed before it seated
        if not lrv and cmd:
            _end_uncommanded(vf, v, t, min_s)
    elif kind == _OPEN_BREAK:
        flags[v, _OPENED] = False
        if not np.isnan(vf[v, _PENDING + CLOSE_DELAY]):
            _finish(vf, v, CLOSE_DELAY, t, nominal, band, log, log_n)
        elif not lrv and cmd and np.isnan(vf[v, _UNC_START]):
            vf[v, _UNC_START] = t
            vf[v, _UNC_SIGN] = -1.0
        vf[v, _PENDING + CLOSE_TRAVEL] = t
    elif kind == _CLOSED_MAKE:
        flags[v, _CLOSED] = True
        _finish(vf, v, CLOSE_TRAVEL, t, nominal, band, log, log_n)
        t0 = vf[v, _PENDING + OPEN_TRAVEL]
        if not np.isnan(t0):
            vf[v, _PENDING + OPEN_TRAVEL] = np.nan
            vf[v, _HELD + PARTIAL] = t - t0 if t - t0 > partial_limit else 0.0
            _log(log, log_n, v, N_STAGES, t - t0)
        if lrv or not cmd:
            _end_uncommanded(vf, v, t, min_s)


@njit(cache=True)
def _event(state, ref, t, v, kind, log, log_n, params):
    vf, flags, g, vol_last = state[0], state[1], state[2], state[6]
    nominal, band, partial_limit, members = ref[0], ref[1], ref[3], ref[4]
    min_s, relief_s = params[0], params[1]
    for j in range(members.shape[0]):
        if members[j, v]:
            vol_last[j] = t
    if kind == _COMMAND_OPEN or kind == _COMMAND_CLOSE:
        if v != LRV:
            _command(vf, flags, v, t, kind == _COMMAND_OPEN, nominal, band, log, log_n, min_s)
        return
    if kind == _LOCKUP:
        g[_LOCKED] = 1.0
        vf[LRV, _PENDING + UNLOCK_DELAY] = np.nan
        if not flags[LRV, _CLOSED]:
            g[_SKIP_RESEAT] = 1.0  # forced closed: not a reseat at the reseat pressure
        return
    if kind == _UNLOCK:
        g[_LOCKED] = 0.0
        g[_T_UNLOCK] = t
        _end_uncommanded(vf, LRV, t, min_s)
        if flags[LRV, _CLOSED] and g[_P_PREV] > g[_FIRST_CRACK]:  # NaN: no crack yet
            vf[LRV, _PENDING + UNLOCK_DELAY] = t
        return
    locked = g[_LOCKED] != 0.0
    if v == LRV and not locked and np.isfinite(g[_P_PREV]):
        if kind == _CLOSED_BREAK and t - g[_T_UNLOCK] > relief_s:
            if np.isnan(g[_FIRST_CRACK]):
                g[_FIRST_CRACK] = g[_P_PREV]
            g[_CRACK_SHIFT] = g[_P_PREV] - g[_FIRST_CRACK]
        elif kind == _CLOSED_MAKE and np.isfinite(g[_P_NOW]):
            if g[_SKIP_RESEAT] != 0.0:
                g[_SKIP_RESEAT] = 0.0
            else:
                if np.isnan(g[_FIRST_RESEAT]):
                    g[_FIRST_RESEAT] = g[_P_NOW]
                g[_RESEAT_SHIFT] = g[_P_NOW] - g[_FIRST_RESEAT]
    elif v == LRV and kind == _CLOSED_MAKE:
        g[_SKIP_RESEAT] = 0.0
    _switch(vf, flags, v, t, kind, locked, nominal, band, partial_limit, log, log_n, min_s)


@njit(cache=True)
def _value(vf, v, column, t, nominal, tol):
    """A held value, or the running one of a stage still in progress past its tolerance."""
    out = vf[v, _HELD + column]
    if column < N_STAGES:
        t0 = vf[v, _PENDING + column]
        if not np.isnan(t0):
            running = t - t0 - nominal[v, column]
            if running > tol[v]:
                out = running
    return out


@njit(cache=True)
def _uncommanded(vf, v, t, min_s):
    start = vf[v, _UNC_START]
    if not np.isnan(start) and t - start >= min_s:
        return vf[v, _UNC_SIGN] * (t - start)
    return vf[v, _HELD + UNCOMMANDED]


@njit(cache=True)
def _volume(state, j, t, pressure, channels_members, settle_s, window):
    vf, flags, vol_t, vol_p = state[0], state[1], state[3], state[4]
    vol_n, vol_last = state[5], state[6]
    members = channels_members
    if np.isnan(vol_last[j]):
        vol_last[j] = t  # nothing is known of the run before its first sample
    n = vol_n[j]
    if n < window:
        vol_t[j, n] = t
        vol_p[j, n] = pressure
        n += 1
        vol_n[j] = n
    else:
        for i in range(window - 1):
            vol_t[j, i] = vol_t[j, i + 1]
            vol_p[j, i] = vol_p[j, i + 1]
        vol_t[j, window - 1] = t
        vol_p[j, window - 1] = pressure
    age = t - vol_last[j]
    if n < window or vol_t[j, 0] - vol_last[j] < settle_s:
        return 0.0, 0.0
    for v in range(members.shape[1]):
        if members[j, v]:
            if not flags[v, _CLOSED]:
                return 0.0, 0.0
            for s in range(N_STAGES):
                if not np.isnan(vf[v, _PENDING + s]):
                    return 0.0, 0.0
    p = vol_p[j].copy()
    for i in range(window):
        if not np.isfinite(p[i]):
            return 0.0, 0.0
    times = vol_t[j].copy()
    dt = times - _pairwise_mean(times)
    return np.dot(dt, p - _pairwise_mean(p)) / np.dot(dt, dt), age


@njit(cache=True)
def _accept(state, ref, t, v, kind, log, log_n, params):
    """An accepted (debounced) switch change or command into the features, and the limbo
    (neither switch made) it starts or ends."""
    flags, inst = state[1], state[7]
    _event(state, ref, t, v, kind, log, log_n, params)
    for w in range(N_VALVES):  # the valves whose signature this valve's strokes move
        if SIGNATURE_CLOSED[w, v]:
            inst[w, _T_LOUD] = t
    if kind < _CLOSED_BREAK:
        inst[v, _T_CMD] = t
        return
    if kind == _OPEN_MAKE:
        inst[v, _T_MADE_O] = t
    elif kind == _CLOSED_MAKE:
        inst[v, _T_MADE_C] = t
    _both_made(inst, flags, v, kind)
    limbo = not flags[v, _OPENED] and not flags[v, _CLOSED]
    if limbo and np.isnan(inst[v, _LIMBO_T]):
        inst[v, _LIMBO_T] = t
        inst[v, _LIMBO_FROM] = 1.0 if kind == _OPEN_BREAK else 2.0
        inst[v, _LIMBO_CMD] = 1.0 if flags[v, _CMD] else 0.0
    elif not limbo and not np.isnan(inst[v, _LIMBO_T]):
        came_back = (kind == _OPEN_MAKE) == (inst[v, _LIMBO_FROM] == 1.0)
        quiet = inst[v, _T_CMD] < inst[v, _LIMBO_T] - CHATTER_S  # no command near it
        at_rest = v == LRV or flags[v, _CMD] == (kind == _OPEN_MAKE)
        inst[v, _LIMBO_LEN] = t - inst[v, _LIMBO_T]
        inst[v, _LIMBO_BACK] = 1.0 if came_back else 0.0
        chatter = came_back and quiet and at_rest and t - inst[v, _LIMBO_T] < CHATTER_S
        if chatter and inst[v, _VERDICT] == 0.0:
            inst[v, _VERDICT] = CHECK_OPEN if kind == _OPEN_MAKE else CHECK_CLOSED
        inst[v, _LIMBO_T] = np.nan


@njit(cache=True)
def _both_made(inst, flags, v, kind):
    """Both switches made, as an event makes it so or ends it (also between two samples):
    an SOV's command says which lies; on the LRV, the switch that then breaks is the real
    one (a stuck switch never breaks)."""
    o, c = flags[v, _OPENED], flags[v, _CLOSED]
    if inst[v, _VERDICT] != 0.0:
        return
    if (kind == _OPEN_MAKE or kind == _CLOSED_MAKE) and o and c:
        if v != LRV:
            inst[v, _VERDICT] = CHECK_CLOSED if flags[v, _CMD] else CHECK_OPEN
        else:
            inst[v, _BOTH_SEEN] = 1.0
    elif inst[v, _BOTH_SEEN] != 0.0 and (kind == _OPEN_BREAK or kind == _CLOSED_BREAK):
        inst[v, _BOTH_SEEN] = 0.0
        if c and not o:  # the open switch moved, the seat switch stayed made
            inst[v, _VERDICT] = CHECK_CLOSED
        elif o and not c:
            inst[v, _VERDICT] = CHECK_OPEN


@njit(cache=True)
def _settle(state, ref, t, log, log_n, params):
    """Breaks held as bounce whose lockout has passed by ``t`` and the switch did not make
    again: real breaks, at the time they happened."""
    inst = state[7]
    held = ((_PEND_O, _T_MADE_O, _OPEN_BREAK), (_PEND_C, _T_MADE_C, _CLOSED_BREAK))
    for v in range(N_VALVES):
        for pend, made, kind in held:
            tb = inst[v, pend]
            if not np.isnan(tb) and t - inst[v, made] >= BOUNCE_S:
                inst[v, pend] = np.nan
                _accept(state, ref, tb, v, kind, log, log_n, params)


@njit(cache=True)
def _raw_event(state, ref, t, v, kind, log, log_n, params):
    """One event as the telemetry carries it: a switch's bounce held back (a break within
    BOUNCE_S of its make, and the make that ends it), the rest accepted."""
    flags, inst = state[1], state[7]
    _settle(state, ref, t, log, log_n, params)
    if kind < _CLOSED_BREAK:
        _accept(state, ref, t, v, kind, log, log_n, params)
        return
    is_open = kind == _OPEN_MAKE or kind == _OPEN_BREAK
    made_flag = _OPENED if is_open else _CLOSED
    pend = _PEND_O if is_open else _PEND_C
    t_made = inst[v, _T_MADE_O] if is_open else inst[v, _T_MADE_C]
    if kind == _OPEN_MAKE or kind == _CLOSED_MAKE:
        if not np.isnan(inst[v, pend]):
            inst[v, pend] = np.nan  # the bounce is over: the switch stays made
        elif not flags[v, made_flag]:
            _accept(state, ref, t, v, kind, log, log_n, params)
    elif flags[v, made_flag] and np.isnan(inst[v, pend]):
        if t - t_made < BOUNCE_S:
            inst[v, pend] = t
        else:
            _accept(state, ref, t, v, kind, log, log_n, params)


@njit(cache=True)
def _signature(sensors, v):
    """The pressure valve ``v``'s flow moves (SIGNATURE), Pa."""
    out = 0.0
    for c in range(sensors.shape[0]):
        if SIGNATURE[v, c] != 0.0:
            out += SIGNATURE[v, c] * sensors[c]
    return out


@njit(cache=True)
def _trend(history, t, now, quiet_from):
    """(value at ``t``, slope Pa/s) of the least-squares line through a valve's signature
    history since ``quiet_from`` (s: the other valves of its volume last moved a second
    before; ``now`` and 0 with fewer than 3 such samples)."""
    n = 0
    st = sp = 0.0
    for i in range(history.shape[0]):
        if np.isfinite(history[i, 1]) and history[i, 0] > quiet_from:
            n += 1
            st += history[i, 0]
            sp += history[i, 1]
    if n < 3:
        return now, 0.0
    mt, mp = st / n, sp / n
    num = den = 0.0
    for i in range(history.shape[0]):
        if np.isfinite(history[i, 1]) and history[i, 0] > quiet_from:
            num += (history[i, 0] - mt) * (history[i, 1] - mp)
            den += (history[i, 0] - mt) ** 2
    slope = num / den if den > 0.0 else 0.0
    return mp + slope * (t - mt), slope


@njit(cache=True)
def _remember(state, sensors, t):
    """Each valve's signature at this sample, into its trend history."""
    trend = state[9]
    for v in range(N_VALVES):
        for i in range(trend.shape[1] - 1):
            trend[v, i, 0] = trend[v, i + 1, 0]
            trend[v, i, 1] = trend[v, i + 1, 1]
        trend[v, -1, 0] = t
        trend[v, -1, 1] = _signature(sensors, v)


@njit(cache=True)
def _check_switches(state, sensors, t):
    """Each valve's switches against each other, its command and the pressures: a verdict
    (the switch that disagrees) latched in the state, or a suspect still waiting."""
    flags, inst = state[1], state[7]
    for v in range(N_VALVES):
        if inst[v, _VERDICT] != 0.0:
            continue
        o, c, cmd = flags[v, _OPENED], flags[v, _CLOSED], flags[v, _CMD]
        kind = 0.0
        if o and c:
            kind = _SUSP_BOTH
        elif not o and not c and not np.isnan(inst[v, _LIMBO_T]):
            kind = _SUSP_FROM_OPEN if inst[v, _LIMBO_FROM] == 1.0 else _SUSP_FROM_CLOSED
        if kind != inst[v, _SUSP]:
            verdict = _limbo_over(inst, v, kind)
            if verdict != 0.0:
                inst[v, _VERDICT] = verdict
                continue
            inst[v, _SUSP] = kind
            # A valve at rest before (off its seat, or a second switch made): the change is
            # judged against the signature's trend (TREND_CORRECTED); one that was passing
            # gas (left open): against the signature now, a closed volume holding it.
            p0, slope = _signature(sensors, v), 0.0
            if kind != _SUSP_FROM_OPEN and TREND_CORRECTED[v]:
                p0, slope = _trend(state[9][v], t, p0, inst[v, _T_LOUD] + 1.0)
            inst[v, _SUSP_P0] = p0
            inst[v, _SUSP_SLOPE] = slope
            inst[v, _SUSP_TS] = t
            inst[v, _SUSP_K] = 0.0
            inst[v, _SUSP_FLAST] = -np.inf
            inst[v, _SUSP_TOLD] = 0.0
            inst[v, _SUSP_T] = inst[v, _LIMBO_T] if kind != _SUSP_BOTH else t
            inst[v, _SUSP_DONE] = 0.0
            if kind == _SUSP_BOTH and v != LRV:
                inst[v, _VERDICT] = CHECK_CLOSED if cmd else CHECK_OPEN
                continue
        elif kind != 0.0:
            inst[v, _SUSP_K] += 1.0
        if kind == 0.0 or inst[v, _SUSP_DONE] != 0.0:
            continue
        telling = True
        for w in range(N_VALVES):
            if SIGNATURE_CLOSED[v, w] and not flags[w, _CLOSED]:
                telling = False
        p = _signature(sensors, v)
        elapsed = t - inst[v, _SUSP_TS]
        f = (p - inst[v, _SUSP_P0]) / elapsed - inst[v, _SUSP_SLOPE] if elapsed > 0 else 0.0
        told = telling and np.isfinite(f) and elapsed > 0
        if told:
            inst[v, _SUSP_FLAST] = f  # the rate over the whole suspect so far
            inst[v, _SUSP_TOLD] += 1.0
        never_made = (
            kind == _SUSP_FROM_CLOSED
            and v != LRV
            and cmd
            and inst[v, _LIMBO_CMD] == 1.0
            and t - inst[v, _LIMBO_T] >= OPEN_NEVER_MADE_S
        )
        if never_made and not (told and f < NO_FLOW_FRACTION * FLOW_PA_S[v]):
            inst[v, _VERDICT] = CHECK_OPEN  # commanded open, off its seat, never open
            continue
        if not told:
            continue
        flow = f > FLOW_PA_S[v]
        no_flow = inst[v, _SUSP_K] >= NO_FLOW_SAMPLES and f < NO_FLOW_FRACTION * FLOW_PA_S[v]
        if not (flow or no_flow):
            continue
        verdict = 0.0
        if kind == _SUSP_BOTH:  # the LRV: venting says it is open, so its seat switch lies
            verdict = CHECK_CLOSED if flow else CHECK_OPEN
        elif kind == _SUSP_FROM_CLOSED:  # off the seat, never open
            if v == LRV or not cmd:
                if no_flow and t - inst[v, _LIMBO_T] <= OFF_SEAT_S:
                    continue  # perhaps a brief lift passing little gas: wait
                verdict = CHECK_CLOSED if no_flow else 0.0  # nothing passes: still seated
            elif flow and inst[v, _SUSP_K] >= 1:  # past a slow opening's 0.25 s
                verdict = CHECK_OPEN  # commanded open, and it passes gas as if open
        else:  # left open, never seated
            if v == LRV or not cmd:
                verdict = CHECK_CLOSED if no_flow else 0.0  # closed as commanded
            elif flow:
                verdict = CHECK_OPEN  # commanded open and still passing gas
        if verdict != 0.0:
            inst[v, _VERDICT] = verdict
        else:
            inst[v, _SUSP_DONE] = 1.0  # the pressures say the valve moved: a valve fault


@njit(cache=True)
def _limbo_over(inst, v, kind):
    """The verdict when a valve's limbo (neither switch made) ends: a valve seen seated all
    along by the pressures that then made its open switch (its closed switch lies); 0 for
    none (one back on its seat says nothing more)."""
    if inst[v, _SUSP] != _SUSP_FROM_CLOSED or kind != 0.0 or inst[v, _LIMBO_BACK] == 1.0:
        return 0.0
    seated = (
        inst[v, _LIMBO_LEN] >= SEATED_LIMBO_S
        and inst[v, _SUSP_TOLD] >= NO_FLOW_SAMPLES
        and inst[v, _SUSP_FLAST] < NO_FLOW_FRACTION * FLOW_PA_S[v]
        and (v == LRV or inst[v, _LIMBO_CMD] == 0.0)
    )
    return CHECK_CLOSED if seated else 0.0


@njit(cache=True)
def _check_codes(state, t, checks):
    """The switch checks' outputs: a verdict, pending (a suspect the pressures have not
    told yet, let go after SUSPECT_WAIT_S), or ok."""
    inst = state[7]
    for v in range(N_VALVES):
        code = inst[v, _VERDICT]
        if code == 0.0:
            waiting = inst[v, _SUSP] != 0.0 and inst[v, _SUSP_DONE] == 0.0
            if waiting:
                start = inst[v, _SUSP_T]
                if not np.isnan(start) and t - start > SUSPECT_WAIT_S:
                    inst[v, _SUSP_DONE] = 1.0
                    waiting = False
            code = CHECK_PENDING if waiting else CHECK_OK
        checks[v] = code


@njit(cache=True)
def _resync(state, t, open_switch, closed_switch, commanded_open, lrv_lockup):
    """After lost valve telemetry: the switches and commands as the message now says, no
    stroke or excursion in progress (their start was not seen), volumes isolated from now."""
    vf, flags, g, vol_n, vol_last, inst = state[0], state[1], state[2], state[5], state[6], state[7]
    for v in range(N_VALVES):
        flags[v, _CMD] = commanded_open[v]
        flags[v, _OPENED] = open_switch[v]
        flags[v, _CLOSED] = closed_switch[v]
        for s in range(N_STAGES):
            vf[v, _PENDING + s] = np.nan
        vf[v, _UNC_START] = np.nan
        inst[v, _PEND_O] = inst[v, _PEND_C] = inst[v, _LIMBO_T] = np.nan
        inst[v, _SUSP] = 0.0
    g[_LOCKED] = 1.0 if lrv_lockup else 0.0
    for j in range(vol_last.shape[0]):
        vol_last[j] = t
        vol_n[j] = 0
    g[_RESYNC] = 0.0


@njit(cache=True)
def push_sample(
    state, ref, channels, params, elapsed, sensors, open_switch, closed_switch,
    commanded_open, lrv_lockup, ev_t, ev_v, ev_k, out, log, log_n, lost=False,
):  # fmt: skip
    """One sample: its events into the state, then its (31,) features and (6,) switch checks
    into ``out`` (len N_FEATURES + N_CHECKS). ``lost``: no valve telemetry for this sample
    (the features hold their last values, the checks say it)."""
    vf, flags, g, inst, last = state[0], state[1], state[2], state[7], state[8]
    nominal, tol, members = ref[0], ref[2], ref[4]
    min_s, settle_s, window = params[0], params[2], int(params[3])
    if lost:
        for i in range(out.shape[0]):
            out[i] = last[i]
        out[N_FEATURES + N_VALVES] = 1.0
        g[_RESYNC] = 1.0
        _remember(state, sensors, elapsed)
        return
    if g[_STARTED] == 0.0:
        g[_STARTED] = 1.0
        g[_LOCKED] = 1.0 if lrv_lockup else 0.0
        for v in range(N_VALVES):
            flags[v, _CMD] = commanded_open[v]
            flags[v, _OPENED] = open_switch[v]
            flags[v, _CLOSED] = closed_switch[v]
        # Events of the first sample happened at or before it: start from before them.
        g[_P_PREV] = sensors[ULLAGE]
    ullage = sensors[ULLAGE]
    g[_P_NOW] = ullage
    if g[_RESYNC] != 0.0:
        _resync(state, elapsed, open_switch, closed_switch, commanded_open, lrv_lockup)
    else:
        for e in range(ev_t.shape[0]):
            _raw_event(state, ref, ev_t[e], ev_v[e], ev_k[e], log, log_n, params)
        _settle(state, ref, elapsed, log, log_n, params)
    if np.isfinite(ullage):
        g[_P_PREV] = ullage
    t = elapsed
    _check_switches(state, sensors, t)
    i = 0
    for v in range(N_SOV):
        for column in (OPEN_DELAY, OPEN_TRAVEL, CLOSE_DELAY, CLOSE_TRAVEL):
            out[i] = _value(vf, v, column, t, nominal, tol)
            i += 1
        out[i] = _uncommanded(vf, v, t, min_s)
        i += 1
    for column in (OPEN_TRAVEL, CLOSE_TRAVEL, UNLOCK_DELAY):
        out[i] = _value(vf, LRV, column, t, nominal, tol)
        i += 1
    out[i] = _uncommanded(vf, LRV, t, min_s)
    out[i + 1] = vf[LRV, _HELD + PARTIAL]
    out[i + 2] = g[_CRACK_SHIFT]
    out[i + 3] = g[_RESEAT_SHIFT]
    i += 4
    for j in range(channels.shape[0]):
        slope, age = _volume(state, j, t, sensors[channels[j]], members, settle_s, window)
        for v in range(N_VALVES):
            if members[j, v] and inst[v, _VERDICT] != 0.0:
                slope, age = 0.0, 0.0  # a switch that lies cannot say the volume is shut
        out[i] = slope
        out[i + 1] = age
        i += 2
    for v in range(N_VALVES):  # a valve whose switch lies: its features set aside
        if inst[v, _VERDICT] != 0.0:
            lo = v * _PER_SOV if v < N_SOV else N_SOV * _PER_SOV
            hi = lo + (_PER_SOV if v < N_SOV else _LRV_FEATURES)
            for k in range(lo, hi):
                out[k] = 0.0
    _check_codes(state, t, out[N_FEATURES:])
    out[N_FEATURES + N_VALVES] = 0.0
    for i in range(out.shape[0]):
        last[i] = out[i]
    _remember(state, sensors, t)


@njit(cache=True)
def run_samples(
    state, ref, channels, params, time, sensors, open_switch, closed_switch, commanded_open,
    lrv_lockup, ev_t, ev_v, ev_k, bounds, out, log, log_n, lost,
):  # fmt: skip
    """:func:`push_sample` over every sample of a run; sample k's events are
    ``ev_*[bounds[k]:bounds[k + 1]]``; its features and checks go to ``out[k]``."""
    for k in range(time.shape[0]):
        lo, hi = bounds[k], bounds[k + 1]
        push_sample(
            state, ref, channels, params, time[k], sensors[k], open_switch[k],
            closed_switch[k], commanded_open[k], lrv_lockup[k], ev_t[lo:hi], ev_v[lo:hi],
            ev_k[lo:hi], out[k], log, log_n, lost[k],
        )  # fmt: skip
