"""A vehicle that is not the twin: the plant's design as a value, stroke scatter, the stroke
reference, the monitor's build-difference check and commissioning's refusals (issue 20)."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from propanom_classify import commissioning
from propanom_classify.commissioning import CommissioningError, commission
from propanom_classify.live import LiveMonitor
from propanom_classify.monitor import ALL_INPUTS, ReferenceMismatch, mismatch_lines
from propanom_classify.vehicle_runs import VehicleRun
from propanom_sim import TrialSettings, catalog, sample_settings, simulate
from propanom_sim.twin import plant_design as pd
from propanom_sim.twin.design import DEFAULT_DESIGN, PlantDesign, run_stroke_times
from propanom_sim.twin.instruments import ValveTelemetry
from propanom_sim.twin.stroke_reference import (
    BAND_FLOOR_S,
    StrokeReference,
    fit_stroke_reference,
    identified_design,
)
from propanom_sim.twin.valve_features import stroke_durations, trial_valve_features

VEHICLE = DEFAULT_DESIGN.perturbed(4711)
_TIMING = [i for i, n in enumerate(catalog.VALVE_FEATURES) if n.endswith("_excess")]


@pytest.fixture(scope="module")
def vehicle_nominal():
    """Eight nominal runs of a second build (strokes +-15 %)."""
    return [simulate(sample_settings(0, 900 + i, design=VEHICLE)) for i in range(8)]


def test_the_default_design_is_the_design_numbers_and_is_not_recorded():
    d = PlantDesign()
    assert d.valve_open_time_s == pd.VALVE_OPEN_TIME_S
    assert d.valve_cda_m2 == pd.VALVE_CDA_M2
    assert d.tank_external_ua_w_k == pd.TANK_EXTERNAL_UA_W_K
    assert d.is_default
    assert "design" not in sample_settings(3, 1).to_dict()


def test_a_design_round_trips_through_settings_and_yaml(tmp_path):
    s = sample_settings(14, 2, design=VEHICLE)
    back = TrialSettings.from_dict(s.to_dict())
    assert back == s and back.design == VEHICLE and not VEHICLE.is_default
    path = VEHICLE.save(tmp_path / "vehicle.yaml")
    assert PlantDesign.load(path) == VEHICLE
    (tmp_path / "part.yaml").write_text("valve_open_time_s: [0.06, 0.05, 0.05, 0.05, 0.25]\n")
    part = PlantDesign.load(tmp_path / "part.yaml")
    assert part.valve_open_time_s[0] == 0.06 and part.valve_cda_m2 == pd.VALVE_CDA_M2


@pytest.mark.parametrize(
    ("changes", "message"),
    [
        ({"valve_open_time_s": (0.05,) * 4}, "valve_open_time_s must be 5"),
        ({"valve_cda_m2": (1e-5, 1e-5, -1.0, 1e-5, 1e-3)}, "valve_cda_m2 must be positive"),
        ({"sensor_gain": (2.0,) * 7}, "sensor_gain must be within"),
        ({"valve_stroke_run_sd": 0.5}, "valve_stroke_run_sd must be at most"),
        ({"tank_external_ua_w_k": float("nan")}, "tank_external_ua_w_k must be a finite"),
    ],
)
def test_a_bad_design_is_refused_naming_the_field(changes, message):
    with pytest.raises(ValueError, match=message):
        dataclasses.replace(DEFAULT_DESIGN, **changes)


def test_an_unknown_design_field_is_refused(tmp_path):
    (tmp_path / "bad.yaml").write_text("valve_stroke_time: 0.05\n")
    with pytest.raises(ValueError, match="unknown plant design field"):
        PlantDesign.load(tmp_path / "bad.yaml")


def test_strokes_scatter_from_run_to_run_around_the_unit():
    t_open = np.array([run_stroke_times(VEHICLE, s)[0] for s in range(200)])
    unit = np.asarray(VEHICLE.valve_open_time_s)
    rel = t_open / unit - 1.0
    assert np.abs(rel).max() <= 3 * VEHICLE.valve_stroke_run_sd + 1e-12
    assert 0.015 < rel.std() < 0.025
    still = dataclasses.replace(VEHICLE, valve_stroke_run_sd=0.0)
    assert np.array_equal(run_stroke_times(still, 5)[0], unit)


def test_a_trial_runs_its_design():
    s = sample_settings(0, 11, design=VEHICLE)
    lrv = [st for st in simulate(s).strokes if st[1] == "LRV" and st[3] > st[2]]
    expected = run_stroke_times(VEHICLE, 11)[0][catalog.VALVES.index("LRV")]
    assert lrv and all(abs(st[4] - expected) < 1e-6 for st in lrv if st[3] - st[2] > 0.99)
    twin = simulate(sample_settings(0, 11))
    gain = np.asarray(VEHICLE.sensor_gain)
    off = np.asarray(VEHICLE.sensor_offset)
    trial = simulate(s, noise=False)
    np.testing.assert_allclose(trial.sensors, trial.sensors_true * gain + off)
    assert not np.allclose(trial.sensors_true, twin.sensors_true)


def test_the_design_prior_without_scatter_is_the_old_deadband():
    still = dataclasses.replace(DEFAULT_DESIGN, valve_stroke_run_sd=0.0)
    assert np.all(np.asarray(StrokeReference.from_design(still).band_s) == BAND_FLOOR_S)


def test_the_stroke_reference_identifies_a_vehicle_from_its_limit_switches(vehicle_nominal):
    runs = [(ValveTelemetry.from_trial(t), t.sensors) for t in vehicle_nominal]
    ref = fit_stroke_reference(stroke_durations(runs))
    design = identified_design(ref)
    for name in ("valve_open_time_s", "valve_close_time_s"):
        got, want = np.asarray(getattr(design, name)), np.asarray(getattr(VEHICLE, name))
        assert np.all(np.abs(got / want - 1.0) < 0.02), (name, got / want - 1.0)
    # Against the vehicle's own reference a nominal run shows no stroke excess; against the
    # twin's prior it does.
    fresh = simulate(sample_settings(0, 999, design=VEHICLE))
    assert np.all(trial_valve_features(fresh, ref)[:, _TIMING] == 0.0)
    assert np.any(trial_valve_features(fresh)[:, _TIMING] != 0.0)
    assert StrokeReference.from_dict(ref.to_dict()) == ref


def _inputs(trial, reference=None) -> np.ndarray:
    return np.concatenate([trial.sensors, trial_valve_features(trial, reference)], axis=1)


def test_a_build_difference_is_set_aside_and_said_a_failure_is_not(vehicle_nominal):
    ref = StrokeReference.from_design(DEFAULT_DESIGN)
    mismatch = ReferenceMismatch(ref)
    x = _inputs(vehicle_nominal[0])
    assert np.any(x[:, len(catalog.CHANNELS) :][:, _TIMING] != 0)
    masked = np.stack([mismatch.push(row) for row in x])
    assert np.all(masked[:, len(catalog.CHANNELS) :][:, _TIMING] == 0)
    lines = mismatch_lines(mismatch.found, ref)
    assert lines and all("commission it on this vehicle's nominal runs" in line for line in lines)
    assert any(line.split()[0] in catalog.VALVES for line in lines)
    # A slow opening on the twin (class 14: SOV-PT slow opening, >= 25 ms) stays visible.
    slow = simulate(sample_settings(14, 3))
    x = _inputs(slow)
    mismatch = ReferenceMismatch(ref)
    masked = np.stack([mismatch.push(row) for row in x])
    np.testing.assert_array_equal(masked, x)
    assert mismatch.found == []


def test_an_lrv_of_another_build_has_its_partial_strokes_set_aside_too():
    """A simmer (a nominal partial stroke) of an LRV that strokes off the reference is not
    judged by the reference's partial-stroke limit; on an LRV that strokes as the reference
    says, a run's first two partial strokes are a simmer and the third is judged. Live and
    batch agree."""
    ref = StrokeReference.from_design(DEFAULT_DESIGN)
    x = _inputs(simulate(sample_settings(0, 5)))
    open_travel = ALL_INPUTS.index("lrv_open_travel_excess")
    partial = ALL_INPUTS.index("lrv_partial_stroke")
    assert np.all(x[:, open_travel] == 0) and np.all(x[:, partial] == 0)
    reseat = ALL_INPUTS.index("lrv_reseat_shift")
    simmer = x.copy()
    simmer[900:, partial] = 0.55  # a simmer at sample 900, held after it
    simmer[1000:, partial] = 0.54  # and another
    simmer[1100:, partial] = 0.56  # a third partial stroke: no longer a simmer
    simmer[900:, reseat] = -12500.0  # its reseat, lower than a full stroke's
    slow_lrv = simmer.copy()
    slow_lrv[300:, open_travel] = 0.03  # the LRV opens 12 % slower than the reference, at 300
    for run, set_aside in ((slow_lrv, True), (simmer, False)):
        mismatch = ReferenceMismatch(ref)
        live = np.stack([mismatch.push(row) for row in run])
        assert mismatch.partial_set_aside is set_aside
        batch = ReferenceMismatch(ref)
        np.testing.assert_array_equal(batch.apply(run), live)
        assert bool(np.all(live[:, partial] == 0)) is set_aside
        if not set_aside:  # the first two partial strokes are a simmer, the third is judged
            assert np.all(live[:1100, partial] == 0) and np.all(live[1100:, partial] == 0.56)
            assert mismatch.simmers == batch.simmers == 3
        np.testing.assert_array_equal(live[:, reseat], run[:, reseat])  # the classifier's
        limits = batch.for_limits(live)  # what the valve checks see
        assert bool(np.all(limits[300:, reseat] == 0)) is set_aside
        live_limits = np.stack(
            [m.for_limits(m.push(row)) for m in [ReferenceMismatch(ref)] for row in run]
        )
        np.testing.assert_array_equal(live_limits[300:], limits[300:])
    # A partial stroke far longer than the LRV's travel out and back is no simmer: an LRV
    # that fails open leaves its seat for over a second.
    stuck = x.copy()
    stuck[900:, partial] = 1.4
    assert ReferenceMismatch(ref).simmer_s < 0.7
    kept = ReferenceMismatch(ref).apply(stuck)[:, partial]
    np.testing.assert_array_equal(kept, stuck[:, partial])
    assert mismatch.found == []
    mismatch = ReferenceMismatch(ref)
    mismatch.apply(slow_lrv)
    (line,) = mismatch_lines(mismatch.found, ref)
    assert (
        line.startswith("LRV open travel") and "partial strokes and reseats are not judged" in line
    )


def test_commissioning_refuses_bad_input(vehicle_nominal, tmp_path):
    with pytest.raises(CommissioningError, match="5 to 30 nominal runs, got 3"):
        commission(vehicle_nominal[:3], monitor=_NoMonitor())
    fault = simulate(sample_settings(5, 3, design=VEHICLE))
    with pytest.raises(CommissioningError, match="has a fault in it"):
        commission([*vehicle_nominal, fault], monitor=_NoMonitor())
    pair = ("run", np.zeros((catalog.N_SAMPLES, len(ALL_INPUTS))))
    with pytest.raises(CommissioningError, match="no limit-switch telemetry"):
        commission([*vehicle_nominal, pair], monitor=_NoMonitor())
    with pytest.raises(CommissioningError, match="runs given twice"):
        commission([*vehicle_nominal, vehicle_nominal[0]], monitor=_NoMonitor())
    partial = tmp_path / "map.yaml"
    partial.write_text("channels:\n  tower_pressure: {topic: /p, field: data}\n")
    with pytest.raises(CommissioningError, match="leaves out tower_temperature"):
        commission(vehicle_nominal, monitor=_NoMonitor(), channel_map=partial)
    # A run whose valve was slow (a fault its truth does not show) is named.
    slow = simulate(sample_settings(14, 4, design=VEHICLE))  # SOV-PT slow opening
    runs = commissioning.vehicle_runs(vehicle_nominal)
    runs.append(VehicleRun("slow-run", slow.sensors, ValveTelemetry.from_trial(slow)))
    with pytest.raises(CommissioningError, match="run slow-run: SOV-PT"):
        commission(runs, monitor=_NoMonitor())


def test_the_command_says_one_line_and_overwrites_nothing(tmp_path, capsys):
    card = tmp_path / "card.json"
    card.write_text("{}")
    assert commissioning.main([str(tmp_path / "no-bag"), "--out", str(card)]) == 1
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "exists" in err[0]
    assert card.read_text() == "{}"


class _NoMonitor:
    """A monitor that is never reached: commissioning refuses the runs before using it."""

    commissioning_runs = None


# ---------------------------------------------------------------------- end to end
@pytest.fixture
def small_monitor(small_card):
    from propanom_classify.monitor import load_monitor

    return load_monitor(small_card, say=lambda _: None)


def _quiet(_text: str) -> None:
    pass


def test_an_uncommissioned_monitor_says_so_and_names_no_valve_class(small_monitor):
    from propanom_classify.monitor import run_inputs

    trial = simulate(sample_settings(0, 921, design=VEHICLE))
    (a,) = small_monitor.assess([trial])
    assert a.vehicle_warnings, "the build difference is said"
    assert not (a.state > 0).any(), "no valve class on a nominal run of another build"
    live = LiveMonitor(small_monitor)
    _, x = run_inputs(trial)
    for k in range(600):
        state, *_ = live.push(k, x[k])
        assert state == a.state[k]
    said = live.vehicle_warnings
    assert said and set(said) <= set(a.vehicle_warnings)


def test_commissioning_identifies_the_vehicle_saves_loads_and_adds_runs(
    small_monitor, vehicle_nominal, tmp_path
):
    from propanom_classify.commissioning import save_card
    from propanom_classify.monitor import load_monitor

    runs = vehicle_nominal[:5]
    card = commission(runs, small_monitor, calib_trials=12, say=_quiet)
    for name in ("valve_open_time_s", "valve_close_time_s", "valve_cda_m2"):
        got, want = np.asarray(getattr(card.design, name)), np.asarray(getattr(VEHICLE, name))
        if name == "valve_cda_m2":  # SOV-PT1 and SOV-PT2 open together: their sum shows
            got, want = (
                np.r_[got[:2], got[2] + got[3], got[4]],
                np.r_[want[:2], want[2] + want[3], want[4]],
            )
        assert np.all(np.abs(got / want - 1.0) < 0.05), (name, got / want - 1.0)
    assert card.card["design"] == card.design.to_dict()
    (a,) = card.assess([simulate(sample_settings(0, 931, design=VEHICLE))])
    assert a.vehicle_warnings == []
    path = save_card(card, tmp_path / "vehicle.json")
    with pytest.raises(CommissioningError, match="exists"):
        save_card(card, path)
    loaded = load_monitor(path, say=_quiet)
    assert loaded.design == card.design and loaded.stroke_reference == card.stroke_reference
    assert [r.trial_id for r in loaded.commissioning_runs] == [
        r.trial_id for r in card.commissioning_runs
    ]
    trial = simulate(sample_settings(14, 932, design=VEHICLE))
    np.testing.assert_array_equal(loaded.assess([trial])[0].state, card.assess([trial])[0].state)
    # Two runs added later give the card commissioning on all seven at once gives.
    more = commission(vehicle_nominal[5:7], loaded, calib_trials=12, say=_quiet)
    at_once = commission(vehicle_nominal[:7], small_monitor, calib_trials=12, say=_quiet)
    for key in ("design", "stroke_reference", "alarm", "classifier_alarm", "shift_bounds"):
        assert more.card[key] == at_once.card[key], key
    with pytest.raises(CommissioningError, match="commissioned on already"):
        commission(vehicle_nominal[:1], loaded, calib_trials=12, say=_quiet)


def test_bags_record_the_design_and_commissioning_reads_them_back(tmp_path):
    from propanom_sim.batch import generate

    generate.generate(
        tmp_path / "set", 5, seed=3, classes=[0], shard_size=5, progress=False, design=VEHICLE
    )
    (bag,) = {p.parent for p in (tmp_path / "set").rglob("*.mcap")}
    runs = commissioning.vehicle_runs([bag])
    assert len(runs) == 5
    assert all(r.settings is not None and r.settings.design == VEHICLE for r in runs)
    again = simulate(runs[0].settings)
    np.testing.assert_allclose(runs[0].sensors, again.sensors, rtol=1e-6)
    assert runs[0].telemetry.event_time.size > 0


def test_the_vehicle_report_pools_the_vehicles_trials():
    from propanom_classify.metrics import operator_scores
    from propanom_classify.studies import vehicle_eval

    t = np.arange(4.0)
    # Vehicle a: fault 3 named right, one nominal quiet; vehicle b: fault 3 missed, nominal alarms.
    a = operator_scores(
        np.array([[0, 0, 3, 3], [0, 0, 0, 0]]), np.array([3, 0]), np.array([1.0, np.nan]), t
    )
    b = operator_scores(
        np.array([[0, 0, 0, 0], [0, -1, -1, -1]]), np.array([3, 0]), np.array([1.0, np.nan]), t
    )
    results = [
        {"vehicle": "0", "twin_only": b.to_dict(), "commissioned": a.to_dict()},
        {"vehicle": "1", "twin_only": b.to_dict(), "commissioned": b.to_dict()},
    ]
    pooled = vehicle_eval._pool(results, "commissioned")
    assert pooled["overall"]["alarmed"] == 0.5
    assert pooled["overall"]["first_class_confusable"] == 0.5
    assert pooled["nominal"]["n_alarmed"] == 1 and pooled["nominal"]["n_trials"] == 2
    assert "pooled (2 vehicles), commissioned | 50.0 % | 50.0 %" in vehicle_eval.summary(results)
    table = vehicle_eval.per_class_table(results)
    assert f"| 3 {catalog.class_by_id(3).name} | 0/2 / 0/2 | 1/2 / 1/2 |" in table
    assert "| nominal runs alarmed | 2/2 | 1/2 |" in table
