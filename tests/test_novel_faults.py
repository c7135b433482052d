"""Out-of-catalog faults (issue 14): registry, simulation, physics, isolation from training.

The trained catalog (0..24) is untouched: a regression check compares trained-class trials with
digests computed from the code before the out-of-catalog faults existed.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import math
import platform

import numba
import numpy as np
import pytest

from propanom_sim import catalog, sample_settings, simulate
from propanom_sim.catalog import NOVEL, NovelMode
from propanom_sim.twin import settings as st
from propanom_sim.twin.plant_design import SENSOR_NOISE_SIGMA
from propanom_sim.twin.settings import TrialSettings, nominal_settings

SEEDS = (3, 11)
SIGMA = np.asarray(SENSOR_NOISE_SIGMA)
SENSOR_FAULTS = [f for f in NOVEL if f.kind == "sensor"]
PLANT_FAULTS = {NovelMode(f.mode): f.id for f in NOVEL if f.kind == "plant"}


@pytest.fixture(scope="module")
def nominal():
    return {seed: simulate(nominal_settings(seed)) for seed in SEEDS}


@pytest.fixture(scope="module")
def novel_trials():
    return {(f.id, seed): simulate(sample_settings(f.id, seed)) for f in NOVEL for seed in SEEDS}


# --- registry ----------------------------------------------------------------------------------


def test_registry_ids_names_and_lookup():
    ids = [f.id for f in NOVEL]
    assert len(ids) == len(set(ids)) == 35 + 6 + 31
    assert min(ids) >= 100 and max(ids) <= 254  # uint8 class_id on the graph, 255 = unknown
    assert catalog.N_CLASSES == 25 and len(catalog.CLASSES) == 25
    assert not set(ids) & set(range(catalog.N_CLASSES))
    for f in NOVEL:
        assert catalog.novel_by_id(f.id) is f and catalog.is_novel(f.id)
        assert catalog.class_name(f.id) == f.name and f.short_name
        assert f.kind in ("sensor", "plant", "instrument")
        assert f.mode in {m.value for m in NovelMode}
        assert (f.channel is not None) == (f.kind == "sensor")
        assert (f.valve is not None) == (f.kind == "instrument" and f.id < 180)
    for c, channel in enumerate(catalog.CHANNELS):
        for m, mode in enumerate(catalog.SENSOR_FAULT_MODES):
            f = catalog.novel_by_id(100 + 5 * c + m)
            assert (f.channel, f.mode) == (channel, mode.value)
            assert catalog.sensor_fault_id(channel, mode) == f.id
    assert catalog.novel_by_id(np.int64(141)).mode == "ullage external leak"
    for v, valve in enumerate(catalog.VALVES):
        for w, switch in enumerate(catalog.SWITCHES):
            for m, mode in enumerate(catalog.SWITCH_FAULT_MODES):
                f = catalog.novel_by_id(150 + 6 * v + 3 * w + m)
                assert (f.valve, f.switch, f.mode) == (valve, switch.value, mode.value)
                assert catalog.switch_fault_id(valve, switch, mode) == f.id
    assert catalog.novel_by_id(catalog.VALVE_TELEMETRY_DROPOUT_ID).name == "valve telemetry dropout"
    for bad in (0, 24, 99, 135, 146, 181, 255, True, "100"):
        assert not catalog.is_novel(bad)
        with pytest.raises(ValueError, match="out-of-catalog"):
            catalog.novel_by_id(bad)
    with pytest.raises(ValueError, match="class_id 103 is the out-of-catalog fault"):
        catalog.class_by_id(103)
    assert catalog.class_name(21) == "LRV slow opening"


def test_settings_of_novel_faults(nominal):
    for f in NOVEL:
        s = sample_settings(f.id, 3)
        assert s == sample_settings(f.id, 3) and s.is_novel and s.novel is f and s.anomaly is f
        base = nominal_settings(3)
        for name in st.RANGES:  # the fault is the only difference from the nominal trial
            assert getattr(s, name) == getattr(base, name)
        assert s.noise_seed == base.noise_seed
        back = TrialSettings.from_dict(json.loads(json.dumps(s.to_dict(), allow_nan=False)))
        assert back == s
        items = dict(s.anomaly_items())
        assert items["class_name"] == f.name and items["novel"] == "true"
        for name in st.NOVEL_MODE_PARAMETERS[NovelMode(f.mode)]:
            assert float(items[name]) == getattr(s, name)
        with pytest.raises(ValueError, match="class_id"):
            _ = s.trained_class
    # Trained-class settings carry no out-of-catalog fields in their dict (bags unchanged).
    assert not set(st.NOVEL_PARAMETERS) & set(sample_settings(8, 3).to_dict())


def test_novel_settings_validated():
    s = sample_settings(110, 3)  # bottle_pressure bias
    with pytest.raises(ValueError, match="sensor_bias"):
        dataclasses.replace(s, sensor_bias=1.0)  # 0.0001 sigma
    with pytest.raises(ValueError, match="leak_area_fraction must be NaN"):
        dataclasses.replace(s, leak_area_fraction=1e-3)
    with pytest.raises(ValueError, match="external_leak_cda_m2 must be NaN"):
        dataclasses.replace(sample_settings(8, 3), external_leak_cda_m2=1e-8)
    with pytest.raises(ValueError, match="anomaly_end_s must be 1250"):
        dataclasses.replace(s, anomaly_end_s=1000.0)
    leak = sample_settings(140, 3)
    with pytest.raises(ValueError, match="external_leak_cda_m2"):
        dataclasses.replace(leak, external_leak_cda_m2=-1e-8)
    with pytest.raises(ValueError, match="lox_rate_factor"):
        dataclasses.replace(sample_settings(144, 3), lox_rate_factor=1.2)  # "slow" must be < 1
    moved = sample_settings(113, 3, overrides={"anomaly_start_s": 500.0})  # noise burst
    base = sample_settings(113, 3)
    assert moved.anomaly_end_s - 500.0 == pytest.approx(base.anomaly_end_s - base.anomaly_start_s)
    with pytest.raises(ValueError, match="cannot override"):
        sample_settings(140, 3, overrides={"sensor_bias": 1.0})


def test_draws_inside_documented_ranges():
    for seed in range(8):
        for f in SENSOR_FAULTS:
            s = sample_settings(f.id, seed)
            sig = SIGMA[f.channel_index]
            mode = NovelMode(f.mode)
            dur = s.anomaly_end_s - s.anomaly_start_s
            if mode is NovelMode.BIAS:
                assert 3.0 <= abs(s.sensor_bias) / sig <= 20.0
            elif mode is NovelMode.DRIFT:
                assert 5.0 / 600.0 <= abs(s.sensor_drift_rate_per_s) / sig <= 20.0 / 120.0
            elif mode is NovelMode.NOISE_BURST:
                assert 3.0 <= s.sensor_noise_sigma / sig <= 10.0 and 20.0 <= dur <= 120.0
            elif mode is NovelMode.DROPOUT:
                assert 5.0 <= dur <= 60.0
        assert 10**-8.5 <= sample_settings(140, seed).external_leak_cda_m2 <= 10**-7.0
        assert 10**-6.0 <= sample_settings(141, seed).external_leak_cda_m2 <= 10**-5.0
        sag = sample_settings(142, seed)
        assert 2e6 <= sag.source_sag_pa <= 6e6 and 60.0 <= sag.source_sag_ramp_s <= 300.0
        assert 0.70 <= sample_settings(144, seed).lox_rate_factor <= 0.85
        assert 1.15 <= sample_settings(145, seed).lox_rate_factor <= 1.30


# --- every fault simulates, with the right labels -------------------------------------------


def test_every_novel_fault_simulates_with_labels(novel_trials):
    for (cid, _), tr in novel_trials.items():
        s = tr.settings
        assert tr.class_id == cid and tr.labels.dtype == np.int64
        window = (tr.time >= s.anomaly_start_s) & (tr.time <= s.anomaly_end_s)
        assert window.any()
        assert (tr.labels[window] == cid).all() and (tr.labels[~window] == 0).all()
        assert np.isfinite(tr.sensors_true).all()
        assert tr.audit["mass_relative_error"] < 1e-6
        assert tr.audit["energy_relative_error"] < 1e-6


# --- sensor faults: only the channel, only the window --------------------------------------


@pytest.mark.parametrize("fault", SENSOR_FAULTS, ids=lambda f: f.short_name.replace(" ", "-"))
def test_sensor_fault_changes_only_its_channel_in_its_window(novel_trials, nominal, fault):
    for seed in SEEDS:
        tr, nom = novel_trials[(fault.id, seed)], nominal[seed]
        s, c = tr.settings, fault.channel_index
        assert np.array_equal(tr.sensors_true, nom.sensors_true)  # the plant is untouched
        assert np.array_equal(tr.valve_position, nom.valve_position)
        window = tr.labels == fault.id
        others = np.ones(tr.sensors.shape, dtype=bool)
        others[window, c] = False
        assert np.array_equal(tr.sensors[others], nom.sensors[others])
        x, x0, t = tr.sensors[window, c], nom.sensors[window, c], tr.time[window]
        mode = NovelMode(fault.mode)
        if mode is NovelMode.DROPOUT:
            assert np.isnan(x).all() and np.isfinite(tr.sensors[others]).all()
            continue
        assert np.isfinite(tr.sensors).all()
        d = x - x0
        if mode is NovelMode.BIAS:
            np.testing.assert_allclose(d, s.sensor_bias, rtol=1e-6, atol=1e-9 * abs(x0).max())
        elif mode is NovelMode.DRIFT:
            want = s.sensor_drift_rate_per_s * (t - s.anomaly_start_s)
            np.testing.assert_allclose(d, want, rtol=0, atol=1e-9 * abs(x0).max())
        elif mode is NovelMode.STUCK:
            k0 = int(np.argmax(window))
            assert (x == nom.sensors[k0 - 1, c]).all()
        elif mode is NovelMode.NOISE_BURST:
            assert abs(d.std() / s.sensor_noise_sigma - 1.0) < 0.35 and abs(d.mean()) < d.std()
        # Visible: at least a few noise sigmas somewhere in the window (drift: where it grew).
        assert np.abs(d).max() > 3.0 * SIGMA[c]


def test_sensor_fault_without_noise_still_applies():
    s = sample_settings(110, 3)
    quiet = simulate(s, noise=False)
    window = quiet.labels == 110
    d = quiet.sensors[:, 2] - quiet.sensors_true[:, 2]
    assert np.allclose(d[window], s.sensor_bias) and (d[~window] == 0).all()


# --- plant faults: audit and the physics they should change --------------------------------


def _before_start_identical(tr, nom):
    before = tr.time < tr.settings.anomaly_start_s
    assert before.any()
    assert np.array_equal(tr.sensors_true[before], nom.sensors_true[before])


def _next_event(trials, after: float, valves: tuple[str, ...]) -> float:
    times = [t for tr in trials for t, v, _ in tr.events if t > after and v in valves]
    return min(times, default=1250.0)


@pytest.mark.parametrize("seed", (1, 2, 3, 4))
def test_bottle_leak_drains_the_bottle_and_leaves_the_audit_closed(seed):
    nom = simulate(nominal_settings(seed))
    tr = simulate(sample_settings(PLANT_FAULTS[NovelMode.BOTTLE_LEAK], seed))
    _before_start_identical(tr, nom)
    a = tr.audit
    assert a["mass_leaked_kg"] > 0 and a["enthalpy_leaked_j"] > 0
    assert a["mass_relative_error"] < 1e-9 and a["energy_relative_error"] < 1e-9
    assert nom.audit["mass_leaked_kg"] == 0
    # Until either run's SOV-HB acts again, the Bottle pressure falls faster than the
    # fault-free twin's, ever more (the difference grows monotonically).
    t0 = tr.settings.anomaly_start_s
    span = (tr.time > t0) & (tr.time <= _next_event([tr, nom], t0, ("SOV-HB",)))
    gap = nom.sensors_true[span, 2] - tr.sensors_true[span, 2]
    assert span.sum() >= 5 and (gap > 0).all() and (np.diff(gap) > 0).all()
    # The leaked helium is what the source supplied beyond what is stored and vented.
    assert a["mass_in_kg"] - a["mass_vented_kg"] - (
        a["mass_stored_final_kg"] - a["mass_stored_initial_kg"]
    ) == pytest.approx(a["mass_leaked_kg"], rel=1e-6)


@pytest.mark.parametrize("seed", (1, 2, 3, 4))
def test_ullage_leak_lowers_the_ullage_and_the_lrv_vents_less(seed):
    nom = simulate(nominal_settings(seed))
    tr = simulate(sample_settings(PLANT_FAULTS[NovelMode.ULLAGE_LEAK], seed))
    _before_start_identical(tr, nom)
    a = tr.audit
    assert a["mass_leaked_kg"] > 0 and a["mass_relative_error"] < 1e-9
    assert a["energy_relative_error"] < 1e-9
    t0 = tr.settings.anomaly_start_s
    span = (tr.time > t0) & (tr.time <= _next_event([tr, nom], t0, ("LRV", "SOV-PT1", "SOV-PT2")))
    gap = nom.sensors_true[span, 4] - tr.sensors_true[span, 4]
    assert span.sum() >= 5 and (gap > 0).all() and (np.diff(gap) > 0).all()
    assert a["mass_vented_kg"] < nom.audit["mass_vented_kg"]  # the leak relieves the tank too
    vented = np.trapezoid(tr.valve_flow[:, 4], tr.time)  # the LRV alone, not the leak
    assert vented == pytest.approx(a["mass_vented_kg"], rel=0.1)


@pytest.mark.parametrize("seed", (1, 2, 3))
def test_source_sag_lowers_the_source_and_slows_the_tower_refill(seed):
    nom = simulate(nominal_settings(seed))
    s = sample_settings(PLANT_FAULTS[NovelMode.SOURCE_SAG], seed)
    tr = simulate(s)
    _before_start_identical(tr, nom)
    a = tr.audit
    assert a["mass_relative_error"] < 1e-9 and a["energy_relative_error"] < 1e-9
    ramp_end = min(s.anomaly_start_s + s.source_sag_ramp_s, 1250.0)
    drop = s.source_sag_pa * (ramp_end - s.anomaly_start_s) / s.source_sag_ramp_s
    assert a["source_pressure_final_pa"] == pytest.approx(s.source_pressure_pa - drop, rel=1e-9)
    assert nom.audit["source_pressure_final_pa"] == s.source_pressure_pa
    # Once SOV-TOW refills the Tower, it does so from a lower source: the Tower fills slower
    # (or never reaches its band top), and less helium comes in.
    opens = [
        t for t, v, k in tr.events if v == "SOV-TOW" and k == "open" and t >= s.anomaly_start_s
    ]
    after = tr.time >= opens[0]
    gap = nom.sensors_true[after, 0] - tr.sensors_true[after, 0]
    assert gap.max() > 10 * SIGMA[0] and gap.mean() > 0
    assert a["mass_in_kg"] < nom.audit["mass_in_kg"]


def test_sov_pt1_fails_closed_alone(nominal):
    for seed in SEEDS:
        nom = nominal[seed]
        tr = simulate(sample_settings(PLANT_FAULTS[NovelMode.PT1_FAIL_CLOSED], seed))
        _before_start_identical(tr, nom)
        after = tr.time > tr.settings.anomaly_start_s + 0.1  # past a closing stroke
        assert tr.valve_command[after, 2].any()  # SOV-PT1 is commanded open ...
        assert (tr.valve_position[after, 2] == 0).all()  # ... and stays shut
        assert (tr.valve_flow[after, 2] == 0).all()
        assert tr.valve_position[after, 3].max() == 1.0  # SOV-PT2 works
        assert tr.audit["mass_relative_error"] < 1e-9
        # Half the pressurant area: the SOV-PTs are commanded open longer than nominal.
        late = tr.time > tr.settings.anomaly_start_s
        assert tr.valve_command[late, 3].sum() > nom.valve_command[late, 3].sum()


@pytest.mark.parametrize("mode", (NovelMode.LOX_SLOW, NovelMode.LOX_FAST))
def test_lox_loading_rate_changes_the_level_slope(nominal, mode):
    for seed in SEEDS:
        nom = nominal[seed]
        s = sample_settings(PLANT_FAULTS[mode], seed)
        tr = simulate(s)
        _before_start_identical(tr, nom)
        t0 = s.anomaly_start_s
        span = (tr.time > t0 + 1.0) & (tr.time < min(t0 + 100.0, s.lox_fill_end_s - 1.0))
        slope = np.diff(tr.sensors_true[span, 6]).mean()
        slope0 = np.diff(nom.sensors_true[span, 6]).mean()
        assert slope / slope0 == pytest.approx(s.lox_rate_factor, rel=1e-6)
        assert tr.audit["mass_relative_error"] < 1e-9
        assert tr.audit["energy_relative_error"] < 1e-9
        level, level0 = tr.sensors_true[:, 6], nom.sensors_true[:, 6]
        if mode is NovelMode.LOX_SLOW:  # still below the nominal level when loading ends
            k = int(np.searchsorted(tr.time, 1100.0)) - 1  # the last sample of loading
            assert level[k] < level0[k] - 0.05
        else:  # reaches the same target earlier
            k = int(np.searchsorted(tr.time, s.lox_fill_end_s - 20.0))
            assert level[k] > level0[k] + 0.01
            assert level[-1] == pytest.approx(level0[-1], rel=1e-9)


def test_plant_faults_match_the_reference_integrator():
    # The sag is the one time-varying boundary (the source pressure is a state); the leaks
    # and the rest are checked against the reference in the session that built them.
    for mode in (NovelMode.SOURCE_SAG,):
        s = sample_settings(PLANT_FAULTS[mode], 3)
        fast, ref = simulate(s), simulate(s, method="reference")
        rel = np.abs(fast.sensors_true - ref.sensors_true) / np.abs(ref.sensors_true)
        assert rel.max() < 5e-3
        assert [e[1:] for e in fast.events] == [e[1:] for e in ref.events]
        assert ref.audit["mass_relative_error"] < 1e-6


# --- trained classes unchanged -----------------------------------------------------------------

#: sha256 (first 16 hex) over sensors, sensors_true, valve_position, valve_flow, labels,
#: valve_command, lrv_lockup, event_pressure, events and strokes of simulate(sample_settings(c,
#: seed)) for c = 0..24, computed from commit d073859 (before out-of-catalog faults) with numba
#: 0.68.1, numpy 2.4.6 on x86_64 (/tmp/helperF/hashes.py in that session). Class 19 changed on
#: purpose on 2026-12-18 (its window now covers the relief at unlock; issue 13): its two
#: digests are from that commit; the other 24 per seed are still d073859's.
HEAD_DIGESTS = {
    3: "3166606992d3900e 66bef1ca37b45c1b ee18eafeaec3f4a8 5508fc9871e5f029 b27d5ab3f32aa779 "
    "68d733b07ffecd70 bb90f1916478a3dc 3b86470c3c651ff1 511bda39f0fcb4fd bec2c0cb01da5742 "
    "1286648296cff150 7078044bcac7061d 3880d4380a77fd78 897e8e18fb58f1ad a556e4d938a351d9 "
    "1ff53463ac9bd5f1 21d02cd4c2e7ac22 94246a6d08d01a3d 88a6be572462f53d 4ea2adfc8e771923 "
    "d334e03380e554ef c14178fa66a64573 eeec042ece3f934b 972e26f25d57ac75 68f56f1864a5d485",
    11: "8c866ffd0b4e9e3c 006fff58680017d3 89437a651180d4e6 2eabbccedf6b0cc6 305f2184c5f4614a "
    "b9e1a830ad1d088d af67f7d9da8b0065 739750e7dc113147 21223da721246d44 6aba2ce162cd8c51 "
    "0d64d19ff1b5e7ef 2a80095d8b498199 3b8fb4f37028bfe3 d33eaead4c025cf4 337e35fab3b2a948 "
    "9a4f325459c8bf2c 9a793d3a9c57ecc2 eb7ba3e4990d041c 963b74129784ac99 cd44b09c840aa8f4 "
    "9444dc2373f380b0 b4a385d74ca7bcb3 f9a246c309b37ff6 2c668f4952643109 d476fa90ba049a76",
}


def _digest(tr) -> str:
    h = hashlib.sha256()
    for a in (
        tr.sensors,
        tr.sensors_true,
        tr.valve_position,
        tr.valve_flow,
        tr.labels,
        tr.valve_command,
        tr.lrv_lockup,
        tr.event_pressure,
    ):
        h.update(np.ascontiguousarray(a).tobytes())
    h.update(repr(tr.events).encode())
    h.update(repr(tr.strokes).encode())
    return h.hexdigest()[:16]


@pytest.mark.skipif(
    (numba.__version__, np.__version__, platform.machine()) != ("0.68.1", "2.4.6", "x86_64"),
    reason="digests recorded with numba 0.68.1, numpy 2.4.6 on x86_64",
)
def test_trained_classes_bit_identical_to_before():
    """With the valves' run-to-run stroke scatter off (issue 20 turned it on, which moves every
    stroke on purpose), every trained class is the bytes it was."""
    import dataclasses

    from propanom_sim.twin.design import DEFAULT_DESIGN

    still = dataclasses.replace(DEFAULT_DESIGN, valve_stroke_run_sd=0.0)
    for seed, text in HEAD_DIGESTS.items():
        got = [
            _digest(simulate(sample_settings(c, seed, design=still)))
            for c in range(catalog.N_CLASSES)
        ]
        assert got == text.split(), seed


# --- never in training, datasets or model selection ---------------------------------------------


def test_training_entry_points_refuse_novel_ids(tmp_path):
    from propanom_classify.dataset import DatasetError, DatasetWriter
    from propanom_classify.studies import study_data
    from propanom_sim.batch import generate

    msg = "novel faults are for evaluation only"
    with pytest.raises(ValueError, match=f"class_id 141 .*{msg}"):
        catalog.require_trained(141)
    assert catalog.require_trained(np.int64(24)) == 24
    with pytest.raises(ValueError, match=r"0\.\.24"):
        catalog.require_trained(25)
    with pytest.raises(ValueError, match=f"class_id 103 .*{msg}"):
        generate.plan_trials(10, 0, [0, 103])
    with pytest.raises(ValueError, match=f"class_id 140 .*{msg}"):
        study_data.class_plan(10, 0, classes=[0, 140])
    with pytest.raises(ValueError, match=f"class_id 145 .*{msg}"):
        study_data.build(tmp_path / "study", [("t0", 145, 1)])
    tr = simulate(sample_settings(140, 3))
    with DatasetWriter(tmp_path / "ds", 2, catalog.N_SAMPLES) as w:
        with pytest.raises(DatasetError, match=f"class_id 140 .*{msg}"):
            w.add_trial(tr, trial_id="leak", seed=3)
        with pytest.raises(DatasetError, match=f"class_id 140 .*{msg}"):  # labels alone
            w.add_trial(dataclasses.replace(tr, class_id=0), trial_id="leak", seed=3)
        w.add_trial(simulate(sample_settings(0, 3)), trial_id="nominal", seed=3)
    assert issubclass(DatasetError, ValueError)
    # The generator's defaults never include them.
    assert {p.class_id for p in generate.plan_trials(200, 0)} == set(range(catalog.N_CLASSES))


def test_training_refuses_a_dataset_holding_a_novel_trial(tmp_path):
    from propanom_classify.dataset import Dataset, DatasetError
    from propanom_classify.training import train
    from synthetic import write_synthetic_dataset

    path = tmp_path / "tiny"
    write_synthetic_dataset(path, trials_per_class=2, n_samples=40, classes=(0, 2))
    trials = json.loads((path / "trials.json").read_text())
    trials[1]["class_id"] = 142  # smuggled in by hand
    (path / "trials.json").write_text(json.dumps(trials))
    with pytest.raises(DatasetError, match=r"class_id 142 .*evaluation only"):
        Dataset.open(path)
    cfg = train.TrainConfig(dataset=str(path), out=str(tmp_path / "m.pt"), epochs=1, threads=1)
    with pytest.raises(ValueError, match=r"class_id 142 .*evaluation only"):
        train.train(cfg)


# --- on the graph ------------------------------------------------------------------------------


def test_trial_info_and_truth_carry_the_novel_id_and_name():
    from propanom_sim.bag import telemetry
    from propanom_sim.ros import interfaces

    s = sample_settings(143, 3)
    tr = simulate(s)
    run = telemetry.encode_run(tr, "novel", seed=3, settings=s.to_dict(), start_ns=0)
    store = interfaces.typestore()
    info = store.deserialize_cdr(run.trial_info, interfaces.TRIAL.msgtype)
    assert info.class_id == 143 and info.class_name == "SOV-PT1 fail closed alone"
    assert math.isclose(info.anomaly_start, s.anomaly_start_s)
    k = int(np.argmax(tr.labels == 143))
    truth = store.deserialize_cdr(run.truth[k], interfaces.TRUTH.msgtype)
    assert truth.class_id == 143 and truth.class_name == info.class_name
    first = store.deserialize_cdr(run.truth[0], interfaces.TRUTH.msgtype)
    assert first.class_id == 0 and first.class_name == "nominal"
