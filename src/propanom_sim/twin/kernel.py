"""The twin's kernel interface: settings in, the raw run out.

:func:`build_params` lays a trial's settings out as the compiled kernel's parameter vector
(``plant.PARAM_NAMES``), :func:`run_numba` runs the fixed-step kernel (``integrator``) on it
into a :class:`RawRun`, and :func:`fault_free_events` runs the plant of a trial without its
fault: what ``sampling`` places anomaly start times with. ``simulate`` packages a raw run as a
:class:`~propanom_sim.twin.simulate.Trial`; ``reference`` fills the same :class:`RawRun` by SciPy.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from propanom_sim import catalog
from propanom_sim.catalog import Component, FailureMode, NovelMode
from propanom_sim.twin import helium as he
from propanom_sim.twin import integrator
from propanom_sim.twin import plant as pl
from propanom_sim.twin import plant_design as pd
from propanom_sim.twin import valves as vl
from propanom_sim.twin.design import run_stroke_times
from propanom_sim.twin.settings import MODE_PARAMETER, TrialSettings

_COMPONENT_CODE = {Component.SOV_TOW: 0, Component.SOV_HB: 1, Component.SOV_PT: 2, Component.LRV: 3}
_MODE_CODE = {
    FailureMode.FAIL_CLOSED: vl.MODE_FAIL_CLOSED,
    FailureMode.FAIL_OPEN: vl.MODE_FAIL_OPEN,
    FailureMode.INTERNAL_LEAKAGE: vl.MODE_LEAK,
    FailureMode.SLOW_OPENING: vl.MODE_SLOW_OPEN,
    FailureMode.SLOW_CLOSING: vl.MODE_SLOW_CLOSE,
    FailureMode.HIGH_CRACK: vl.MODE_CRACK,
    FailureMode.LOW_CRACK: vl.MODE_CRACK,
    FailureMode.LOCKUP_FAILURE: vl.MODE_LOCKUP_FAILURE,
    FailureMode.HIGH_RESEAT: vl.MODE_RESEAT,
    FailureMode.LOW_RESEAT: vl.MODE_RESEAT,
}


def build_params(settings: TrialSettings, fault: bool = True) -> np.ndarray:
    """The kernel's parameter vector (plant.PARAM_NAMES layout) for ``settings``.

    ``fault=False`` leaves the anomaly out (the fault-free twin of the same dispersions).
    The plant is ``settings.design``, its valves stroking at this run's draw of their scatter
    (:func:`~propanom_sim.twin.design.run_stroke_times`).
    """
    s = settings
    design = s.design
    p = np.zeros(pl.N_PARAMS)
    vals = {
        "source_pressure_pa": s.source_pressure_pa,
        "source_temperature_k": s.source_temperature_k,
        "ambient_temperature_k": s.ambient_temperature_k,
        "ambient_pressure_pa": pd.AMBIENT_PRESSURE_PA,
        "tower_volume_m3": pd.TOWER_VOLUME_M3,
        "bottle_volume_m3": pd.BOTTLE_VOLUME_M3,
        "tank_volume_m3": pd.TANK_VOLUME_M3,
        "tank_diameter_m": pd.TANK_DIAMETER_M,
        "tank_height_m": pd.TANK_HEIGHT_M,
        "tower_area_m2": pd.TOWER_AREA_M2,
        "tower_length_m": pd.TOWER_LENGTH_M,
        "bottle_area_m2": pd.BOTTLE_AREA_M2,
        "bottle_length_m": pd.BOTTLE_LENGTH_M,
        "tower_wall_heat_capacity_j_k": pd.TOWER_WALL_HEAT_CAPACITY_J_K,
        "bottle_wall_heat_capacity_j_k": pd.BOTTLE_WALL_HEAT_CAPACITY_J_K,
        "tank_wall_heat_capacity_j_k": pd.TANK_WALL_HEAT_CAPACITY_J_K,
        "tower_external_ua_w_k": design.tower_external_ua_w_k,
        "bottle_external_ua_w_k": design.bottle_external_ua_w_k,
        "tank_external_ua_w_k": design.tank_external_ua_w_k,
        "tank_wall_to_liquid_ua_w_k": design.tank_wall_to_liquid_ua_w_k,
        "lox_temperature_k": pd.LOX_TEMPERATURE_K,
        "tower_band_low_pa": s.tower_band_low_pa,
        "tower_band_high_pa": s.tower_band_high_pa,
        "bottle_band_low_pa": s.bottle_band_low_pa,
        "bottle_band_high_pa": s.bottle_band_high_pa,
        "lrv_crack_pa": s.lrv_crack_pa,
        "lrv_reseat_pa": s.lrv_reseat_pa,
        "valve_test_band_low_pa": s.valve_test_band_low_pa,
        "valve_test_band_high_pa": s.valve_test_band_high_pa,
        "prelaunch1_band_low_pa": s.prelaunch1_band_low_pa,
        "prelaunch1_band_high_pa": s.prelaunch1_band_high_pa,
        "prelaunch2_band_low_pa": s.prelaunch2_band_low_pa,
        "prelaunch2_band_high_pa": s.prelaunch2_band_high_pa,
        "prelaunch3_band_low_pa": s.prelaunch3_band_low_pa,
        "prelaunch3_band_high_pa": s.prelaunch3_band_high_pa,
        "t_lockup_valve_test_s": pd.T_LOCKUP_VALVE_TEST_S,
        "t_unlock_s": pd.T_UNLOCK_S,
        "t_lockup_prelaunch_s": pd.T_LOCKUP_PRELAUNCH_S,
        "t_prelaunch_step2_s": pd.T_PRELAUNCH_STEP2_S,
        "t_prelaunch_step3_s": pd.T_PRELAUNCH_STEP3_S,
        "lox_initial_volume_m3": s.lox_initial_volume_m3,
        "lox_slow_fill_rate_m3s": s.lox_slow_fill_rate_m3s,
        "lox_slow_fill_end_s": s.lox_slow_fill_end_s,
        "lox_fill_rate_m3s": s.lox_fill_rate_m3s,
        "lox_fill_end_s": s.lox_fill_end_s,
        "tower_pressure0_pa": s.tower_pressure0_pa,
        "tower_temperature0_k": s.tower_temperature0_k,
        "bottle_pressure0_pa": s.bottle_pressure0_pa,
        "bottle_temperature0_k": s.bottle_temperature0_k,
        "ullage_pressure0_pa": s.ullage_pressure0_pa,
        "ullage_temperature0_k": s.ullage_temperature0_k,
        "tower_wall_temperature0_k": s.tower_wall_temperature0_k,
        "bottle_wall_temperature0_k": s.bottle_wall_temperature0_k,
        "tank_wall_temperature0_k": s.tank_wall_temperature0_k,
        "anomaly_component": -1.0,
        "anomaly_mode": 0.0,
        "anomaly_start_s": math.inf,
        "anomaly_end_s": math.inf,
        "anomaly_value": 0.0,
        "novel_mode": float(vl.NV_NONE),
        "novel_start_s": math.inf,
        "novel_end_s": math.inf,
        "novel_value": 0.0,
        "novel_value2": 0.0,
        "max_step_s": catalog.SAMPLE_PERIOD / pd.STEPS_PER_SAMPLE,
        "t_end_s": catalog.DURATION,
    }
    novel = s.novel
    if fault and novel is not None and novel.kind == catalog.NovelKind.PLANT:
        vals.update(_novel_plant_params(s, NovelMode(novel.mode)))
    cls = s.anomaly if novel is None else None
    if fault and cls is not None and cls.component is not None:
        vals["anomaly_component"] = float(_COMPONENT_CODE[cls.component])
        vals["anomaly_mode"] = float(_MODE_CODE[cls.mode])
        vals["anomaly_start_s"] = s.anomaly_start_s
        # A fault lasting to the end of the run stays on through the last sample.
        vals["anomaly_end_s"] = s.anomaly_end_s if s.anomaly_end_s < catalog.DURATION else math.inf
        name = MODE_PARAMETER[cls.mode]
        vals["anomaly_value"] = getattr(s, name) if name else 0.0
    t_open, t_close = run_stroke_times(design, s.seed)
    for i, valve in enumerate(catalog.VALVES):
        key = catalog.valve_key(valve)
        vals[f"cda_{key}_m2"] = design.valve_cda_m2[i]
        vals[f"open_time_{key}_s"] = float(t_open[i])
        vals[f"close_time_{key}_s"] = float(t_close[i])
    rho_src = he.density(s.source_pressure_pa, s.source_temperature_k)
    vals["source_density_kg_m3"] = rho_src
    vals["source_enthalpy_j_kg"] = he.enthalpy(rho_src, s.source_temperature_k)
    for name, value in vals.items():
        p[pl.PARAM_INDEX[name]] = value
    return p


_NOVEL_CODE = {
    NovelMode.BOTTLE_LEAK: vl.NV_BOTTLE_LEAK,
    NovelMode.ULLAGE_LEAK: vl.NV_ULLAGE_LEAK,
    NovelMode.SOURCE_SAG: vl.NV_SOURCE_SAG,
    NovelMode.PT1_FAIL_CLOSED: vl.NV_PT1_CLOSED,
    NovelMode.LOX_SLOW: vl.NV_LOX_RATE,
    NovelMode.LOX_FAST: vl.NV_LOX_RATE,
}


def _novel_plant_params(s: TrialSettings, mode: NovelMode) -> dict[str, float]:
    """Kernel parameters (plant.NV_*) of an out-of-catalog plant fault."""
    out = {
        "novel_mode": float(_NOVEL_CODE[mode]),
        "novel_start_s": s.anomaly_start_s,
        "novel_end_s": math.inf,
        "novel_value": 0.0,
        "novel_value2": 0.0,
    }
    if mode in (NovelMode.BOTTLE_LEAK, NovelMode.ULLAGE_LEAK):
        out["novel_value"] = s.external_leak_cda_m2
    elif mode is NovelMode.SOURCE_SAG:
        # The source pressure falls linearly by source_sag_pa over the ramp, then holds.
        out["novel_end_s"] = s.anomaly_start_s + s.source_sag_ramp_s
        out["novel_value"] = -s.source_sag_pa / s.source_sag_ramp_s
    elif mode in (NovelMode.LOX_SLOW, NovelMode.LOX_FAST):
        # From the start the fast fill runs at factor x its rate until the target level, or
        # until the loading phase ends (1100 s) if it is too slow to get there.
        v_target = (1.0 - s.lox_final_ullage_fraction) * pd.TANK_VOLUME_M3
        v_start = (
            s.lox_initial_volume_m3
            + s.lox_slow_fill_rate_m3s * s.lox_slow_fill_end_s
            + s.lox_fill_rate_m3s * (s.anomaly_start_s - s.lox_slow_fill_end_s)
        )
        rate = s.lox_fill_rate_m3s * s.lox_rate_factor
        out["novel_value"] = s.lox_rate_factor
        out["novel_value2"] = min(
            s.anomaly_start_s + (v_target - v_start) / rate, catalog.PHASES[0][2]
        )
    return out


@dataclass
class RawRun:
    """Kernel outputs before packaging (noise-free)."""

    sensors: np.ndarray
    position: np.ndarray
    command: np.ndarray
    lock: np.ndarray
    flow: np.ndarray
    evf: np.ndarray
    evi: np.ndarray
    stf: np.ndarray
    sti: np.ndarray
    y0: np.ndarray
    y_end: np.ndarray
    steps: tuple[int, int] = (0, 0)


def allocate_raw(n: int = catalog.N_SAMPLES, max_events: int = 4000) -> RawRun:
    return RawRun(
        sensors=np.zeros((n, len(catalog.CHANNELS))),
        position=np.zeros((n, pl.N_VALVES)),
        command=np.zeros((n, pl.N_VALVES), dtype=np.int64),
        lock=np.zeros(n, dtype=np.int64),
        flow=np.zeros((n, pl.N_VALVES)),
        evf=np.zeros((max_events, 2)),
        evi=np.zeros((max_events, 2), dtype=np.int64),
        stf=np.zeros((max_events, 4)),
        sti=np.zeros(max_events, dtype=np.int64),
        y0=np.zeros(pl.N_STATE),
        y_end=np.zeros(pl.N_STATE),
    )


def run_numba(p: np.ndarray) -> tuple[RawRun, int, int]:
    """Run the compiled fixed-step kernel on parameter vector ``p``."""
    raw = allocate_raw(max_events=integrator.MAX_EVENTS)
    pl.initial_state(p, raw.y0)
    cnt = np.zeros(4, dtype=np.int64)
    raw.y_end[:] = integrator.run(
        p,
        catalog.sample_times(),
        vl.static_breakpoints(p),
        raw.y0,
        raw.sensors,
        raw.position,
        raw.command,
        raw.lock,
        raw.flow,
        raw.evf,
        raw.evi,
        raw.stf,
        raw.sti,
        cnt,
    )
    raw.steps = (int(cnt[2]), int(cnt[3]))
    return raw, int(cnt[0]), int(cnt[1])


def decode_events(raw: RawRun, n_ev: int) -> list[tuple[float, str, str]]:
    """The first ``n_ev`` logged events of ``raw`` as (time_s, valve, kind)."""
    return [
        (float(raw.evf[i, 0]), catalog.VALVES[raw.evi[i, 0]], vl.EVENT_KINDS[raw.evi[i, 1]])
        for i in range(n_ev)
    ]


def fault_free_events(settings: TrialSettings) -> list[tuple[float, str, str]]:
    """Event list of ``settings``' plant without its fault (used to place start times)."""
    raw, n_ev, _ = run_numba(build_params(settings, fault=False))
    return decode_events(raw, n_ev)
