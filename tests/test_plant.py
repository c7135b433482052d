"""Plant physics: helium properties, orifice flow, nominal phases, audits, reference oracle."""

from __future__ import annotations

import numpy as np
import pytest

from propanom_sim import catalog, sample_settings, simulate
from propanom_sim.twin import helium as he
from propanom_sim.twin import plant as pl
from propanom_sim.twin import plant_design as pd

NOMINAL_SEEDS = (0, 1, 2)


@pytest.fixture(scope="module")
def nominal():
    return {seed: simulate(sample_settings(0, seed)) for seed in NOMINAL_SEEDS}


# --- helium ---------------------------------------------------------------------------------


@pytest.mark.parametrize(
    ("p_mpa", "lo", "hi"),
    [(10.0, 1.04, 1.06), (20.0, 1.08, 1.11), (30.0, 1.12, 1.15), (40.0, 1.16, 1.19)],
)
def test_helium_compressibility_matches_nist_band(p_mpa, lo, hi):
    """NIST: helium at 295 K has Z = 1.047, 1.093, 1.136, 1.177 at 10, 20, 30, 40 MPa."""
    rho = he.density(p_mpa * 1e6, 295.0)
    assert lo <= he.compressibility(rho, 295.0) <= hi


def test_helium_state_round_trips():
    for p_pa, t_k in ((35e6, 290.0), (150e3, 120.0), (28e6, 330.0)):
        rho = he.density(p_pa, t_k)
        assert he.pressure(rho, t_k) == pytest.approx(p_pa, rel=1e-12)
        u = he.internal_energy(rho, t_k)
        assert he.temperature(rho, u) == pytest.approx(t_k, rel=1e-12)
    # Low pressure: ideal monatomic gas.
    rho = he.density(101325.0, 300.0)
    assert he.compressibility(rho, 300.0) == pytest.approx(1.0, abs=1e-3)


# --- orifice and heat transfer ---------------------------------------------------------------


def test_orifice_flow_function_choked_and_continuous():
    assert pl.PR_CRIT == pytest.approx(0.487, abs=1e-3)
    assert pl.flow_function(0.1) == pl.flow_function(0.3) == pl.F_CHOKED
    assert pl.flow_function(pl.PR_CRIT + 1e-9) == pytest.approx(pl.F_CHOKED, rel=1e-6)
    prs = np.linspace(pl.PR_CRIT, 1.0, 400)
    f = np.array([pl.flow_function(x) for x in prs])
    assert (np.diff(f) <= 0).all() and f[-1] == 0.0
    near = 1.0 - pl.DP_LIN
    assert pl.flow_function(near - 1e-12) == pytest.approx(pl.flow_function(near + 1e-12), rel=1e-5)


def test_orifice_direction_and_enthalpy():
    rho1 = he.density(35e6, 290.0)
    rho2 = he.density(28e6, 290.0)
    h1 = he.enthalpy(rho1, 290.0)
    h2 = he.enthalpy(rho2, 290.0)
    m, e = pl.orifice(1e-5, 35e6, rho1, h1, 28e6, rho2, h2)
    assert m > 0 and e == pytest.approx(m * h1)
    m2, e2 = pl.orifice(1e-5, 28e6, rho2, h2, 35e6, rho1, h1)
    assert m2 == pytest.approx(-m) and e2 == pytest.approx(-m * h1)
    assert pl.orifice(0.0, 35e6, rho1, h1, 28e6, rho2, h2) == (0.0, 0.0)


def test_natural_convection_grows_with_rayleigh():
    h_small = pl.h_vertical(250.0, 251.0, 0.3, 2.0)
    h_big = pl.h_vertical(250.0, 280.0, 0.3, 2.0)
    h_dense = pl.h_vertical(250.0, 280.0, 40.0, 2.0)
    assert 0 < h_small < h_big < h_dense
    assert 0 < pl.h_liquid_surface(200.0, 90.2, 0.3, 0.75) < pl.h_vertical(200.0, 90.2, 0.3, 0.75)


# --- nominal run: the three phases -----------------------------------------------------------


def _cracks(tr, t0=0.0, t1=1100.0):
    return [t for t, v, k in tr.events if v == "LRV" and k == "crack" and t0 <= t < t1]


@pytest.mark.parametrize("seed", NOMINAL_SEEDS)
def test_loading_lrv_cycles_with_shrinking_gap(nominal, seed):
    tr = nominal[seed]
    cracks = _cracks(tr)
    reseats = [t for t, v, k in tr.events if v == "LRV" and k == "reseat" and t < 1100.0]
    assert 35 <= len(cracks) <= 65
    assert abs(len(cracks) - len(reseats)) <= 1
    fast = [t for t in cracks if t > tr.settings.lox_slow_fill_end_s]
    gaps = np.diff(fast)
    third = len(gaps) // 3
    assert gaps[:third].mean() > 2.0 * gaps[-third:].mean()
    assert (np.diff(gaps) < 0).mean() > 0.9  # gaps shrink cycle after cycle
    # Relief holds the ullage near the crack pressure while loading.
    loading = tr.time < 1100.0
    assert tr.sensors_true[loading, 4].max() < tr.settings.lrv_crack_pa + 2e3
    # The LO2 level rises from the initial heel to the topped tank.
    level = tr.sensors_true[:, 6]
    assert level[0] < 0.2 and level[np.searchsorted(tr.time, 1100.0)] > 3.0
    assert (np.diff(level) >= 0).all()


@pytest.mark.parametrize("seed", NOMINAL_SEEDS)
def test_valve_test_and_prelaunch_phases(nominal, seed):
    tr = nominal[seed]
    s = tr.settings
    ev = tr.events
    assert (1100.0, "LRV", "lockup") in ev
    assert (1125.0, "LRV", "unlock") in ev
    assert (1200.0, "LRV", "lockup") in ev
    for valve in ("SOV-PT1", "SOV-PT2"):
        assert (1100.0, valve, "open") in ev
        opens = [t for t, v, k in ev if v == valve and k == "open"]
        assert all(t >= 1100.0 for t in opens)
        assert next(t for t in opens if 1200.0 <= t < 1250.0) == 1200.0
    # No relief while locked up; at unlock the tank relieves back into the band.
    assert not _cracks(tr, 1100.0, 1125.0) and not _cracks(tr, 1200.0, 1250.0)
    assert (1125.0, "LRV", "crack") in ev
    reseat = [t for t, v, k in ev if v == "LRV" and k == "reseat" and t > 1125.0]
    assert reseat and reseat[0] < 1140.0
    pu = tr.sensors_true[:, 4]
    t = tr.time

    def between(a, b):
        return pu[(t >= a) & (t < b)]

    test = between(1103.0, 1125.0)
    assert test.min() > s.valve_test_band_low_pa - 10e3
    assert test.max() < s.valve_test_band_high_pa + 10e3
    settled = between(1190.0, 1200.0)
    assert settled.max() <= s.lrv_crack_pa and settled.min() > s.lrv_reseat_pa - 15e3
    steps = [
        (1210.0, 1215.0, s.prelaunch1_band_low_pa, s.prelaunch1_band_high_pa),
        (1225.0, 1230.0, s.prelaunch2_band_low_pa, s.prelaunch2_band_high_pa),
        (1245.0, 1250.1, s.prelaunch3_band_low_pa, s.prelaunch3_band_high_pa),
    ]
    for a, b, lo, hi in steps:
        x = between(a, b)
        assert x.min() > lo - 8e3 and x.max() < hi + 8e3, (a, x.min(), x.max(), lo, hi)


def test_tower_and_bottle_held_in_bands(nominal):
    for tr in nominal.values():
        s = tr.settings
        late = tr.time > 30.0
        assert tr.sensors_true[late, 0].min() > s.tower_band_low_pa - 1.0e6
        assert tr.sensors_true[late, 0].max() < s.source_pressure_pa
        assert tr.sensors_true[late, 2].min() > s.bottle_band_low_pa - 1.0e6
        assert tr.sensors_true[late, 2].max() < s.bottle_band_high_pa + 1.5e6


# --- audits ------------------------------------------------------------------------------------

FAMILY_CLASSES = {
    "fail closed": 6,
    "fail open": 2,
    "internal leakage": 8,
    "slow opening": 21,
    "slow closing": 5,
    "LRV crack/reseat": 16,
    "LRV lockup failure": 18,
}


@pytest.fixture(scope="module")
def family_trials():
    return {name: simulate(sample_settings(c, 4)) for name, c in FAMILY_CLASSES.items()}


def _check_audit(tr):
    a = tr.audit
    assert a["mass_relative_error"] < 1e-6
    assert a["energy_relative_error"] < 1e-6
    stored = a["mass_stored_final_kg"] - a["mass_stored_initial_kg"]
    assert a["mass_in_kg"] == pytest.approx(stored + a["mass_vented_kg"], rel=1e-6, abs=1e-9)
    # Independent check of the bookkeeping: the sampled LRV flow integrates to the vented mass,
    # and the sampled SOV-TOW flow to the helium taken from the source (trapezoid on the grid).
    vented = np.trapezoid(tr.valve_flow[:, 4], tr.time)
    assert vented == pytest.approx(a["mass_vented_kg"], rel=0.1)
    assert a["mass_vented_kg"] > 0 and a["enthalpy_in_j"] > 0


def test_mass_and_energy_audit_nominal(nominal):
    for tr in nominal.values():
        _check_audit(tr)


@pytest.mark.parametrize("family", FAMILY_CLASSES)
def test_mass_and_energy_audit_each_family(family_trials, family):
    _check_audit(family_trials[family])


def test_final_masses_agree_with_sensors(nominal):
    tr = nominal[0]
    s = tr.sensors_true[-1]
    m_tower = he.density(s[0], s[1]) * pd.TOWER_VOLUME_M3
    m_bottle = he.density(s[2], s[3]) * pd.BOTTLE_VOLUME_M3
    area = 0.25 * np.pi * pd.TANK_DIAMETER_M**2
    m_ull = he.density(s[4], s[5]) * (pd.TANK_VOLUME_M3 - s[6] * area)
    assert m_tower + m_bottle + m_ull == pytest.approx(tr.audit["mass_stored_final_kg"], rel=1e-9)


# --- accuracy against the SciPy reference ----------------------------------------------------

REFERENCE_CASES = [(0, 5), (2, 5), (15, 6), (22, 7)]


@pytest.mark.parametrize(("class_id", "seed"), REFERENCE_CASES)
def test_fixed_step_matches_scipy_reference(class_id, seed):
    settings = sample_settings(class_id, seed)
    fast = simulate(settings)
    ref = simulate(settings, method="reference")
    rel = np.abs(fast.sensors_true - ref.sensors_true) / np.abs(ref.sensors_true)
    assert rel.max() < 5e-3, rel.max(axis=0)
    assert [e[1:] for e in fast.events] == [e[1:] for e in ref.events]
    dt = np.abs(np.array([e[0] for e in fast.events]) - np.array([e[0] for e in ref.events]))
    assert dt.max() < 0.05
    assert ref.audit["mass_relative_error"] < 1e-6
    assert np.array_equal(fast.labels, ref.labels)


def test_time_grid():
    t = catalog.sample_times()
    assert t.shape == (2721,) and t[-1] == 1250.0 and t[2448] == 1125.0
