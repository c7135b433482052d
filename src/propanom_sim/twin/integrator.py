"""Fixed-step RK4 integrator of the hybrid plant, with exact event localisation (numba).

Steps never straddle a discontinuity: each step ends at the earliest of t + max_step, the next
output sample, the next schedule/fault breakpoint and the end of any valve stroke (positions
are piecewise linear in time, so they are exact inside a step). After each step the command
logic's switching functions are checked; where one crossed zero the step is redone with a
shorter length found by the Illinois (regula falsi) method until the crossing is bracketed to
1e-7 s, the command is toggled there and integration restarts. So valve events are not
smeared by the step size, and the run is bit-for-bit deterministic.
"""

from __future__ import annotations

import numpy as np
from numba import njit

from propanom_sim.twin import plant as pl
from propanom_sim.twin import valves as vl

#: Capacity of the event and stroke logs (a nominal run has a few hundred).
MAX_EVENTS = 4000
#: Bracket width (s) at which an event crossing counts as located.
EVENT_TOL_S = 1.0e-7


@njit(cache=True)
def rk4_step(t, y, h, p, vs, leak, q, out, k1, k2, k3, k4, tmp, x, flow) -> None:
    """One classical RK4 step of length ``h`` from (t, y) into ``out``."""
    n = y.shape[0]
    vl.positions(vs, t, x)
    pl.rhs(y, p, x, leak, q, k1, flow)
    for j in range(n):
        tmp[j] = y[j] + 0.5 * h * k1[j]
    vl.positions(vs, t + 0.5 * h, x)
    pl.rhs(tmp, p, x, leak, q, k2, flow)
    for j in range(n):
        tmp[j] = y[j] + 0.5 * h * k2[j]
    pl.rhs(tmp, p, x, leak, q, k3, flow)
    for j in range(n):
        tmp[j] = y[j] + h * k3[j]
    vl.positions(vs, t + h, x)
    pl.rhs(tmp, p, x, leak, q, k4, flow)
    for j in range(n):
        out[j] = y[j] + h / 6.0 * (k1[j] + 2.0 * k2[j] + 2.0 * k3[j] + k4[j])


@njit(cache=True)
def record(i, t, y, p, vs, ist, leak, q, sens, pos, cmd, lock, flow_out, x, dydt, flow) -> None:
    """Store output sample ``i`` (noise-free sensors, valve positions, commands, flows)."""
    pl.sensors(y, p, sens[i])
    vl.positions(vs, t, x)
    pl.rhs(y, p, x, leak, q, dydt, flow)
    for v in range(pl.N_VALVES):
        pos[i, v] = x[v]
        cmd[i, v] = ist[v]
        flow_out[i, v] = flow[v]
    lock[i] = ist[vl.I_LOCK]


@njit(cache=True)
def _switching(t, y, p, ist, g) -> None:
    pt, pb, pu = pl.pressures(y, p)
    for k in range(4):
        g[k] = vl.condition(k, t, pt, pb, pu, p, ist)


@njit(cache=True)
def run(p, grid, bps, y0, sens, pos, cmd, lock, flow_out, evf, evi, stf, sti, cnt) -> np.ndarray:
    """Integrate one trial; fills the output arrays and logs, returns the final state.

    ``grid``: output sample times (s); ``bps``: sorted schedule/fault breakpoints (s);
    ``y0``: initial state; ``cnt`` = [events, strokes, RK4 steps, event-location steps].
    """
    n = y0.shape[0]
    y = y0.copy()
    y1 = np.empty(n)
    ys = np.empty(n)
    yb = np.empty(n)
    k1 = np.empty(n)
    k2 = np.empty(n)
    k3 = np.empty(n)
    k4 = np.empty(n)
    tmp = np.empty(n)
    x = np.empty(pl.N_VALVES)
    flow = np.empty(pl.N_VALVES)
    leak = np.zeros(pl.N_LEAK)
    g0 = np.empty(4)
    g1 = np.empty(4)
    vs = np.zeros((pl.N_VALVES, 4))
    vs[:, 3] = 1.0
    ist = np.zeros(vl.N_IST, dtype=np.int64)
    ist[vl.I_BAND] = -1
    cnt[:] = 0
    h_max = p[pl.H_MAX]
    n_out = grid.shape[0]
    nb = bps.shape[0]

    t = 0.0
    vl.on_schedule(t, y, p, vs, ist, evf, evi, stf, sti, cnt)
    q = vl.lox_rate(p, t)
    vl.leak_areas(p, t, leak)
    record(0, t, y, p, vs, ist, leak, q, sens, pos, cmd, lock, flow_out, x, k1, flow)
    k_out = 1
    ib = 0
    while ib < nb and bps[ib] <= t:
        ib += 1

    while k_out < n_out:
        t_stop = min(t + h_max, grid[k_out])
        if ib < nb and bps[ib] < t_stop:
            t_stop = bps[ib]
        for v in range(pl.N_VALVES):
            te = vl.stroke_end(vs, v)
            if t < te < t_stop:
                t_stop = te
        h = t_stop - t
        tm = t + 0.5 * h
        q = vl.lox_rate(p, tm)
        vl.leak_areas(p, tm, leak)
        rk4_step(t, y, h, p, vs, leak, q, y1, k1, k2, k3, k4, tmp, x, flow)
        cnt[2] += 1

        _switching(t, y, p, ist, g0)
        _switching(t_stop, y1, p, ist, g1)
        kev = -1
        s_best = h
        for k in range(4):
            if g1[k] >= 0.0 and g0[k] < 0.0:
                s_lin = h * (-g0[k]) / (g1[k] - g0[k])
                if kev < 0 or s_lin < s_best:
                    kev = k
                    s_best = s_lin
        if kev >= 0:
            # Illinois root finding on the step length: g(step(y, s)) = 0.
            a = 0.0
            ga = g0[kev]
            b = h
            gb = g1[kev]
            yb[:] = y1
            side = 0
            for _ in range(60):
                if b - a <= EVENT_TOL_S:
                    break
                s = b - gb * (b - a) / (gb - ga)
                if not (a < s < b):
                    s = 0.5 * (a + b)
                rk4_step(t, y, s, p, vs, leak, q, ys, k1, k2, k3, k4, tmp, x, flow)
                cnt[3] += 1
                _switching(t + s, ys, p, ist, g1)
                gs = g1[kev]
                if gs >= 0.0:
                    b = s
                    gb = gs
                    yb[:] = ys
                    if side == 1:
                        ga *= 0.5
                    side = 1
                else:
                    a = s
                    ga = gs
                    if side == -1:
                        gb *= 0.5
                    side = -1
            if b < h:
                t_new = t + b
                if t_new >= t_stop:
                    t_new = t_stop
                t = t_new
                y[:] = yb
            else:
                t = t_stop
                y[:] = y1
            vl.apply_logic(t, y, p, vs, ist, evf, evi, stf, sti, cnt, -1)
        else:
            t = t_stop
            y[:] = y1
        while ib < nb and bps[ib] <= t:
            vl.on_schedule(t, y, p, vs, ist, evf, evi, stf, sti, cnt)
            ib += 1
        if t == grid[k_out]:
            q = vl.lox_rate(p, t)
            vl.leak_areas(p, t, leak)
            record(k_out, t, y, p, vs, ist, leak, q, sens, pos, cmd, lock, flow_out, x, k1, flow)
            k_out += 1
    return y
