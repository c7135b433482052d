"""Detectability study: min-detectable computation, leak sweep on the twin, leak bounds, CLI."""

from __future__ import annotations

import math

import numpy as np
import pytest

from propanom_detect import MDistanceDetector
from propanom_detect.nominal import twin_nominal_sensors
from propanom_detect.studies import detectability as dt
from propanom_sim import catalog, sample_settings
from propanom_sim.catalog import Component
from propanom_sim.twin import settings as st

LEAK_COMPONENTS = {3: Component.SOV_TOW, 8: Component.SOV_HB, 13: Component.SOV_PT}


# --- pure functions ----------------------------------------------------------------------------
def test_min_detectable_on_a_known_table():
    grid = np.array([-4.0, -3.0, -2.0, -1.0])
    share = np.array(
        [
            [0.0, 0.5, 1.0, 1.0],  # crosses 0.9 at -3 + 0.4/0.5 = -2.2
            [1.0, 1.0, 1.0, 1.0],  # passes at the smallest fraction
            [0.0, 0.0, 0.2, 0.8],  # never reaches 0.9
            [1.0, 0.0, 0.8, 1.0],  # a lucky small leak does not count: last crossing
        ]
    )
    md = dt.min_detectable(share, grid, 0.9)
    assert md[0] == pytest.approx(-2.2)
    assert np.isneginf(md[1])
    assert np.isnan(md[2])
    assert md[3] == pytest.approx(-2.0 + 0.1 / 0.2)


def test_detectable_lower_table_takes_the_larger_neighbour():
    starts = np.array([5.0, 100.0, 200.0])
    md = np.array([-2.0, -np.inf, np.nan])
    grid = np.array([-4.0, -3.0, -1.0])
    edges, lower = dt.detectable_lower_table(starts, md, grid, margin=0.1)
    assert edges == (0.0, 100.0, 200.0, 1250.0)
    # [0,100): max(-2, -4) + 0.1; [100,200): max(-4, -1) + 0.1; [200, end): -1 + 0.1
    assert lower == pytest.approx((-1.9, -0.9, -0.9))


def test_score_windows_counts_only_new_flags_against_the_reference():
    n = catalog.N_SAMPLES
    dtp = catalog.SAMPLE_PERIOD
    overall = np.zeros((2, n))
    ref = np.zeros((2, n))
    i0, i1 = dt.window_indices(100.0, 140.0, 10.0)
    assert i0 == math.ceil(100.0 / dtp) and i1 == math.floor(150.0 / dtp) + 1
    overall[:, i0 + 3 : i0 + 10] = 2.0  # 7 flagged samples in both trials
    ref[1, i0 : i0 + 8] = 2.0  # trial 1's nominal run is already flagged on 5 of them
    overall[0, i1 + 5] = 9.0  # outside the window: ignored
    sc = dt.score_windows(overall, [100.0] * 2, [140.0] * 2, 10.0, 5, ref)
    assert sc.flagged.tolist() == [7, 7]
    assert sc.new_flagged.tolist() == [7, 2]
    assert sc.detected.tolist() == [True, True]
    assert sc.detected_new.tolist() == [True, False]
    assert sc.max_fraction.tolist() == [2.0, 2.0]


# --- the twin ----------------------------------------------------------------------------------
@pytest.fixture(scope="module")
def small_detector() -> MDistanceDetector:
    nominal = twin_nominal_sensors(30, 910_000)
    # 5-fold cutoffs: with 30 trials in-sample cutoffs flag almost every held-out sample.
    return MDistanceDetector(cutoff_folds=5).fit(nominal)


@pytest.mark.parametrize("class_id", [3, 8, 13])
def test_bigger_leaks_are_never_less_detectable(small_detector, class_id):
    fracs = [-4.5, -3.0, -2.0, -1.25]
    seeds = [920_000, 920_001]
    sw = dt.leak_sweep(small_detector, class_id, [600.0], fracs, seeds, min_flagged=5)
    assert sw.detected.shape == (1, 4, 2)
    for k in range(2):
        det = sw.detected[0, :, k]
        assert (np.diff(det.astype(int)) >= 0).all(), det  # once detected, stays detected
        # Above the alarm level a bigger leak moves the fraction further; below it the
        # fraction is the run's own nominal scatter (since issue 20 the valves' strokes
        # scatter too, and a leak too small to see can shift a refill by a sample).
        assert (np.diff(np.maximum(sw.max_fraction[0, :, k], 1.0)) >= -1e-9).all()
    assert not sw.detected[0, 0].any()  # 3e-5 is invisible
    assert sw.detected[0, -1].all()  # 5.6 % of the valve area is not
    md = dt.min_detectable(sw.share, sw.log10_fractions)
    assert -4.5 < md[0] <= -1.25


def test_leak_settings_override_start_fraction_and_keep_duration():
    base = sample_settings(3, 17, leak_bounds="table-a1")
    s = dt.leak_settings(3, 17, 1190.0, -4.75)
    assert s.anomaly_start_s == 1190.0
    assert s.anomaly_end_s == min(1190.0 + base.anomaly_end_s - base.anomaly_start_s, 1249.0)
    assert math.log10(s.leak_area_fraction) == pytest.approx(-4.75)
    assert s.seed == base.seed and s.noise_seed == base.noise_seed


# --- settings: the feedback into the generator -------------------------------------------------
@pytest.mark.parametrize("class_id", [3, 8, 13])
def test_generated_leaks_respect_the_detectable_bounds(class_id):
    comp = LEAK_COMPONENTS[class_id]
    for seed in range(40):
        new = sample_settings(class_id, seed)
        old = sample_settings(class_id, seed, leak_bounds="table-a1")
        assert new.anomaly_start_s == old.anomaly_start_s  # same stream, same start
        lo, hi = st.generator_leak_log10_bounds(comp, new.anomaly_start_s)
        assert lo - 1e-12 <= math.log10(new.leak_area_fraction) <= hi + 1e-12
        a_lo, a_hi = st.leak_log10_bounds(comp, old.anomaly_start_s)
        assert a_lo <= math.log10(old.leak_area_fraction) <= a_hi
        assert st.LEAK_LOG10_LIMITS[0] <= lo < hi <= st.LEAK_LOG10_LIMITS[1]


@pytest.mark.parametrize("comp", list(LEAK_COMPONENTS.values()))
def test_detectable_bounds_only_raise_table_a1(comp):
    edges, lower = st.DETECTABLE_LEAK_LOG10_LOWER[comp]
    assert len(edges) == len(lower) + 1 and list(edges) == sorted(edges)
    for t in np.linspace(0.0, catalog.DURATION, 251):
        a_lo, a_hi = st.leak_log10_bounds(comp, t)
        lo, hi = st.generator_leak_log10_bounds(comp, t)
        assert lo >= a_lo and hi >= a_hi
        assert hi - lo >= st.LEAK_CAP_LOG10_WIDTH - 1e-12
    assert st.generator_leak_log10_bounds(comp, 500.0, "table-a1") == st.leak_log10_bounds(
        comp, 500.0
    )


def test_override_and_version_errors():
    with pytest.raises(ValueError, match="fail_open_fraction"):
        sample_settings(3, 0, overrides={"fail_open_fraction": 0.2})
    with pytest.raises(ValueError, match="leak_bounds"):
        sample_settings(3, 0, leak_bounds="v0")
    with pytest.raises(ValueError, match="leak_area_fraction"):
        sample_settings(3, 0, overrides={"leak_area_fraction": 10**-7})
    with pytest.raises(ValueError, match="anomaly_end_s"):
        sample_settings(8, 0, overrides={"anomaly_start_s": 1230.0})  # would end past 1250 s


# --- CLI ---------------------------------------------------------------------------------------
@pytest.mark.parametrize(
    "argv",
    [
        ["score", "--detector", "x.npz", "--classes", "99"],
        ["sweep", "--detector", "x.npz", "--out", "y.npz", "--seeds", "0"],
        ["bogus"],
    ],
)
def test_cli_bad_arguments_one_line(argv, capsys):
    with pytest.raises(SystemExit) as e:
        dt.main(argv)
    assert e.value.code == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "error" in err[0]


def test_cli_missing_sweep_file_one_line(tmp_path, capsys):
    assert dt.main(["table", "--sweep", str(tmp_path / "none.npz")]) == 1
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "none.npz" in err[0]


def test_cli_sweep_class_must_be_a_leak(tmp_path, capsys, small_detector):
    path = tmp_path / "det.npz"
    small_detector.save(path)
    code = dt.main(
        ["sweep", "--detector", str(path), "--out", str(tmp_path / "s.npz"), "--classes", "2"]
    )
    assert code == 1
    assert "not an internal leak" in capsys.readouterr().err
