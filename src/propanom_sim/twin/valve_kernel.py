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

N_VALVES = len(catalog.VALVES)
LRV = catalog.VALVES.index("LRV")
ULLAGE = catalog.CHANNELS.index("ullage_pressure")
N_SOV = len(catalog.COMMANDED_VALVES)
N_FEATURES = len(catalog.VALVE_FEATURES)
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
_N_SCALARS = 10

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
    pressures, volume counts, volume last events)."""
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
    return vf, flags, g, vol_t, vol_p, vol_n, vol_last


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
def push_sample(
    state, ref, channels, params, elapsed, sensors, open_switch, closed_switch,
    commanded_open, lrv_lockup, ev_t, ev_v, ev_k, out, log, log_n,
):  # fmt: skip
    """One sample: its events into the state, then its (31,) features into ``out``."""
    vf, flags, g = state[0], state[1], state[2]
    nominal, tol, members = ref[0], ref[2], ref[4]
    min_s, settle_s, window = params[0], params[2], int(params[3])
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
    for e in range(ev_t.shape[0]):
        _event(state, ref, ev_t[e], ev_v[e], ev_k[e], log, log_n, params)
    if np.isfinite(ullage):
        g[_P_PREV] = ullage
    t = elapsed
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
        out[i] = slope
        out[i + 1] = age
        i += 2


@njit(cache=True)
def run_samples(
    state, ref, channels, params, time, sensors, open_switch, closed_switch, commanded_open,
    lrv_lockup, ev_t, ev_v, ev_k, bounds, out, log, log_n,
):  # fmt: skip
    """:func:`push_sample` over every sample of a run; sample k's events are
    ``ev_*[bounds[k]:bounds[k + 1]]``; its features go to ``out[k]``."""
    for k in range(time.shape[0]):
        lo, hi = bounds[k], bounds[k + 1]
        push_sample(
            state, ref, channels, params, time[k], sensors[k], open_switch[k],
            closed_switch[k], commanded_open[k], lrv_lockup[k], ev_t[lo:hi], ev_v[lo:hi],
            ev_k[lo:hi], out[k], log, log_n,
        )  # fmt: skip
