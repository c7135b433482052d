"""Plant equations: lumped gas volumes, orifice flow and natural-convection heat transfer.

Control volumes (state: mass and internal energy of each gas volume, wall temperatures):

    source He (P, T boundary) -SOV-TOW-> Tower -SOV-HB-> Helium Bottle -SOV-PT1||SOV-PT2->
    Prop Tank ullage -LRV-> ambient;   LO2 enters the tank from below and shrinks the ullage.

Per gas volume i (volume V_i, mass m_i, internal energy U_i):

    dm_i/dt = sum(mdot_in) - sum(mdot_out)
    dU_i/dt = sum(mdot_in h_up) - sum(mdot_out h_i) + Q_wall->gas (- Q_gas->liquid + P dV_liq/dt
              for the ullage, whose volume V_tank - V_liq shrinks as LO2 is loaded)

Per wall j (heat capacity C_j): C_j dTw_j/dt = Q_ambient->wall - Q_wall->gas (- Q_wall->liquid).

The state vector also carries running integrals of the boundary terms (mass and enthalpy in
from the source, mass and enthalpy vented, compression work of the liquid, heat from ambient,
heat to the liquid, mass and enthalpy lost through external leaks) so that the mass and
energy audit of a trial is exact bookkeeping, and the source pressure (constant unless an
out-of-catalog source sag ramps it; the source gas keeps its temperature).
Everything here is a numba-compiled function of arrays; ``PARAM_NAMES`` lays out the
parameter vector that settings.py fills.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from propanom_sim.twin import helium as he

G_ACCEL = 9.80665  # m/s^2

#: Layout of the float64 parameter vector the kernel reads (index = position).
PARAM_NAMES: tuple[str, ...] = (
    "source_pressure_pa",
    "source_temperature_k",
    "ambient_temperature_k",
    "ambient_pressure_pa",
    "tower_volume_m3",
    "bottle_volume_m3",
    "tank_volume_m3",
    "tank_diameter_m",
    "tank_height_m",
    "tower_area_m2",
    "tower_length_m",
    "bottle_area_m2",
    "bottle_length_m",
    "tower_wall_heat_capacity_j_k",
    "bottle_wall_heat_capacity_j_k",
    "tank_wall_heat_capacity_j_k",
    "tower_external_ua_w_k",
    "bottle_external_ua_w_k",
    "tank_external_ua_w_k",
    "tank_wall_to_liquid_ua_w_k",
    "lox_temperature_k",
    "cda_sov_tow_m2",
    "cda_sov_hb_m2",
    "cda_sov_pt1_m2",
    "cda_sov_pt2_m2",
    "cda_lrv_m2",
    "open_time_sov_tow_s",
    "open_time_sov_hb_s",
    "open_time_sov_pt1_s",
    "open_time_sov_pt2_s",
    "open_time_lrv_s",
    "close_time_sov_tow_s",
    "close_time_sov_hb_s",
    "close_time_sov_pt1_s",
    "close_time_sov_pt2_s",
    "close_time_lrv_s",
    "tower_band_low_pa",
    "tower_band_high_pa",
    "bottle_band_low_pa",
    "bottle_band_high_pa",
    "lrv_crack_pa",
    "lrv_reseat_pa",
    "valve_test_band_low_pa",
    "valve_test_band_high_pa",
    "prelaunch1_band_low_pa",
    "prelaunch1_band_high_pa",
    "prelaunch2_band_low_pa",
    "prelaunch2_band_high_pa",
    "prelaunch3_band_low_pa",
    "prelaunch3_band_high_pa",
    "t_lockup_valve_test_s",
    "t_unlock_s",
    "t_lockup_prelaunch_s",
    "t_prelaunch_step2_s",
    "t_prelaunch_step3_s",
    "lox_initial_volume_m3",
    "lox_slow_fill_rate_m3s",
    "lox_slow_fill_end_s",
    "lox_fill_rate_m3s",
    "lox_fill_end_s",
    "tower_pressure0_pa",
    "tower_temperature0_k",
    "bottle_pressure0_pa",
    "bottle_temperature0_k",
    "ullage_pressure0_pa",
    "ullage_temperature0_k",
    "tower_wall_temperature0_k",
    "bottle_wall_temperature0_k",
    "tank_wall_temperature0_k",
    "anomaly_component",
    "anomaly_mode",
    "anomaly_start_s",
    "anomaly_end_s",
    "anomaly_value",
    "max_step_s",
    "t_end_s",
    "source_density_kg_m3",
    "source_enthalpy_j_kg",
    # Out-of-catalog plant faults (valves.NV_* codes; 0 = none), evaluation only.
    "novel_mode",
    "novel_start_s",
    "novel_end_s",
    "novel_value",
    "novel_value2",
)
N_PARAMS = len(PARAM_NAMES)
PARAM_INDEX: dict[str, int] = {name: i for i, name in enumerate(PARAM_NAMES)}

# Parameter indices (numba reads module globals as compile-time constants).
P_SRC, T_SRC, T_AMB, P_AMB = 0, 1, 2, 3
V_TOWER, V_BOTTLE, V_TANK, D_TANK, H_TANK = 4, 5, 6, 7, 8
A_TOWER, L_TOWER, A_BOTTLE, L_BOTTLE = 9, 10, 11, 12
C_WALL_T, C_WALL_B, C_WALL_U = 13, 14, 15
UA_EXT_T, UA_EXT_B, UA_EXT_U, UA_WALL_LIQ, T_LOX = 16, 17, 18, 19, 20
CDA0 = 21  # + valve index
OPEN0 = 26  # + valve index
CLOSE0 = 31  # + valve index
TOW_LO, TOW_HI, HB_LO, HB_HI, CRACK, RESEAT = 36, 37, 38, 39, 40, 41
BAND0 = 42  # (low, high) of the valve test, prelaunch 1, 2, 3 bands: BAND0 + 2 * band
T_LOCK1, T_UNLOCK1, T_LOCK2, T_PL2, T_PL3 = 50, 51, 52, 53, 54
VLIQ0, Q_SLOW, T_SLOW_END, Q_FAST, T_FILL_END = 55, 56, 57, 58, 59
P_T0, T_T0, P_B0, T_B0, P_U0, T_U0, TW_T0, TW_B0, TW_U0 = 60, 61, 62, 63, 64, 65, 66, 67, 68
A_COMP, A_MODE, A_TS, A_TE, A_VAL = 69, 70, 71, 72, 73
H_MAX, T_END, RHO_SRC, H_SRC = 74, 75, 76, 77
NV_MODE, NV_TS, NV_TE, NV_VAL, NV_VAL2 = 78, 79, 80, 81, 82

# State vector layout.
M_T, U_T, M_B, U_B, M_U, U_U, TW_T, TW_B, TW_U, V_LIQ = 0, 1, 2, 3, 4, 5, 6, 7, 8, 9
M_IN, M_VENT, H_IN, H_VENT, W_LIQ, Q_AMB, Q_GLIQ, Q_WLIQ = 10, 11, 12, 13, 14, 15, 16, 17
#: Helium leaked to ambient through external leaks (mass, enthalpy) and the source pressure:
#: constant, and exactly the parameter source_pressure_pa, unless a source sag moves it.
M_LEAK, H_LEAK, P_SOURCE = 18, 19, 20
N_STATE = 21
STATE_NAMES: tuple[str, ...] = (
    "tower_mass_kg",
    "tower_energy_j",
    "bottle_mass_kg",
    "bottle_energy_j",
    "ullage_mass_kg",
    "ullage_energy_j",
    "tower_wall_temperature_k",
    "bottle_wall_temperature_k",
    "tank_wall_temperature_k",
    "lox_volume_m3",
    "mass_in_kg",
    "mass_vented_kg",
    "enthalpy_in_j",
    "enthalpy_vented_j",
    "work_by_liquid_j",
    "heat_ambient_to_walls_j",
    "heat_gas_to_liquid_j",
    "heat_wall_to_liquid_j",
    "mass_leaked_kg",
    "enthalpy_leaked_j",
    "source_pressure_pa",
)

#: Layout of the per-step boundary vector ``leak`` the right-hand side reads: internal-leak
#: CdA of each valve (m^2, indices 0..4), external-leak CdA of the Helium Bottle and of the
#: ullage to ambient (m^2), and the rate of change of the source pressure (Pa/s).
XL_BOTTLE, XL_ULLAGE, SRC_RATE = 5, 6, 7
N_LEAK = 8

N_VALVES = 5
#: Critical pressure ratio of helium, (2/(gamma+1))^(gamma/(gamma-1)).
PR_CRIT = (2.0 / (he.GAMMA + 1.0)) ** (he.GAMMA / (he.GAMMA - 1.0))
_FLOW_K = 2.0 * he.GAMMA / (he.GAMMA - 1.0)
#: Choked flow function: mdot = CdA sqrt(P rho) * F_CHOKED.
F_CHOKED = math.sqrt(_FLOW_K * (PR_CRIT ** (2.0 / he.GAMMA) - PR_CRIT ** (1.6)))
#: Below this relative pressure difference the flow function is linearised (regularises the
#: infinite slope of sqrt(dp) at equal pressures, which would make the ODE stiff).
DP_LIN = 1.0e-4
F_LIN = math.sqrt(_FLOW_K * ((1.0 - DP_LIN) ** 1.2 - (1.0 - DP_LIN) ** 1.6))
#: Churchill-Chu denominator for helium's Prandtl number.
_CC = (1.0 + (0.492 / he.PRANDTL_HE) ** (9.0 / 16.0)) ** (8.0 / 27.0)


@njit(cache=True)
def flow_function(pr: float) -> float:
    """Isentropic orifice flow function of the pressure ratio p_down/p_up (0 <= pr <= 1).

    mdot = CdA sqrt(P_up rho_up) f(pr); choked (constant) below the critical ratio 0.487.
    """
    if pr <= PR_CRIT:
        return F_CHOKED
    d = 1.0 - pr
    if d < DP_LIN:
        return F_LIN * d / DP_LIN
    a = pr**0.2
    return math.sqrt(_FLOW_K * (pr * a - pr * a * a * a))


@njit(cache=True)
def orifice(cda: float, p1: float, rho1: float, h1: float, p2: float, rho2: float, h2: float):
    """Mass flow (kg/s, positive 1->2) and enthalpy flow (W) through an orifice of ``cda``."""
    if cda <= 0.0:
        return 0.0, 0.0
    if p1 >= p2:
        m = cda * math.sqrt(p1 * rho1) * flow_function(p2 / p1)
        return m, m * h1
    m = cda * math.sqrt(p2 * rho2) * flow_function(p1 / p2)
    return -m, -m * h2


@njit(cache=True)
def vent(cda: float, p1: float, rho1: float, h1: float, p_amb: float):
    """Mass flow (kg/s) and enthalpy flow (W) out of a volume to ambient (never inward)."""
    if cda <= 0.0 or p1 <= p_amb:
        return 0.0, 0.0
    m = cda * math.sqrt(p1 * rho1) * flow_function(p_amb / p1)
    return m, m * h1


@njit(cache=True)
def h_vertical(t_gas: float, t_wall: float, rho: float, length: float) -> float:
    """Natural-convection coefficient (W/(m^2 K)) gas-wall, Churchill-Chu (all Ra)."""
    dt = abs(t_wall - t_gas)
    t_film = 0.5 * (t_gas + t_wall)
    mu, k = he.viscosity_conductivity(t_film)
    ra = G_ACCEL * dt / t_film * length * length * length * rho * rho * he.CP_HE / (mu * k)
    nu = 0.825 + 0.387 * ra ** (1.0 / 6.0) / _CC
    return nu * nu * k / length


@njit(cache=True)
def h_liquid_surface(t_gas: float, t_liq: float, rho: float, length: float) -> float:
    """Coefficient (W/(m^2 K)) warm gas over a cold liquid surface: stable layer, 0.27 Ra^1/4."""
    dt = abs(t_gas - t_liq)
    t_film = 0.5 * (t_gas + t_liq)
    mu, k = he.viscosity_conductivity(t_film)
    ra = G_ACCEL * dt / t_film * length * length * length * rho * rho * he.CP_HE / (mu * k)
    return 0.27 * math.sqrt(math.sqrt(ra)) * k / length


@njit(cache=True)
def tank_area(p: np.ndarray) -> float:
    """Cross-section of the (cylindrical) prop tank, m^2."""
    return 0.25 * math.pi * p[D_TANK] * p[D_TANK]


@njit(cache=True)
def gas_state(m: float, u_total: float, volume: float):
    """(density, temperature, pressure, enthalpy) of a gas volume from its mass and energy."""
    rho = m / volume
    t = he.temperature(rho, u_total / m)
    return rho, t, he.pressure(rho, t), he.enthalpy(rho, t)


@njit(cache=True)
def pressures(y: np.ndarray, p: np.ndarray):
    """Tower, bottle and ullage pressures (Pa) of state ``y``."""
    _, _, pt, _ = gas_state(y[M_T], y[U_T], p[V_TOWER])
    _, _, pb, _ = gas_state(y[M_B], y[U_B], p[V_BOTTLE])
    _, _, pu, _ = gas_state(y[M_U], y[U_U], p[V_TANK] - y[V_LIQ])
    return pt, pb, pu


@njit(cache=True)
def rhs(
    y: np.ndarray,
    p: np.ndarray,
    x: np.ndarray,
    leak: np.ndarray,
    q_lox: float,
    dydt: np.ndarray,
    flow: np.ndarray,
) -> None:
    """Time derivative of the state ``y`` into ``dydt``; valve mass flows (kg/s) into ``flow``.

    ``x``: valve positions (0..1), ``leak``: the boundary vector (layout :data:`N_LEAK`:
    extra leak CdA per valve, m^2; external-leak CdA of Bottle and ullage, m^2; source
    pressure rate, Pa/s), ``q_lox``: LO2 volumetric loading rate (m^3/s). Valve flow area =
    CdA_max x + leak.
    """
    rho_t, temp_t, p_t, h_t = gas_state(y[M_T], y[U_T], p[V_TOWER])
    rho_b, temp_b, p_b, h_b = gas_state(y[M_B], y[U_B], p[V_BOTTLE])
    v_ull = p[V_TANK] - y[V_LIQ]
    rho_u, temp_u, p_u, h_u = gas_state(y[M_U], y[U_U], v_ull)
    p_s = p[P_SRC]
    rho_s = p[RHO_SRC]
    h_s = p[H_SRC]
    if y[P_SOURCE] != p_s:
        # Source pressure sag: the source keeps its temperature, density and enthalpy follow.
        p_s = y[P_SOURCE]
        rho_s = he.density(p_s, p[T_SRC])
        h_s = he.enthalpy(rho_s, p[T_SRC])

    m0, e0 = orifice(p[CDA0] * x[0] + leak[0], p_s, rho_s, h_s, p_t, rho_t, h_t)
    m1, e1 = orifice(p[CDA0 + 1] * x[1] + leak[1], p_t, rho_t, h_t, p_b, rho_b, h_b)
    m2, e2 = orifice(p[CDA0 + 2] * x[2] + leak[2], p_b, rho_b, h_b, p_u, rho_u, h_u)
    m3, e3 = orifice(p[CDA0 + 3] * x[3] + leak[3], p_b, rho_b, h_b, p_u, rho_u, h_u)
    # The LRV vents to ambient only (a relief valve does not let air in).
    m4 = 0.0
    e4 = 0.0
    cda_lrv = p[CDA0 + 4] * x[4] + leak[4]
    if p_u > p[P_AMB] and cda_lrv > 0.0:
        m4 = cda_lrv * math.sqrt(p_u * rho_u) * flow_function(p[P_AMB] / p_u)
        e4 = m4 * h_u
    flow[0] = m0
    flow[1] = m1
    flow[2] = m2
    flow[3] = m3
    flow[4] = m4

    tw_t = y[TW_T]
    tw_b = y[TW_B]
    tw_u = y[TW_U]
    q_wt = h_vertical(temp_t, tw_t, rho_t, p[L_TOWER]) * p[A_TOWER] * (tw_t - temp_t)
    q_wb = h_vertical(temp_b, tw_b, rho_b, p[L_BOTTLE]) * p[A_BOTTLE] * (tw_b - temp_b)
    area = tank_area(p)
    level = y[V_LIQ] / area
    gas_height = max(p[H_TANK] - level, 0.05)
    wet_free_wall = math.pi * p[D_TANK] * gas_height + area
    q_wu = h_vertical(temp_u, tw_u, rho_u, gas_height) * wet_free_wall * (tw_u - temp_u)
    q_gl = h_liquid_surface(temp_u, p[T_LOX], rho_u, 0.25 * p[D_TANK]) * area * (temp_u - p[T_LOX])
    q_at = p[UA_EXT_T] * (p[T_AMB] - tw_t)
    q_ab = p[UA_EXT_B] * (p[T_AMB] - tw_b)
    q_au = p[UA_EXT_U] * (p[T_AMB] - tw_u)
    q_wl = p[UA_WALL_LIQ] * (tw_u - p[T_LOX])
    w_liq = p_u * q_lox

    dydt[M_T] = m0 - m1
    dydt[U_T] = e0 - e1 + q_wt
    dydt[M_B] = m1 - m2 - m3
    dydt[U_B] = e1 - e2 - e3 + q_wb
    dydt[M_U] = m2 + m3 - m4
    dydt[U_U] = e2 + e3 - e4 + q_wu - q_gl + w_liq
    dydt[TW_T] = (q_at - q_wt) / p[C_WALL_T]
    dydt[TW_B] = (q_ab - q_wb) / p[C_WALL_B]
    dydt[TW_U] = (q_au - q_wu - q_wl) / p[C_WALL_U]
    dydt[V_LIQ] = q_lox
    dydt[M_IN] = m0
    dydt[M_VENT] = m4
    dydt[H_IN] = e0
    dydt[H_VENT] = e4
    dydt[W_LIQ] = w_liq
    dydt[Q_AMB] = q_at + q_ab + q_au
    dydt[Q_GLIQ] = q_gl
    dydt[Q_WLIQ] = q_wl
    # External leaks to ambient (out-of-catalog faults): mass and enthalpy leave the volume.
    m_leak = 0.0
    h_leak = 0.0
    if leak[XL_BOTTLE] > 0.0:
        m5, e5 = vent(leak[XL_BOTTLE], p_b, rho_b, h_b, p[P_AMB])
        dydt[M_B] -= m5
        dydt[U_B] -= e5
        m_leak += m5
        h_leak += e5
    if leak[XL_ULLAGE] > 0.0:
        m6, e6 = vent(leak[XL_ULLAGE], p_u, rho_u, h_u, p[P_AMB])
        dydt[M_U] -= m6
        dydt[U_U] -= e6
        m_leak += m6
        h_leak += e6
    dydt[M_LEAK] = m_leak
    dydt[H_LEAK] = h_leak
    dydt[P_SOURCE] = leak[SRC_RATE]


@njit(cache=True)
def _fill_gas(y: np.ndarray, i_mass: int, p_pa: float, t_k: float, volume: float) -> None:
    rho = he.density(p_pa, t_k)
    y[i_mass] = rho * volume
    y[i_mass + 1] = rho * volume * he.internal_energy(rho, t_k)


@njit(cache=True)
def initial_state(p: np.ndarray, y: np.ndarray) -> None:
    """Fill ``y`` with the initial state from the initial pressures and temperatures in ``p``."""
    y[:] = 0.0
    _fill_gas(y, M_T, p[P_T0], p[T_T0], p[V_TOWER])
    _fill_gas(y, M_B, p[P_B0], p[T_B0], p[V_BOTTLE])
    _fill_gas(y, M_U, p[P_U0], p[T_U0], p[V_TANK] - p[VLIQ0])
    y[TW_T] = p[TW_T0]
    y[TW_B] = p[TW_B0]
    y[TW_U] = p[TW_U0]
    y[V_LIQ] = p[VLIQ0]
    y[P_SOURCE] = p[P_SRC]


@njit(cache=True)
def sensors(y: np.ndarray, p: np.ndarray, out: np.ndarray) -> None:
    """Noise-free sensor values of state ``y`` in catalog.CHANNELS order (SI units)."""
    _, tt, pt, _ = gas_state(y[M_T], y[U_T], p[V_TOWER])
    _, tb, pb, _ = gas_state(y[M_B], y[U_B], p[V_BOTTLE])
    _, tu, pu, _ = gas_state(y[M_U], y[U_U], p[V_TANK] - y[V_LIQ])
    out[0] = pt
    out[1] = tt
    out[2] = pb
    out[3] = tb
    out[4] = pu
    out[5] = tu
    out[6] = y[V_LIQ] / tank_area(p)
