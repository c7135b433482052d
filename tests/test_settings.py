"""Trial settings: seeded draws, Table A.1 ranges, serialisation and validation errors."""

from __future__ import annotations

import dataclasses
import json
import math

import numpy as np
import pytest

from propanom_sim import catalog, sample_settings
from propanom_sim.catalog import Duration, FailureMode
from propanom_sim.twin import settings as st
from propanom_sim.twin.settings import TrialSettings

SEEDS = range(6)


@pytest.fixture(scope="module")
def drawn():
    return {(c, s): sample_settings(c, s) for c in range(catalog.N_CLASSES) for s in SEEDS}


def test_same_seed_same_settings_and_shared_dispersions(drawn):
    a = sample_settings(13, 4)
    assert a == drawn[(13, 4)]
    nominal = drawn[(0, 4)]
    for name in st.RANGES:
        assert getattr(a, name) == getattr(nominal, name)  # the fault is the only difference
    assert a.noise_seed == nominal.noise_seed
    assert drawn[(0, 1)].source_pressure_pa != drawn[(0, 2)].source_pressure_pa


def test_frozen(drawn):
    with pytest.raises(dataclasses.FrozenInstanceError):
        drawn[(0, 0)].seed = 3  # type: ignore[misc]


def test_round_trip_json(drawn):
    for s in (drawn[(0, 0)], drawn[(8, 1)], drawn[(21, 2)]):
        text = json.dumps(s.to_dict(), allow_nan=False)
        back = TrialSettings.from_dict(json.loads(text))
        assert back.to_dict() == s.to_dict()
    items = dict(drawn[(21, 2)].anomaly_items())
    assert items["class_name"] == "LRV slow opening"
    assert float(items["slow_opening_delay_s"]) == drawn[(21, 2)].slow_opening_delay_s
    assert all(isinstance(k, str) and isinstance(v, str) for k, v in items.items())


def test_dispersions_inside_ranges_and_spread():
    values = np.array([[getattr(sample_settings(0, s), n) for n in st.RANGES] for s in range(40)])
    for j, name in enumerate(st.RANGES):
        lo, hi = st.RANGES[name]
        assert (values[:, j] >= lo).all() and (values[:, j] <= hi).all(), name
        assert values[:, j].std() > 0, name


def test_bounded_normal_is_three_sigma_truncated():
    rng = np.random.default_rng(0)
    x = np.array([st.bounded_normal(rng, 10.0, 16.0) for _ in range(4000)])
    assert x.min() >= 10.0 and x.max() <= 16.0
    assert x.mean() == pytest.approx(13.0, abs=0.05)
    assert x.std() == pytest.approx(1.0, rel=0.05)


def test_anomaly_draws_follow_table_a1(drawn):
    for (c, _s), s in drawn.items():
        cls = catalog.class_by_id(c)
        if c == 0:
            assert math.isnan(s.anomaly_start_s) and math.isnan(s.anomaly_end_s)
            continue
        dur = s.anomaly_end_s - s.anomaly_start_s
        if cls.duration is Duration.SHORT:
            assert 0.8 <= dur <= 1.6
        elif cls.duration is Duration.MEDIUM:
            assert 40.0 <= dur <= 100.0
        else:
            assert s.anomaly_end_s == catalog.DURATION
        comp = cls.component
        if cls.mode is FailureMode.FAIL_OPEN:
            lo, hi = st.FAIL_OPEN_FRACTION[comp]
            assert lo <= s.fail_open_fraction <= hi
        if cls.mode is FailureMode.INTERNAL_LEAKAGE:
            # Table A.1 raised to the measured detectable leak (docs/detectability.md).
            lo, hi = st.generator_leak_log10_bounds(comp, s.anomaly_start_s)
            assert lo <= math.log10(s.leak_area_fraction) <= hi


def test_leak_bounds_switch_after_1000_s():
    tow = catalog.Component.SOV_TOW
    assert st.leak_log10_bounds(tow, 999.0) == pytest.approx((-2.8, -1.8))
    assert st.leak_log10_bounds(tow, 1001.0) == pytest.approx((-4.0, -3.0))
    hb = catalog.Component.SOV_HB
    assert st.leak_log10_bounds(hb, 1001.0) == pytest.approx((-3.0, -2.0))
    assert st.leak_log10_bounds(catalog.Component.SOV_PT, 1200.0) == pytest.approx((-2.52, -2.0))


# --- validation -------------------------------------------------------------------------------


@pytest.mark.parametrize("bad", [25, -1, 3.0, "2", True])
def test_unknown_class_id(bad):
    with pytest.raises(ValueError, match="class_id"):
        sample_settings(bad, 0)


@pytest.mark.parametrize("bad", [-1, 1.5, None])
def test_bad_seed(bad):
    with pytest.raises(ValueError, match="seed"):
        sample_settings(0, bad)


def _with(s: TrialSettings, **kw) -> TrialSettings:
    d = s.to_dict()
    d.update(kw)
    return TrialSettings.from_dict(d)


@pytest.mark.parametrize(
    ("field", "value"),
    [
        ("source_pressure_pa", float("nan")),
        ("lrv_crack_pa", float("inf")),
        ("ullage_temperature0_k", 20.0),
        ("tower_band_high_pa", 90e6),
        ("lox_fill_rate_m3s", 1e-3),
        ("bottle_pressure0_pa", "high"),
    ],
)
def test_bad_dispersion_names_field(drawn, field, value):
    with pytest.raises(ValueError, match=field):
        _with(drawn[(0, 0)], **{field: value})


def test_band_order_checked(drawn):
    s = drawn[(0, 0)]
    with pytest.raises(ValueError, match="lrv_reseat_pa"):
        _with(s, lrv_reseat_pa=s.lrv_crack_pa + 1.0)


def test_negative_leak_area_names_field(drawn):
    with pytest.raises(ValueError, match="leak_area_fraction"):
        _with(drawn[(8, 0)], leak_area_fraction=-1e-3)
    with pytest.raises(ValueError, match="leak_area_fraction"):
        _with(drawn[(8, 0)], leak_area_fraction=0.5)


@pytest.mark.parametrize(
    ("class_id", "field", "value"),
    [
        (2, "fail_open_fraction", 0.9),
        (4, "slow_opening_delay_s", -0.1),
        (22, "slow_closing_delay_s", float("nan")),
        (21, "anomaly_start_s", 2000.0),
        (1, "anomaly_end_s", 1000.0),
        (0, "anomaly_start_s", 10.0),
        (0, "fail_open_fraction", 0.2),
        (16, "lrv_anomalous_crack_pa", 100e3),
    ],
)
def test_bad_anomaly_setting_names_field(drawn, class_id, field, value):
    with pytest.raises(ValueError, match=field):
        _with(drawn[(class_id, 0)], **{field: value})


def test_from_dict_rejects_unknown_and_missing(drawn):
    d = drawn[(0, 0)].to_dict()
    with pytest.raises(ValueError, match="bogus"):
        TrialSettings.from_dict({**d, "bogus": 1})
    d.pop("lrv_crack_pa")
    with pytest.raises(ValueError, match="lrv_crack_pa"):
        TrialSettings.from_dict(d)
