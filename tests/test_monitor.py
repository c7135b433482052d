"""The operator state: the rule, and batch ``assess`` equal to the live per-sample path."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from propanom_classify.confidence import ConfidenceCalibration
from propanom_classify.live import LiveMonitor
from propanom_classify.model import Classifier, LSTMNet
from propanom_classify.monitor import (
    INSTRUMENT_FAULT,
    MODEL_INPUTS,
    UNKNOWN,
    Monitor,
    StateMachine,
    classifier_score,
    nominal_inputs,
    run_inputs,
)
from propanom_classify.windows import WindowScheme
from propanom_detect import MDistanceDetector
from propanom_detect.alarm import AlarmRule
from propanom_sim import catalog, sample_settings, simulate


def proba_of(cls: int) -> np.ndarray:
    p = np.full(catalog.N_CLASSES, 0.01)
    p[cls] = 1.0
    return p / p.sum()


def test_state_machine_reports_a_debounced_class_only_under_alarm():
    sm = StateMachine(AlarmRule(threshold=1.0, persistence=2), debounce=3)
    steps = [
        (0.5, 5),  # no alarm: nominal whatever the classifier says
        (2.0, 5),
        (2.0, 5),  # alarm (persistence 2); class 5 seen 3 times: reported
        (0.1, 0),  # latched alarm; classifier says nominal: the reported class stays
        (0.1, 7),
        (0.1, 7),
        (0.1, 7),  # class 7 debounced: reported
    ]
    states = [sm.step(f, proba_of(c))[0] for f, c in steps]
    assert states == [0, 0, 5, 5, 5, 5, 7]


def test_alarm_without_a_class_is_unknown():
    sm = StateMachine(AlarmRule(threshold=1.0, persistence=1), debounce=2)
    assert sm.step(3.0, proba_of(0)) == (UNKNOWN, True)
    assert sm.step(0.0, proba_of(4)) == (UNKNOWN, True)  # class 4 seen once: not yet
    assert sm.step(0.0, proba_of(4)) == (4, True)


def test_classifier_rule_raises_the_alarm_too():
    rule = AlarmRule(threshold=1e9, persistence=1)  # detector never alarms
    sm = StateMachine(rule, debounce=1, classifier_rule=AlarmRule(threshold=1.5, persistence=2))
    assert classifier_score(proba_of(3)) > 1.5
    assert sm.step(0.0, proba_of(3))[1] is False  # one sample: persistence not met
    assert sm.step(0.0, proba_of(3)) == (3, True)


def test_an_alarm_of_the_band_check_alone_names_no_class():
    """Every trained class is a valve fault: a run only the band check finds off-nominal
    stays "unknown anomaly" until another part alarms too."""
    sm = StateMachine(AlarmRule(threshold=1.0, persistence=1), debounce=1)
    assert sm.step(0.2, proba_of(5), band_fraction=0.5) == (0, False)
    assert sm.step(0.2, proba_of(5), band_fraction=3.0) == (UNKNOWN, True)
    assert sm.step(0.2, proba_of(5), band_fraction=0.1) == (UNKNOWN, True)  # latched, unnamed
    assert sm.step(2.0, proba_of(5), band_fraction=0.1) == (5, True)  # the rest alarms: named
    # The classifier's own rule is evidence too.
    sm = StateMachine(
        AlarmRule(threshold=1.0, persistence=1), debounce=1, classifier_rule=AlarmRule(1.5, 2)
    )
    assert sm.step(0.2, proba_of(5), band_fraction=3.0) == (UNKNOWN, True)
    assert sm.step(0.2, proba_of(5), band_fraction=3.0) == (5, True)


@pytest.fixture(scope="module")
def monitor() -> Monitor:
    channels = catalog.CHANNELS
    det = MDistanceDetector(windows=(1, 20), strides=(1, 1), cutoff="per-channel", cutoff_folds=0)
    det.fit(nominal_inputs(range(900, 908), channels), channels=channels)
    torch.manual_seed(0)
    net = LSTMNet(n_channels=len(MODEL_INPUTS), hidden=(8, 6))
    x = nominal_inputs(range(900, 904), MODEL_INPUTS).reshape(-1, len(MODEL_INPUTS))
    net.set_normalization(x.mean(0), x.std(0))
    clf = Classifier(net, WindowScheme(), header={"inputs": list(MODEL_INPUTS)})
    bounds = [[-5000.0, 5000.0], [-15000.0, 15000.0]]  # wider than any nominal run
    return Monitor(
        clf,
        det,
        AlarmRule(threshold=1e6, persistence=3),  # 8 nominal runs: only the plumbing is tested
        shift_bounds=bounds,
        classifier_rule=AlarmRule(threshold=1.99, persistence=3),  # above an untrained net
    )


def test_assess_equals_the_live_path(monitor):
    """Batch and live give the same state, alarm and fraction at every sample.

    Both are causal, so the live loop over the first 800 samples (368 s) of runs whose
    faults start early is compared with the batch result of the whole runs.
    """
    n = 800
    settings = [
        sample_settings(class_id=0, seed=31),
        sample_settings(class_id=4, seed=31, overrides={"anomaly_start_s": 60.0}),
        sample_settings(class_id=2, seed=31, overrides={"anomaly_start_s": 150.0}),
    ]
    trials = [simulate(s) for s in settings]
    x = np.stack([run_inputs(t)[1] for t in trials])
    monitor = monitor.replace(confidence=ConfidenceCalibration((0.0, 1.0), (0.2, 0.9)))
    batch = monitor.assess_inputs(["nominal", "slow-opening", "fail-open"], x)
    torch.set_num_threads(1)
    for i, a in enumerate(batch):
        live = LiveMonitor(monitor)
        for k in range(n):
            state, proba, fraction, alarm = live.push(k, x[i, k])
            assert state == a.state[k], (a.trial_id, k)
            assert alarm == a.alarm[k]
            np.testing.assert_allclose(live.confidence, a.confidence[k], rtol=1e-5)  # NaN = NaN
            assert live.reason == a.reason[k], (a.trial_id, k)
            np.testing.assert_allclose(proba, a.proba[k], rtol=1e-5, atol=1e-7)  # float32 LSTM
            assert fraction == a.overall[k] or (np.isnan(fraction) and np.isnan(a.overall[k]))
    # Both faults show in the valve limit checks once exercised: the alarm is up, not before.
    for a, s in zip(batch[1:], settings[1:], strict=True):
        start = int(np.searchsorted(catalog.sample_times(), s.anomaly_start_s))
        assert not a.alarm[:start].any()
        assert a.alarm[-1]
        assert a.state[-1] != 0
        assert a.reason[-1].startswith("valve check: "), a.reason[-1]
        assert np.all(a.reason[~a.alarm] == "") and np.all(a.reason[a.alarm] != "")
        named = a.state > 0
        assert np.all((a.confidence[named] >= 0.2) & (a.confidence[named] <= 0.9))
        assert np.all(np.isnan(a.confidence[~named]))


def test_run_inputs_rejects_wrong_shapes():
    with pytest.raises(ValueError, match="inputs must be"):
        run_inputs(("r1", np.zeros((10, 7))))
    with pytest.raises(ValueError, match="Trial or a"):
        run_inputs(42)


def test_a_failing_transducer_is_a_sensor_fault_in_batch_and_live(monitor):
    """Stuck and dropped-out channels give the sensor-fault state, latched, naming the channel;
    the live path (a NaN sample included) equals the batch one."""
    from propanom_classify.monitor import NO_CHANNEL, SENSOR_FAULT
    from propanom_detect.sensor_checks import SensorChecks

    nominal = nominal_inputs(range(900, 908), catalog.CHANNELS)
    checks = SensorChecks().fit(nominal).calibrate(nominal)
    mon = monitor.replace(sensor_checks=checks)
    _, x = run_inputs(simulate(sample_settings(class_id=0, seed=40)))
    stuck, dropped = x.copy(), x.copy()
    stuck[300:, 4] = stuck[300, 4]
    dropped[200:204, 1] = np.nan
    batch = mon.assess_inputs(["clean", "stuck", "dropout"], np.stack([x, stuck, dropped]))
    clean, a_stuck, a_drop = batch
    assert (clean.state != SENSOR_FAULT).all() and (clean.sensor_channel == NO_CHANNEL).all()
    first = int(np.flatnonzero(a_stuck.state == SENSOR_FAULT)[0])
    assert 300 <= first <= 304 and (a_stuck.state[first:] == SENSOR_FAULT).all()
    assert a_stuck.sensor_channel[-1] == 4 and a_stuck.alarm[first:].all()
    assert a_drop.state[200] == SENSOR_FAULT and a_drop.sensor_channel[-1] == 1
    torch.set_num_threads(1)
    for run, a in ((stuck, a_stuck), (dropped, a_drop)):
        live = LiveMonitor(mon)
        for k in range(500):  # both are causal: the start of the run is enough
            state, _proba, _fraction, alarm = live.push(k, run[k])
            assert state == a.state[k] and alarm == a.alarm[k], (a.trial_id, k)
        assert live.sensor_channel == a.sensor_channel[-1]


def test_the_band_redline_raises_the_alarm_in_batch_and_live(monitor):
    """A monitor with the sensors' band redline: fast LO2 loading (an out-of-catalog fault no
    other part sees here) leaves the band and raises the alarm, a nominal run stays inside;
    the live path equals the batch one, and a run longer than the band is not refused."""
    from propanom_detect.redlines import BandRedlines

    LOX_FAST = catalog.NOVEL_PLANT_BASE + catalog.PLANT_FAULT_MODES.index(
        catalog.NovelMode.LOX_FAST
    )
    band = BandRedlines(persistence=1).fit(nominal_inputs(range(900, 908), catalog.CHANNELS))
    runs = [simulate(sample_settings(class_id=c, seed=41)) for c in (0, LOX_FAST)]
    x = np.stack([run_inputs(t)[1] for t in runs])
    e = band.excess(x[0, :, : len(catalog.CHANNELS)]).max(axis=-1)[0]
    band.margin = float(np.sort(e)[-4]) + 0.05  # the nominal run inside, with room
    mon = monitor.replace(band=band)
    with pytest.raises(TypeError, match="no part"):
        monitor.replace(bands=band)
    nominal, fast = mon.assess_inputs(["nominal", "lox-fast"], x)
    without = monitor.assess_inputs(["nominal", "lox-fast"], x)
    assert not nominal.alarm.any() and not without[1].alarm.any()
    # Only the band check is out, so the (untrained) classifier's classes are not reported.
    assert fast.alarm[-1] and (fast.state[fast.alarm] == UNKNOWN).all()
    first = int(np.argmax(fast.alarm))
    assert runs[1].time[first] >= runs[1].anomaly_start
    np.testing.assert_array_equal(
        mon.band_fraction(x) > 1.0,
        band.excess(x[..., : len(catalog.CHANNELS)]).max(-1) > band.margin,
    )
    torch.set_num_threads(1)
    live = LiveMonitor(mon)
    for k in range(first + 5):
        state, _proba, fraction, alarm = live.push(k, x[1, k])
        assert state == fast.state[k] and alarm == fast.alarm[k], k
        assert fraction == fast.overall[k] or (np.isnan(fraction) and np.isnan(fast.overall[k]))
    # Past the band's samples (a longer foreign run) the band says nothing, in both paths.
    longer = np.concatenate([x[:1], x[:1, -20:]], axis=1)
    assert np.isnan(mon.band_fraction(longer)[0, -20:]).all()
    assert np.isnan(mon.band_fraction_at(len(x[0]) + 3, x[0, 0]))


@pytest.mark.parametrize("seed", range(6))
def test_the_compiled_state_loop_is_the_state_machine(seed):
    """``state_kernel.run_states`` (batch) against ``StateMachine.step`` (live), sample for
    sample, on runs with NaN fractions, band alarms, a classifier rule, sensor faults,
    instrument faults and switch disagreements pending."""
    from propanom_classify.state_kernel import run_states

    rng = np.random.default_rng(seed)
    n = 400
    fraction = rng.gamma(0.6, 1.0, n)
    fraction[rng.uniform(size=n) < 0.05] = np.nan
    band = np.where(rng.uniform(size=n) < 0.5, rng.gamma(0.5, 1.5, n), np.nan)
    proba = rng.dirichlet(np.full(catalog.N_CLASSES, 0.3), n)
    blocks = rng.integers(1, catalog.N_CLASSES, n // 10).repeat(10)  # a class held 10 samples
    proba[np.arange(n), blocks] += rng.uniform(0.0, 2.0, n)
    proba[: n // 3, 0] += 3.0  # nominal likeliest early on
    proba /= proba.sum(-1, keepdims=True)
    sensor = np.full(n, -1)
    if seed % 2:
        sensor[rng.integers(n // 2, n)] = int(rng.integers(7))
    instrument = np.full(n, -1)
    if seed % 3 == 1:
        instrument[rng.integers(n // 2, n) :] = int(rng.integers(16))
    pending = rng.uniform(size=n) < 0.2
    clf = AlarmRule(threshold=1.6, persistence=2) if seed % 3 else None
    sm = StateMachine(AlarmRule(1.0, 3), debounce=3, classifier_rule=clf)
    live, latched, lying = [], [], []
    for f, p, c, b, i, w in zip(fraction, proba, sensor, band, instrument, pending, strict=True):
        live.append(sm.step(f, p, int(c), b, int(i), bool(w)))
        latched.append(sm.sensor_channel)
        lying.append(sm.instrument)
    state, alarm, channel, inst = run_states(
        fraction, band, classifier_score(proba), np.argmax(proba, -1), sensor, instrument,
        pending, 3, clf.threshold if clf else np.inf, clf.persistence if clf else 0, 3,
    )  # fmt: skip
    np.testing.assert_array_equal(state, [s for s, _ in live])
    np.testing.assert_array_equal(alarm, [a for _, a in live])
    np.testing.assert_array_equal(channel, latched)
    np.testing.assert_array_equal(inst, lying)
    assert alarm.any() and (state > 0).any()
    if seed % 6 == 4:  # an instrument fault and no sensor fault: the state names it
        assert (state == INSTRUMENT_FAULT).any() and (state[inst >= 0] == INSTRUMENT_FAULT).all()
    named = np.flatnonzero((state > 0) & pending)
    assert np.all(state[named] == state[named - 1])  # no class newly reported while pending
