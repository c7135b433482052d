"""Valve instruments and their causal features (propanom_sim.twin.instruments, valve_features)."""

from __future__ import annotations

import numpy as np
import pytest

from propanom_sim import catalog, sample_settings, simulate
from propanom_sim.catalog import VALVE_FEATURES, ValveEvent
from propanom_sim.twin.instruments import ValveTelemetry
from propanom_sim.twin.valve_features import (
    SLOPE_AGE_EDGES_S,
    SLOPE_FEATURES,
    ValveFeatureExtractor,
    fit_shift_bounds,
    fit_slope_bounds,
    limit_fractions,
    trial_valve_features,
)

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
        for name in (
            "sov_tow_uncommanded",
            "sov_hb_uncommanded",
            "lrv_uncommanded",
            "lrv_unlock_delay_excess",
        ):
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
        (19, "lrv_unlock_delay_excess", 0.5),  # fail closed over the unlock relief
        (22, "lrv_close_travel_excess", 1.0),
        (24, "lrv_reseat_shift", None),
    ],
)
def test_faults_show_in_their_feature(class_id, feature, lo):
    s = sample_settings(class_id=class_id, seed=5)
    f = trial_valve_features(simulate(s))[:, [col(n) for n in feature.split("|")]]
    f = np.abs(f).max(axis=1) if lo is not None else f[:, 0]  # uncommanded strokes are signed
    start = int(np.searchsorted(catalog.sample_times(), s.anomaly_start_s))
    before = f[:start]
    if lo is None:  # low reseat: at least 3x the nominal spread below the first reseat
        assert f[start:].min() < -3.0 * 2500.0
    else:
        assert np.abs(before).max() < 0.01
        assert f[start:].max() > lo


def test_an_uncommanded_stroke_is_signed_by_its_direction():
    """A valve commanded closed that opens reads > 0; one commanded open that closes, < 0."""
    opened = trial_valve_features(simulate(sample_settings(class_id=2, seed=3)))
    assert opened[:, col("sov_tow_uncommanded")].max() > 0.5
    assert opened[:, col("sov_tow_uncommanded")].min() == 0.0
    open_at = catalog.sample_times()[
        simulate(sample_settings(0, seed=2)).valve_position[:, 0] > 0.99
    ]
    s = sample_settings(class_id=1, seed=2, overrides={"anomaly_start_s": float(open_at[0]) + 0.1})
    closed = trial_valve_features(simulate(s))[:, col("sov_tow_uncommanded")]
    assert closed.min() < -0.5 and closed.max() == 0.0


def test_a_fail_closed_can_cover_the_first_open_command():
    """SOV-TOW's first open command comes at ~0.5 s: a fail-closed window may start before it."""
    starts = [sample_settings(class_id=1, seed=s).anomaly_start_s for s in range(40)]
    assert 0.0 <= min(starts) < 0.5
    early = next(s for s in range(40) if sample_settings(class_id=1, seed=s).anomaly_start_s < 0.5)
    f = trial_valve_features(simulate(sample_settings(class_id=1, seed=early)))
    assert f[:8, col("sov_tow_open_delay_excess")].max() > 0.2  # it did not open when commanded
    assert np.all(f[:, col("sov_tow_uncommanded")] == 0.0)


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
    for k in range(1200):
        sl = tel.sample_events(k)
        events = list(zip(tel.event_time[sl], tel.event_valve[sl], tel.event_kind[sl], strict=True))
        got = ex.push(
            tel.time[k],
            trial.sensors[k],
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


@pytest.fixture(scope="module")
def slope_limits():
    """Isolated-volume slope limits fitted on 24 nominal runs (seeds of no other use)."""
    runs = np.stack([trial_valve_features(simulate(sample_settings(0, s))) for s in range(40, 64)])
    return fit_shift_bounds(runs), fit_slope_bounds(runs)


def _slope_trips(features, limits) -> np.ndarray:
    f = limit_fractions(features, *limits)
    return f[:, [col(n) for n in SLOPE_FEATURES]].max(axis=1) > 1.0


def test_isolated_slopes_are_taken_only_while_the_volume_is_closed(nominal_runs):
    trial = nominal_runs[0]
    f = trial_valve_features(trial)
    tel = ValveTelemetry.from_trial(trial)
    for (_, _, valves), name in zip(catalog.ISOLATED_VOLUMES, SLOPE_FEATURES, strict=True):
        armed = f[:, col(name.replace("slope", "age"))] > 0
        closed = tel.closed_switch[:, [catalog.VALVES.index(v) for v in valves]].all(axis=1)
        assert 0.5 < armed.mean() and np.all(closed[armed])
        assert np.all(f[~armed, col(name)] == 0.0)
        # A closed volume's pressure only relaxes: a few kPa/s at most once settled.
        late = f[:, col(name.replace("slope", "age"))] > 240.0
        assert np.abs(f[late, col(name)]).max() < 8e3


@pytest.mark.parametrize(("class_id", "volume"), [(3, "tower"), (8, "bottle"), (13, "bottle")])
def test_an_internal_leak_shows_in_its_volumes_slope(class_id, volume, slope_limits):
    hits = 0
    for seed in range(3):
        s = sample_settings(class_id, seed)
        f = trial_valve_features(simulate(s))
        trips = _slope_trips(f, slope_limits)
        start = int(np.searchsorted(catalog.sample_times(), s.anomaly_start_s))
        assert not trips[:start].any()  # never before the leak
        hits += trips[start:].any()
    assert hits >= 2


def test_slope_limits_hold_on_fresh_nominal_runs(slope_limits):
    for s in range(70, 76):
        assert not _slope_trips(
            trial_valve_features(simulate(sample_settings(0, s))), slope_limits
        ).any()


def test_slope_limits_are_checked():
    f = np.zeros((3, len(VALVE_FEATURES)))
    shift = [[-1.0, 1.0], [-1.0, 1.0]]
    assert np.all(limit_fractions(f, shift)[:, [col(n) for n in SLOPE_FEATURES]] == 0.0)
    with pytest.raises(ValueError, match="slope_bounds must be"):
        limit_fractions(f, shift, [[None]])
    bins = len(SLOPE_AGE_EDGES_S)
    with pytest.raises(ValueError, match=r"must be \[low < high\]"):
        limit_fractions(f, shift, [[[2.0, 1.0]] * bins] * len(SLOPE_FEATURES))
