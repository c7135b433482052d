"""Valve behaviour and command logic: stroke ramps, pressure bands, LRV hysteresis, faults.

Each valve's position moves linearly toward its target at 1/stroke_time per second, so the
position between two discrete events is known in closed form (ramp state per valve:
x0, t0, target, rate). Discrete state ``ist`` = [command of the 5 valves, LRV lockup flag,
active SOV-PT band (-1 none, 0 valve test, 1..3 pre-launch steps)].

Command logic (all on true, noise-free pressures):
- SOV-TOW keeps the Tower in [tower_band_low, tower_band_high]: open below low, close above high.
- SOV-HB keeps the Helium Bottle in its band the same way.
- SOV-PT1 and SOV-PT2 (one command) keep the ullage in the band of the active phase step;
  closed outside those steps.
- LRV relief logic: crack (command open) at P_ullage >= crack, reseat at P_ullage <= reseat;
  a lockup command forces it closed and suspends the logic.

Faults act on targets and stroke rates (see docs/plant.md for the catalog mapping); the
out-of-catalog plant faults (NV_*) on SOV-PT1 alone, the boundary vector and the LO2 rate.
Every function is numba-compiled and also called from the SciPy reference path.
"""

from __future__ import annotations

import numpy as np
from numba import njit

from propanom_sim.twin import plant as pl

# Kernel fault modes (settings.py maps catalog classes onto these).
MODE_NONE = 0
MODE_FAIL_CLOSED = 1
MODE_FAIL_OPEN = 2
MODE_LEAK = 3
MODE_SLOW_OPEN = 4
MODE_SLOW_CLOSE = 5
MODE_CRACK = 6
MODE_LOCKUP_FAILURE = 7
MODE_RESEAT = 8

# Out-of-catalog plant faults (plant.NV_MODE; evaluation only, docs/plant.md). Window
# [novel_start, novel_end) of the kernel: NV_SOURCE_SAG ramps the source pressure at
# novel_value (Pa/s) inside it; NV_LOX_RATE multiplies the fast-fill rate by novel_value from
# novel_start until novel_value2 (the new fill end, s).
NV_NONE = 0
NV_BOTTLE_LEAK = 1
NV_ULLAGE_LEAK = 2
NV_SOURCE_SAG = 3
NV_PT1_CLOSED = 4
NV_LOX_RATE = 5

# Event kinds, in the order of EVENT_KINDS.
EV_OPEN, EV_CLOSE, EV_CRACK, EV_RESEAT, EV_LOCKUP, EV_UNLOCK = 0, 1, 2, 3, 4, 5
EVENT_KINDS: tuple[str, ...] = ("open", "close", "crack", "reseat", "lockup", "unlock")

I_LOCK = 5
I_BAND = 6
N_IST = 7
LRV = 4


@njit(cache=True)
def affects(p: np.ndarray, i: int) -> bool:
    """Whether the injected fault acts on valve ``i`` (SOV-PT1 and SOV-PT2 fail together)."""
    comp = int(p[pl.A_COMP])
    if comp < 0:
        return False
    if comp == 0:
        return i == 0
    if comp == 1:
        return i == 1
    if comp == 2:
        return i == 2 or i == 3
    return i == 4


@njit(cache=True)
def fault_mode(p: np.ndarray, i: int, t: float) -> int:
    """Fault mode acting on valve ``i`` at time ``t`` (window [start, end)), else MODE_NONE."""
    if affects(p, i) and p[pl.A_TS] <= t < p[pl.A_TE]:
        return int(p[pl.A_MODE])
    return MODE_NONE


@njit(cache=True)
def novel_active(p: np.ndarray, mode: int, t: float) -> bool:
    """Whether out-of-catalog plant fault ``mode`` acts at ``t`` (window [start, end))."""
    return int(p[pl.NV_MODE]) == mode and p[pl.NV_TS] <= t < p[pl.NV_TE]


@njit(cache=True)
def position(vs: np.ndarray, i: int, t: float) -> float:
    """Position (0..1) of valve ``i`` at time ``t`` from its ramp state."""
    x0 = vs[i, 0]
    tgt = vs[i, 2]
    d = vs[i, 3] * (t - vs[i, 1])
    if tgt >= x0:
        return min(tgt, x0 + d)
    return max(tgt, x0 - d)


@njit(cache=True)
def positions(vs: np.ndarray, t: float, out: np.ndarray) -> None:
    for i in range(pl.N_VALVES):
        out[i] = position(vs, i, t)


@njit(cache=True)
def stroke_end(vs: np.ndarray, i: int) -> float:
    """Time the valve reaches its target (inf when at rest)."""
    if vs[i, 0] == vs[i, 2]:
        return np.inf
    return vs[i, 1] + abs(vs[i, 2] - vs[i, 0]) / vs[i, 3]


@njit(cache=True)
def retarget(
    p: np.ndarray, vs: np.ndarray, ist: np.ndarray, i: int, t: float, stf, sti, cnt
) -> None:
    """Restart valve ``i``'s ramp at ``t`` toward its effective target (command or fault)."""
    x = position(vs, i, t)
    mode = fault_mode(p, i, t)
    tgt = float(ist[i])
    if mode == MODE_FAIL_CLOSED:
        tgt = 0.0
    elif mode == MODE_FAIL_OPEN:
        tgt = p[pl.A_VAL]
    if i == 2 and novel_active(p, NV_PT1_CLOSED, t):
        tgt = 0.0  # SOV-PT1 fails closed alone; SOV-PT2 follows the command
    if tgt > x:
        stroke = p[pl.OPEN0 + i]
        if mode == MODE_SLOW_OPEN:
            stroke += p[pl.A_VAL]
    else:
        stroke = p[pl.CLOSE0 + i]
        if mode == MODE_SLOW_CLOSE:
            stroke += p[pl.A_VAL]
    rate = 1.0 / stroke
    moving = x != tgt
    changed = tgt != vs[i, 2] or (moving and rate != vs[i, 3])
    vs[i, 0] = x
    vs[i, 1] = t
    vs[i, 2] = tgt
    vs[i, 3] = rate
    if moving and changed:
        n = cnt[1]
        if n < stf.shape[0]:
            stf[n, 0] = t
            stf[n, 1] = x
            stf[n, 2] = tgt
            stf[n, 3] = abs(tgt - x) / rate
            sti[n] = i
            cnt[1] = n + 1


@njit(cache=True)
def log_event(evf, evi, cnt, t: float, valve: int, kind: int, pressure_pa: float) -> None:
    n = cnt[0]
    if n < evf.shape[0]:
        evf[n, 0] = t
        evf[n, 1] = pressure_pa
        evi[n, 0] = valve
        evi[n, 1] = kind
        cnt[0] = n + 1


@njit(cache=True)
def relief_active(p: np.ndarray, ist: np.ndarray, t: float) -> bool:
    """LRV crack/reseat logic runs unless locked up (a lockup failure ignores the lockup)."""
    if ist[I_LOCK] == 0:
        return True
    return int(p[pl.A_COMP]) == 3 and int(p[pl.A_MODE]) == MODE_LOCKUP_FAILURE and t >= p[pl.A_TS]


@njit(cache=True)
def crack_reseat(p: np.ndarray, t: float):
    """LRV crack and reseat pressures (Pa) in force at ``t`` (shifted by crack/reseat faults)."""
    crack = p[pl.CRACK]
    reseat = p[pl.RESEAT]
    if int(p[pl.A_COMP]) == 3 and t >= p[pl.A_TS]:
        mode = int(p[pl.A_MODE])
        if mode == MODE_CRACK:
            crack = p[pl.A_VAL]
        elif mode == MODE_RESEAT:
            reseat = p[pl.A_VAL]
    return crack, reseat


@njit(cache=True)
def condition(k: int, t: float, pt: float, pb: float, pu: float, p, ist) -> float:
    """Switching function of command logic ``k`` (0 SOV-TOW, 1 SOV-HB, 2 SOV-PT, 3 LRV).

    Returns g (Pa): the command toggles where g crosses 0 upward; -inf when logic is inactive.
    """
    if k == 0:
        if ist[0] == 0:
            return p[pl.TOW_LO] - pt
        return pt - p[pl.TOW_HI]
    if k == 1:
        if ist[1] == 0:
            return p[pl.HB_LO] - pb
        return pb - p[pl.HB_HI]
    if k == 2:
        band = ist[I_BAND]
        if band < 0:
            return -np.inf
        lo = p[pl.BAND0 + 2 * band]
        hi = p[pl.BAND0 + 2 * band + 1]
        if ist[2] == 0:
            return lo - pu
        return pu - hi
    if not relief_active(p, ist, t):
        return -np.inf
    crack, reseat = crack_reseat(p, t)
    if ist[LRV] == 0:
        return pu - crack
    return reseat - pu


@njit(cache=True)
def toggle(k: int, t: float, pt: float, pb: float, pu: float, p, vs, ist, evf, evi, stf, sti, cnt):
    """Flip the command driven by logic ``k``, log the event and restart the valve ramps."""
    if k == 0 or k == 1:
        ist[k] = 1 - ist[k]
        log_event(evf, evi, cnt, t, k, EV_OPEN if ist[k] else EV_CLOSE, pt if k == 0 else pb)
        retarget(p, vs, ist, k, t, stf, sti, cnt)
    elif k == 2:
        new = 1 - ist[2]
        for i in (2, 3):
            ist[i] = new
            log_event(evf, evi, cnt, t, i, EV_OPEN if new else EV_CLOSE, pu)
            retarget(p, vs, ist, i, t, stf, sti, cnt)
    else:
        ist[LRV] = 1 - ist[LRV]
        log_event(evf, evi, cnt, t, LRV, EV_CRACK if ist[LRV] else EV_RESEAT, pu)
        retarget(p, vs, ist, LRV, t, stf, sti, cnt)


@njit(cache=True)
def apply_logic(t, y, p, vs, ist, evf, evi, stf, sti, cnt, forced: int) -> None:
    """Toggle every command whose switching condition holds at (t, y); ``forced`` toggles
    logic ``forced`` regardless (used where a root finder lands just short of g = 0)."""
    pt, pb, pu = pl.pressures(y, p)
    for _ in range(8):
        changed = False
        for k in range(4):
            g = condition(k, t, pt, pb, pu, p, ist)
            if k == forced or g >= 0.0:
                toggle(k, t, pt, pb, pu, p, vs, ist, evf, evi, stf, sti, cnt)
                changed = True
                forced = -1
        if not changed:
            break


@njit(cache=True)
def scheduled_lock_band(p: np.ndarray, t: float):
    """Scheduled LRV lockup flag and active SOV-PT band index at ``t``."""
    if p[pl.T_LOCK1] <= t < p[pl.T_UNLOCK1]:
        return 1, 0
    if t >= p[pl.T_LOCK2]:
        if t < p[pl.T_PL2]:
            return 1, 1
        if t < p[pl.T_PL3]:
            return 1, 2
        return 1, 3
    return 0, -1


@njit(cache=True)
def on_schedule(t, y, p, vs, ist, evf, evi, stf, sti, cnt) -> None:
    """Apply the phase schedule and fault windows at a breakpoint ``t``, then the logic."""
    lock, band = scheduled_lock_band(p, t)
    _, _, pu = pl.pressures(y, p)
    if band != ist[I_BAND]:
        ist[I_BAND] = band
        if band < 0 and ist[2] == 1:
            for i in (2, 3):
                ist[i] = 0
                log_event(evf, evi, cnt, t, i, EV_CLOSE, pu)
    if lock != ist[I_LOCK]:
        ist[I_LOCK] = lock
        log_event(evf, evi, cnt, t, LRV, EV_LOCKUP if lock else EV_UNLOCK, pu)
    if not relief_active(p, ist, t):
        ist[LRV] = 0
    for i in range(pl.N_VALVES):
        retarget(p, vs, ist, i, t, stf, sti, cnt)
    apply_logic(t, y, p, vs, ist, evf, evi, stf, sti, cnt, -1)


@njit(cache=True)
def lox_rate(p: np.ndarray, t: float) -> float:
    """LO2 volumetric loading rate (m^3/s) at ``t``: slow fill, fast fill, then replenish."""
    if t < p[pl.T_SLOW_END]:
        return p[pl.Q_SLOW]
    if int(p[pl.NV_MODE]) == NV_LOX_RATE and t >= p[pl.NV_TS]:
        # Off-nominal loading: the fast fill runs at novel_value x its rate until novel_value2.
        if t < p[pl.NV_VAL2]:
            return p[pl.Q_FAST] * p[pl.NV_VAL]
        return 0.0
    if t < p[pl.T_FILL_END]:
        return p[pl.Q_FAST]
    return 0.0


@njit(cache=True)
def leak_areas(p: np.ndarray, t: float, out: np.ndarray) -> None:
    """The boundary vector at ``t`` (plant.N_LEAK layout): internal-leak CdA (m^2) per valve
    (leak fraction times the valve's CdA), external-leak CdA of the Bottle and the ullage
    (m^2) and the source pressure rate (Pa/s) of the out-of-catalog plant faults."""
    for i in range(pl.N_VALVES):
        if fault_mode(p, i, t) == MODE_LEAK:
            out[i] = p[pl.A_VAL] * p[pl.CDA0 + i]
        else:
            out[i] = 0.0
    out[pl.XL_BOTTLE] = p[pl.NV_VAL] if novel_active(p, NV_BOTTLE_LEAK, t) else 0.0
    out[pl.XL_ULLAGE] = p[pl.NV_VAL] if novel_active(p, NV_ULLAGE_LEAK, t) else 0.0
    out[pl.SRC_RATE] = p[pl.NV_VAL] if novel_active(p, NV_SOURCE_SAG, t) else 0.0


def static_breakpoints(p: np.ndarray) -> np.ndarray:
    """Sorted times (s) where the schedule, the loading rate or a fault window changes."""
    times = [
        p[pl.T_SLOW_END],
        p[pl.T_FILL_END],
        p[pl.T_LOCK1],
        p[pl.T_UNLOCK1],
        p[pl.T_LOCK2],
        p[pl.T_PL2],
        p[pl.T_PL3],
    ]
    if p[pl.A_COMP] >= 0:
        times += [p[pl.A_TS], p[pl.A_TE]]
    if p[pl.NV_MODE] > 0:
        times += [p[pl.NV_TS], p[pl.NV_TE]]
        if int(p[pl.NV_MODE]) == NV_LOX_RATE:
            times.append(p[pl.NV_VAL2])
    arr = np.array([x for x in times if 0.0 < x < p[pl.T_END]], dtype=np.float64)
    return np.unique(arr)
