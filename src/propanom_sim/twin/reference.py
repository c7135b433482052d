"""Accuracy oracle: the same plant equations and valve logic integrated by SciPy's solve_ivp.

The right-hand side (plant.rhs), the switching functions and the discrete logic (valves.py)
are the very functions the fixed-step kernel uses; only the integration differs: adaptive
DOP853 at rtol 1e-9 between breakpoints, with solve_ivp's terminal events locating every
command switch. It is slow (seconds per trial) and exists to check the fast path.
"""

from __future__ import annotations

import numpy as np
from scipy.integrate import solve_ivp

from propanom_sim import catalog
from propanom_sim.twin import integrator
from propanom_sim.twin import plant as pl
from propanom_sim.twin import valves as vl
from propanom_sim.twin.kernel import allocate_raw

RTOL = 1.0e-9
#: Absolute tolerance floor per state: kg, J, K, m^3 (and their running integrals).
_ATOL_FLOOR = np.array(
    [1e-9, 1e-3, 1e-9, 1e-3, 1e-9, 1e-3, 1e-7, 1e-7, 1e-7, 1e-9, 1e-9, 1e-9, *[1e-3] * 6]
)
#: ... and of the mass and enthalpy leaked to ambient and the source pressure (Pa).
_ATOL_FLOOR = np.concatenate([_ATOL_FLOOR, [1e-9, 1e-3, 1e-3]])


def run_reference(p: np.ndarray, rtol: float = RTOL):
    """Integrate one trial with solve_ivp; returns (RawRun, n_events, n_strokes)."""
    raw = allocate_raw(max_events=integrator.MAX_EVENTS)
    pl.initial_state(p, raw.y0)
    grid = catalog.sample_times()
    bps = vl.static_breakpoints(p)
    n_out = grid.shape[0]
    t_end = float(grid[-1])
    atol = np.maximum(rtol * np.abs(raw.y0), _ATOL_FLOOR)

    vs = np.zeros((pl.N_VALVES, 4))
    vs[:, 3] = 1.0
    ist = np.zeros(vl.N_IST, dtype=np.int64)
    ist[vl.I_BAND] = -1
    cnt = np.zeros(2, dtype=np.int64)
    logs = (raw.evf, raw.evi, raw.stf, raw.sti, cnt)
    x = np.empty(pl.N_VALVES)
    flow = np.empty(pl.N_VALVES)
    dydt = np.empty(pl.N_STATE)
    leak = np.zeros(pl.N_LEAK)

    y = raw.y0.copy()
    t = 0.0
    vl.on_schedule(t, y, p, vs, ist, *logs)
    vl.leak_areas(p, t, leak)
    q = vl.lox_rate(p, t)
    integrator.record(
        0,
        t,
        y,
        p,
        vs,
        ist,
        leak,
        q,
        raw.sensors,
        raw.position,
        raw.command,
        raw.lock,
        raw.flow,
        x,
        dydt,
        flow,
    )
    k_out = 1
    ib = int(np.searchsorted(bps, t, side="right"))

    while t < t_end:
        t_stop = t_end
        if ib < bps.shape[0]:
            t_stop = min(t_stop, float(bps[ib]))
        for v in range(pl.N_VALVES):
            te = vl.stroke_end(vs, v)
            if t < te < t_stop:
                t_stop = float(te)
        tm = 0.5 * (t + t_stop)
        q = vl.lox_rate(p, tm)
        vl.leak_areas(p, tm, leak)

        def fun(tt, yy, q=q):
            vl.positions(vs, tt, x)
            pl.rhs(yy, p, x, leak, q, dydt, flow)
            return dydt.copy()

        active = []
        events = []
        pt, pb, pu = pl.pressures(y, p)
        for k in range(4):
            if vl.condition(k, t, pt, pb, pu, p, ist) == -np.inf:
                continue

            def ev(tt, yy, k=k):
                a, b, c = pl.pressures(np.ascontiguousarray(yy), p)
                return vl.condition(k, tt, a, b, c, p, ist)

            ev.terminal = True
            ev.direction = 1.0
            active.append(k)
            events.append(ev)

        sol = solve_ivp(
            fun,
            (t, t_stop),
            y,
            method="DOP853",
            rtol=rtol,
            atol=atol,
            events=events or None,
            dense_output=True,
        )
        if not sol.success:
            raise RuntimeError(f"reference integration failed at t={t}: {sol.message}")
        t_seg = float(sol.t[-1])
        fired = -1
        if sol.status == 1:
            best = np.inf
            for j, k in enumerate(active):
                if sol.t_events[j].size and sol.t_events[j][0] < best:
                    best = float(sol.t_events[j][0])
                    fired = k
            t_seg = best
        while k_out < n_out and grid[k_out] <= t_seg:
            if fired >= 0 and grid[k_out] == t_seg:
                break
            ys = np.ascontiguousarray(sol.sol(grid[k_out]))
            vl.leak_areas(p, grid[k_out], leak)
            integrator.record(
                k_out,
                float(grid[k_out]),
                ys,
                p,
                vs,
                ist,
                leak,
                vl.lox_rate(p, grid[k_out]),
                raw.sensors,
                raw.position,
                raw.command,
                raw.lock,
                raw.flow,
                x,
                dydt,
                flow,
            )
            vl.leak_areas(p, tm, leak)
            k_out += 1
        if fired >= 0:
            t = t_seg
            y = np.ascontiguousarray(sol.sol(t))
            vl.apply_logic(t, y, p, vs, ist, *logs, fired)
        else:
            t = t_stop
            y = np.ascontiguousarray(sol.y[:, -1])
            while ib < bps.shape[0] and bps[ib] <= t:
                vl.on_schedule(t, y, p, vs, ist, *logs)
                ib += 1
        if k_out < n_out and grid[k_out] == t and fired >= 0:
            vl.leak_areas(p, t, leak)
            integrator.record(
                k_out,
                t,
                y,
                p,
                vs,
                ist,
                leak,
                vl.lox_rate(p, t),
                raw.sensors,
                raw.position,
                raw.command,
                raw.lock,
                raw.flow,
                x,
                dydt,
                flow,
            )
            k_out += 1
    raw.y_end[:] = y
    return raw, int(cnt[0]), int(cnt[1])
