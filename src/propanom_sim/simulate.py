"""``simulate(settings)``: run one trial of the twin and package its telemetry and truth."""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from propanom_sim import catalog
from propanom_sim import helium as he
from propanom_sim import plant as pl
from propanom_sim import plant_design as pd
from propanom_sim import valves as vl
from propanom_sim.catalog import Component, FailureMode, NovelMode
from propanom_sim.settings import TrialSettings

#: 1-sigma transducer noise per channel (catalog.CHANNELS order, SI units): 0.02 % of a
#: 50 MPa range for Tower and Bottle, 0.03 % of 700 kPa for the ullage, 0.2 K for the
#: temperatures, 2 mm for the LO2 level probe (defined in plant_design).
SENSOR_NOISE_SIGMA: tuple[float, ...] = pd.SENSOR_NOISE_SIGMA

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
_MODE_VALUE = {
    FailureMode.FAIL_OPEN: "fail_open_fraction",
    FailureMode.INTERNAL_LEAKAGE: "leak_area_fraction",
    FailureMode.SLOW_OPENING: "slow_opening_delay_s",
    FailureMode.SLOW_CLOSING: "slow_closing_delay_s",
    FailureMode.HIGH_CRACK: "lrv_anomalous_crack_pa",
    FailureMode.LOW_CRACK: "lrv_anomalous_crack_pa",
    FailureMode.HIGH_RESEAT: "lrv_anomalous_reseat_pa",
    FailureMode.LOW_RESEAT: "lrv_anomalous_reseat_pa",
}


@dataclass(frozen=True)
class Trial:
    """One simulated trial on the 2721-sample grid (SI units).

    ``anomaly_start``/``anomaly_end`` are NaN for nominal trials. ``events``: exact
    (time_s, valve, kind) of every valve command, LRV crack/reseat and lockup/unlock, with
    ``event_pressure`` the pressure (Pa) the logic acted on. ``strokes``: (start_s, valve,
    from, to, duration_s) of every valve movement. ``valve_flow``: mass flow (kg/s) through
    each valve (leaks included). ``audit``: mass and energy bookkeeping of the run.
    """

    settings: TrialSettings
    time: np.ndarray
    sensors: np.ndarray
    sensors_true: np.ndarray
    valve_position: np.ndarray
    valve_command: np.ndarray
    lrv_lockup: np.ndarray
    valve_flow: np.ndarray
    labels: np.ndarray
    class_id: int
    anomaly_start: float
    anomaly_end: float
    events: list[tuple[float, str, str]]
    event_pressure: np.ndarray
    strokes: list[tuple[float, str, float, float, float]]
    audit: dict[str, float] = field(repr=False)
    method: str = "numba"


def build_params(settings: TrialSettings, fault: bool = True) -> np.ndarray:
    """The kernel's parameter vector (plant.PARAM_NAMES layout) for ``settings``.

    ``fault=False`` leaves the anomaly out (the fault-free twin of the same dispersions).
    """
    s = settings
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
        "tower_external_ua_w_k": pd.TOWER_EXTERNAL_UA_W_K,
        "bottle_external_ua_w_k": pd.BOTTLE_EXTERNAL_UA_W_K,
        "tank_external_ua_w_k": pd.TANK_EXTERNAL_UA_W_K,
        "tank_wall_to_liquid_ua_w_k": pd.TANK_WALL_TO_LIQUID_UA_W_K,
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
    if fault and novel is not None and novel.channel is None:
        vals.update(_novel_plant_params(s, NovelMode(novel.mode)))
    cls = s.anomaly if novel is None else None
    if fault and cls is not None and cls.component is not None:
        vals["anomaly_component"] = float(_COMPONENT_CODE[cls.component])
        vals["anomaly_mode"] = float(_MODE_CODE[cls.mode])
        vals["anomaly_start_s"] = s.anomaly_start_s
        # A fault lasting to the end of the run stays on through the last sample.
        vals["anomaly_end_s"] = s.anomaly_end_s if s.anomaly_end_s < catalog.DURATION else math.inf
        name = _MODE_VALUE.get(cls.mode)
        vals["anomaly_value"] = getattr(s, name) if name else 0.0
    for i, valve in enumerate(catalog.VALVES):
        key = valve.lower().replace("-", "_")
        vals[f"cda_{key}_m2"] = pd.VALVE_CDA_M2[i]
        vals[f"open_time_{key}_s"] = pd.VALVE_OPEN_TIME_S[i]
        vals[f"close_time_{key}_s"] = pd.VALVE_CLOSE_TIME_S[i]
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


def apply_sensor_fault(
    sensors: np.ndarray, time: np.ndarray, settings: TrialSettings
) -> np.ndarray:
    """The measured ``sensors`` with an out-of-catalog sensor fault applied (in place).

    Acts on the fault's channel in its window [anomaly_start, anomaly_end] only (the samples
    its labels cover); the plant, and so ``sensors_true``, is untouched.
    """
    f = settings.novel
    if f is None or f.channel is None:
        return sensors
    c = catalog.CHANNELS.index(f.channel)
    start = float(settings.anomaly_start_s)
    mask = (time >= start) & (time <= float(settings.anomaly_end_s))
    if not mask.any():
        return sensors
    mode = NovelMode(f.mode)
    if mode is NovelMode.BIAS:
        sensors[mask, c] += settings.sensor_bias
    elif mode is NovelMode.DRIFT:
        sensors[mask, c] += settings.sensor_drift_rate_per_s * (time[mask] - start)
    elif mode is NovelMode.STUCK:
        # The transducer output freezes at its last reading before the fault.
        k0 = int(np.argmax(mask))
        sensors[mask, c] = sensors[max(k0 - 1, 0), c]
    elif mode is NovelMode.NOISE_BURST:
        rng = np.random.default_rng(np.random.SeedSequence([settings.noise_seed, 3, f.id]))
        sensors[mask, c] += rng.standard_normal(int(mask.sum())) * settings.sensor_noise_sigma
    elif mode is NovelMode.DROPOUT:
        sensors[mask, c] = np.nan
    return sensors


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
    from propanom_sim import integrator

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


def _events(raw: RawRun, n_ev: int) -> list[tuple[float, str, str]]:
    return [
        (float(raw.evf[i, 0]), catalog.VALVES[raw.evi[i, 0]], vl.EVENT_KINDS[raw.evi[i, 1]])
        for i in range(n_ev)
    ]


def fault_free_events(settings: TrialSettings) -> list[tuple[float, str, str]]:
    """Event list of ``settings``' plant without its fault (used to place start times)."""
    raw, n_ev, _ = run_numba(build_params(settings, fault=False))
    return _events(raw, n_ev)


def audit(y0: np.ndarray, y1: np.ndarray, p: np.ndarray) -> dict[str, float]:
    """Mass and energy audit of a run from its initial and final state.

    Mass: helium in from the source = change of helium stored (Tower + Bottle + ullage) +
    helium vented by the LRV + helium leaked to ambient (external leaks, out-of-catalog
    faults). Energy (gas volumes and walls together): enthalpy in - enthalpy vented -
    enthalpy leaked + work of the rising liquid on the ullage + heat from ambient to the
    walls - heat from ullage gas and tank wall into the liquid
    = change of (internal energy of the gas + C_wall T_wall). Errors are relative to the
    total helium handled (stored at start + in) and to the sum of the absolute energy terms.
    """
    m_store0 = y0[pl.M_T] + y0[pl.M_B] + y0[pl.M_U]
    m_store1 = y1[pl.M_T] + y1[pl.M_B] + y1[pl.M_U]
    m_in = y1[pl.M_IN] - y0[pl.M_IN]
    m_vent = y1[pl.M_VENT] - y0[pl.M_VENT]
    m_leak = y1[pl.M_LEAK] - y0[pl.M_LEAK]
    m_err = (m_store1 - m_store0) - (m_in - m_vent - m_leak)

    def energy(y: np.ndarray) -> float:
        return float(
            y[pl.U_T]
            + y[pl.U_B]
            + y[pl.U_U]
            + p[pl.C_WALL_T] * y[pl.TW_T]
            + p[pl.C_WALL_B] * y[pl.TW_B]
            + p[pl.C_WALL_U] * y[pl.TW_U]
        )

    # Signed contributions to the change of stored energy.
    terms = {
        "enthalpy_in_j": y1[pl.H_IN] - y0[pl.H_IN],
        "enthalpy_vented_j": -(y1[pl.H_VENT] - y0[pl.H_VENT]),
        "work_by_liquid_j": y1[pl.W_LIQ] - y0[pl.W_LIQ],
        "heat_ambient_to_walls_j": y1[pl.Q_AMB] - y0[pl.Q_AMB],
        "heat_gas_to_liquid_j": -(y1[pl.Q_GLIQ] - y0[pl.Q_GLIQ]),
        "heat_wall_to_liquid_j": -(y1[pl.Q_WLIQ] - y0[pl.Q_WLIQ]),
        "enthalpy_leaked_j": -(y1[pl.H_LEAK] - y0[pl.H_LEAK]),
    }
    d_e = energy(y1) - energy(y0)
    e_err = d_e - sum(terms.values())
    e_scale = abs(d_e) + sum(abs(v) for v in terms.values())
    out = {
        "mass_in_kg": float(m_in),
        "mass_vented_kg": float(m_vent),
        "mass_leaked_kg": float(m_leak),
        "mass_stored_initial_kg": float(m_store0),
        "mass_stored_final_kg": float(m_store1),
        "mass_error_kg": float(m_err),
        "mass_relative_error": float(abs(m_err) / (m_store0 + abs(m_in))),
        "energy_stored_initial_j": energy(y0),
        "energy_stored_final_j": energy(y1),
        "energy_change_j": float(d_e),
        "energy_error_j": float(e_err),
        "energy_relative_error": float(abs(e_err) / e_scale) if e_scale > 0 else 0.0,
    }
    # Reported as positive amounts in the direction their name says (vented, to the liquid).
    out["enthalpy_in_j"] = float(terms["enthalpy_in_j"])
    out["enthalpy_vented_j"] = float(-terms["enthalpy_vented_j"])
    out["work_by_liquid_j"] = float(terms["work_by_liquid_j"])
    out["heat_ambient_to_walls_j"] = float(terms["heat_ambient_to_walls_j"])
    out["heat_gas_to_liquid_j"] = float(-terms["heat_gas_to_liquid_j"])
    out["heat_wall_to_liquid_j"] = float(-terms["heat_wall_to_liquid_j"])
    out["enthalpy_leaked_j"] = float(-terms["enthalpy_leaked_j"])
    out["source_pressure_final_pa"] = float(y1[pl.P_SOURCE])
    return out


def simulate(settings: TrialSettings, method: str = "numba", noise: bool = True) -> Trial:
    """Simulate one trial.

    ``method``: "numba" (fixed-step compiled kernel, the production path) or "reference"
    (SciPy solve_ivp, tight tolerances, same equations and logic: the accuracy oracle).
    ``noise``: add seeded transducer noise to ``sensors`` (``sensors_true`` is noise-free).
    An out-of-catalog sensor fault acts on ``sensors`` only (with or without noise); a plant
    fault acts on the plant (both).
    """
    if not isinstance(settings, TrialSettings):
        raise ValueError(f"settings must be a TrialSettings, got {type(settings).__name__}")
    p = build_params(settings)
    if method == "numba":
        raw, n_ev, n_st = run_numba(p)
    elif method == "reference":
        from propanom_sim.reference import run_reference

        raw, n_ev, n_st = run_reference(p)
    else:
        raise ValueError(f"method must be 'numba' or 'reference', got {method!r}")
    time = catalog.sample_times()
    sensors_true = raw.sensors.copy()
    sensors = sensors_true.copy()
    if noise:
        rng = np.random.default_rng(settings.noise_seed)
        sensors += rng.standard_normal(sensors.shape) * np.asarray(SENSOR_NOISE_SIGMA)
    apply_sensor_fault(sensors, time, settings)
    labels = np.zeros(time.shape[0], dtype=np.int64)
    start = float(settings.anomaly_start_s)
    end = float(settings.anomaly_end_s)
    if settings.class_id != catalog.NOMINAL:
        labels[(time >= start) & (time <= end)] = settings.class_id
    strokes = [
        (
            float(raw.stf[i, 0]),
            catalog.VALVES[raw.sti[i]],
            float(raw.stf[i, 1]),
            float(raw.stf[i, 2]),
            float(raw.stf[i, 3]),
        )
        for i in range(n_st)
    ]
    return Trial(
        settings=settings,
        time=time,
        sensors=sensors,
        sensors_true=sensors_true,
        valve_position=raw.position,
        valve_command=raw.command.astype(bool),
        lrv_lockup=raw.lock.astype(bool),
        valve_flow=raw.flow,
        labels=labels,
        class_id=int(settings.class_id),
        anomaly_start=start,
        anomaly_end=end,
        events=_events(raw, n_ev),
        event_pressure=raw.evf[:n_ev, 1].copy(),
        strokes=strokes,
        audit=audit(raw.y0, raw.y_end, p),
        method=method,
    )
