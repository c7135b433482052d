"""``simulate(settings)``: run one trial of the twin and package its telemetry and truth."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from propanom_sim import catalog
from propanom_sim.catalog import NovelMode
from propanom_sim.twin import plant as pl
from propanom_sim.twin import plant_design as pd
from propanom_sim.twin.kernel import build_params, decode_events, run_numba
from propanom_sim.twin.settings import TrialSettings

#: 1-sigma transducer noise per channel (catalog.CHANNELS order, SI units): 0.02 % of a
#: 50 MPa range for Tower and Bottle, 0.03 % of 700 kPa for the ullage, 0.2 K for the
#: temperatures, 2 mm for the LO2 level probe (defined in plant_design).
SENSOR_NOISE_SIGMA: tuple[float, ...] = pd.SENSOR_NOISE_SIGMA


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
        from propanom_sim.twin.reference import run_reference

        raw, n_ev, n_st = run_reference(p)
    else:
        raise ValueError(f"method must be 'numba' or 'reference', got {method!r}")
    time = catalog.sample_times()
    sensors_true = raw.sensors.copy()
    sensors = sensors_true.copy()
    design = settings.design
    if not design.is_default:  # the transducers' calibration: gain x true + offset
        sensors = sensors * np.asarray(design.sensor_gain) + np.asarray(design.sensor_offset)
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
        events=decode_events(raw, n_ev),
        event_pressure=raw.evf[:n_ev, 1].copy(),
        strokes=strokes,
        audit=audit(raw.y0, raw.y_end, p),
        method=method,
    )
