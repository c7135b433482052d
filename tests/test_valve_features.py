"""Valve instruments and their causal features (propanom_sim.twin.instruments, valve_features)."""

from __future__ import annotations

import numpy as np
import pytest

from propanom_sim import catalog, sample_settings, simulate
from propanom_sim.catalog import VALVE_FEATURES, ValveEvent
from propanom_sim.twin.instruments import ValveTelemetry
from propanom_sim.twin.valve_features import ValveFeatureExtractor, trial_valve_features

TIMING = [i for i, n in enumerate(VALVE_FEATURES) if "excess" in n]


def col(name: str) -> int:
    return VALVE_FEATURES.index(name)


@pytest.fixture(scope="module")
def nominal_runs():
    return [simulate(sample_settings(class_id=0, seed=s)) for s in (3, 11, 29)]


def test_switch_states_follow_the_poppet(nominal_runs):
    for trial in nominal_runs:
        tel = ValveTelemetry.from_trial(trial)
        closed = trial.valve_position <= catalog.CLOSED_SWITCH_POSITION
        opened = trial.valve_position >= catalog.OPEN_SWITCH_POSITION
        # Switch changes lag the exact crossing by the 1 ms tick and jitter only.
        assert np.mean(tel.closed_switch == closed) > 0.999
        assert np.mean(tel.open_switch == opened) > 0.999
        assert np.all(np.diff(tel.event_time) >= 0)
        res = catalog.EVENT_RESOLUTION_S
        assert np.allclose(tel.event_time / res, np.round(tel.event_time / res), atol=1e-6)


def test_nominal_features_stay_near_zero(nominal_runs):
    for trial in nominal_runs:
        f = trial_valve_features(trial)
        assert f.shape == (catalog.N_SAMPLES, len(VALVE_FEATURES))
        assert np.all(f[:, TIMING] == 0.0)  # every stroke inside its acceptance band
        for name in ("sov_tow_uncommanded", "sov_hb_uncommanded", "lrv_uncommanded"):
            assert np.all(f[:, col(name)] == 0.0)
        assert np.all(f[:, col("lrv_partial_stroke")] == 0.0)


@pytest.mark.parametrize(
    ("class_id", "feature", "lo"),
    [
        (1, "sov_tow_open_delay_excess|sov_tow_uncommanded", 0.2),  # fail closed
        (4, "sov_tow_open_travel_excess", 0.02),
        (5, "sov_tow_close_travel_excess", 1.0),
        (12, "sov_pt1_uncommanded", 0.5),  # fail open
        (14, "sov_pt2_open_travel_excess", 0.02),
        (18, "lrv_uncommanded", 1.0),  # lockup failure
        (22, "lrv_close_travel_excess", 1.0),
        (24, "lrv_reseat_shift", None),
    ],
)
def test_faults_show_in_their_feature(class_id, feature, lo):
    s = sample_settings(class_id=class_id, seed=5)
    f = trial_valve_features(simulate(s))[:, [col(n) for n in feature.split("|")]].max(axis=1)
    start = int(np.searchsorted(catalog.sample_times(), s.anomaly_start_s))
    before = f[:start]
    if lo is None:  # low reseat: at least 3x the nominal spread below the first reseat
        assert f[start:].min() < -3.0 * 2500.0
    else:
        assert np.abs(before).max() < 0.01
        assert f[start:].max() > lo


def test_slow_opening_excess_is_the_injected_delay():
    s = sample_settings(class_id=4, seed=8)
    f = trial_valve_features(simulate(s))[:, col("sov_tow_open_travel_excess")]
    span = catalog.OPEN_SWITCH_POSITION - catalog.CLOSED_SWITCH_POSITION
    assert f[-1] == pytest.approx(span * s.slow_opening_delay_s, abs=3e-3)


def test_features_are_causal():
    trial = simulate(sample_settings(class_id=21, seed=2))
    tel = ValveTelemetry.from_trial(trial)
    full = trial_valve_features(trial)
    ex = ValveFeatureExtractor()
    ullage = trial.sensors[:, catalog.CHANNELS.index("ullage_pressure")]
    for k in range(1200):
        sl = tel.sample_events(k)
        events = list(zip(tel.event_time[sl], tel.event_valve[sl], tel.event_kind[sl], strict=True))
        got = ex.push(
            tel.time[k],
            ullage[k],
            tel.open_switch[k],
            tel.closed_switch[k],
            tel.commanded_open[k],
            bool(tel.lrv_lockup[k]),
            events,
        )
        np.testing.assert_array_equal(got, full[k])


def test_event_kinds_are_the_catalogs():
    tel = ValveTelemetry.from_trial(simulate(sample_settings(class_id=0, seed=1)))
    assert set(np.unique(tel.event_kind)) <= {int(k) for k in ValveEvent}
    # The LRV's relief logic is internal: no command events on the LRV.
    lrv = tel.event_valve == catalog.VALVES.index("LRV")
    kinds = set(tel.event_kind[lrv].tolist())
    assert not kinds & {ValveEvent.COMMAND_OPEN, ValveEvent.COMMAND_CLOSE}
