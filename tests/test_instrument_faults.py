"""Valve instrument faults (issue 22): the registry's limit-switch faults and valve telemetry
dropout, the twin's contact bounce, the switch checks, and the INSTRUMENT_FAULT state."""

from __future__ import annotations

import numpy as np
import pytest

from propanom_classify.instrument_faults import (
    NO_INSTRUMENT,
    TELEMETRY_LOST,
    instrument_at,
    instrument_names,
    instrument_of_names,
    instruments_of,
)
from propanom_sim import catalog, sample_settings, simulate
from propanom_sim.catalog import ValveEvent
from propanom_sim.twin import valve_kernel
from propanom_sim.twin.instruments import BOUNCE_MAX_S, ValveTelemetry
from propanom_sim.twin.valve_features import trial_valve_features

MAKES = {ValveEvent.OPEN_SWITCH_MAKE, ValveEvent.CLOSED_SWITCH_MAKE}
_CHECKS = slice(len(catalog.VALVE_FEATURES), None)


def _fault(valve: str, switch: str, mode: catalog.NovelMode) -> int:
    return catalog.switch_fault_id(valve, switch, mode)


def _switch_events(t: ValveTelemetry, valve: str, switch: str) -> tuple[np.ndarray, np.ndarray]:
    v = catalog.VALVES.index(valve)
    if switch == "open":
        kinds = (ValveEvent.OPEN_SWITCH_MAKE, ValveEvent.OPEN_SWITCH_BREAK)
    else:
        kinds = (ValveEvent.CLOSED_SWITCH_MAKE, ValveEvent.CLOSED_SWITCH_BREAK)
    sel = (t.event_valve == v) & np.isin(t.event_kind, kinds)
    return t.event_time[sel], t.event_kind[sel]


@pytest.fixture(scope="module")
def nominal():
    return simulate(sample_settings(0, 31))


def test_every_make_bounces_a_few_ms_and_the_features_debounce_it(nominal):
    """Each make is followed by at most BOUNCE_MAX_S of break/make pairs, 1 ms apart, and a
    make is never left broken by its bounce; the features are those of a perfect contact
    (tests/test_valve_kernel.py checks them against the oracle bit for bit)."""
    t = ValveTelemetry.from_trial(nominal)
    bounced = 0
    for v in range(len(catalog.VALVES)):
        for switch in ("open", "closed"):
            times, kinds = _switch_events(t, catalog.VALVES[v], switch)
            made_at = None
            for time, kind in zip(times, kinds, strict=True):
                if kind in MAKES:
                    if made_at is not None and time - made_at <= BOUNCE_MAX_S + 1e-9:
                        bounced += 1
                    else:
                        made_at = time
            # states follow the events: the last event of a switch is its state at the end
            if len(kinds):
                state = t.open_switch[-1, v] if switch == "open" else t.closed_switch[-1, v]
                assert state == (kinds[-1] in MAKES)
    assert bounced > 10  # the twin's contacts bounce
    checks = trial_valve_features(nominal, checks=True)[:, _CHECKS]
    assert not (checks > 0).any(), "a healthy run's switches never lie"
    # a sample inside a stroke (most: the LRV's quarter-second travels, 50 cycles a run)
    # finds the valve between its switches: pending, for that sample only
    assert 0 < (checks < 0).any(axis=1).mean() < 0.05


@pytest.mark.parametrize(
    "valve, switch, mode",
    [
        ("SOV-HB", "closed", catalog.NovelMode.SWITCH_BROKEN),
        ("SOV-TOW", "open", catalog.NovelMode.SWITCH_STUCK),
        ("SOV-PT1", "closed", catalog.NovelMode.SWITCH_CHATTER),
    ],
)
def test_a_faulty_switch_reads_wrong_and_its_check_names_it(valve, switch, mode):
    """Broken: never made after the start; stuck: always made; chatter: its made contact
    opens for 5-30 ms inside its window. The valve itself strokes as the fault-free run's
    (its commands and the other switch are untouched), and the switch check names it."""
    f = _fault(valve, switch, mode)
    trial = simulate(sample_settings(f, 5))
    clean = ValveTelemetry.from_trial(simulate(sample_settings(0, 5)))
    t = ValveTelemetry.from_trial(trial)
    start, end = trial.settings.anomaly_start_s, trial.settings.anomaly_end_s
    v = catalog.VALVES.index(valve)
    state = t.open_switch[:, v] if switch == "open" else t.closed_switch[:, v]
    after = trial.time > start + 0.01
    if mode is catalog.NovelMode.SWITCH_BROKEN:
        assert not state[after].any()
    elif mode is catalog.NovelMode.SWITCH_STUCK:
        assert state[after].all()
    else:
        times, _kinds = _switch_events(t, valve, switch)
        ctimes, _ = _switch_events(clean, valve, switch)
        extra = np.setdiff1d(np.round(times, 3), np.round(ctimes, 3))
        assert extra.size >= 2 and np.all((extra >= start) & (extra <= end + 0.05))
    other = "closed" if switch == "open" else "open"
    np.testing.assert_array_equal(
        _switch_events(t, valve, other)[0], _switch_events(clean, valve, other)[0]
    )
    checks = trial_valve_features(trial, checks=True)[:, _CHECKS]
    code = 1.0 if switch == "open" else 2.0
    lying = np.flatnonzero(checks[:, v] > 0)
    assert lying.size and np.all(checks[lying[0] :, v] == code)
    assert trial.time[lying[0]] >= start
    assert not (np.delete(checks[:, : len(catalog.VALVES)], v, axis=1) > 0).any()


def test_a_valve_telemetry_dropout_loses_the_messages_and_holds_the_features():
    trial = simulate(sample_settings(catalog.VALVE_TELEMETRY_DROPOUT_ID, 5))
    t = ValveTelemetry.from_trial(trial)
    lost = (trial.time >= trial.settings.anomaly_start_s) & (
        trial.time <= trial.settings.anomaly_end_s
    )
    np.testing.assert_array_equal(t.lost, lost)
    assert not np.isin(t.event_sample, np.flatnonzero(lost)).any()
    x = trial_valve_features(trial, checks=True)
    np.testing.assert_array_equal(x[:, -1], lost.astype(float))
    k = np.flatnonzero(lost)
    np.testing.assert_array_equal(
        x[k, : len(catalog.VALVE_FEATURES)], x[[k[0] - 1] * len(k), : len(catalog.VALVE_FEATURES)]
    )


def test_the_switch_checks_do_not_blame_the_switches_of_a_failing_valve():
    """A trained class of every failure mode of every component: no switch is said to lie
    (the pressures show the valve did what its switches say)."""
    for class_id in range(1, catalog.N_CLASSES):
        checks = trial_valve_features(simulate(sample_settings(class_id, 77)), checks=True)
        assert not (checks[:, _CHECKS][:, : len(catalog.VALVES)] > 0).any(), class_id


def test_instrument_values_round_trip_through_names():
    for v, valve in enumerate(catalog.VALVES):
        for s, switch in enumerate(catalog.SWITCHES):
            code = 3 * v + 1 + s
            assert instrument_names(code) == (valve, switch.value)
            assert instrument_of_names(valve, switch.value) == code
    assert instrument_names(TELEMETRY_LOST) == ("valve telemetry", "")
    assert instrument_of_names("valve telemetry", "") == TELEMETRY_LOST
    assert instrument_names(NO_INSTRUMENT) == ("", "") and instrument_of_names("", "") == -1
    with pytest.raises(ValueError, match="not a catalog valve"):
        instrument_of_names("SOV-XX", "open")
    checks = np.zeros((4, valve_kernel.N_CHECKS))
    checks[1, 2] = -1.0  # SOV-PT1 pending
    checks[2, 3] = 2.0  # SOV-PT2 closed switch lies
    checks[3, -1] = 1.0  # valve telemetry lost
    code, pending = instruments_of(checks)
    np.testing.assert_array_equal(code, [-1, -1, 3 * 3 + 2, TELEMETRY_LOST])
    np.testing.assert_array_equal(pending, [False, True, False, False])
    assert [instrument_at(c) for c in checks] == list(zip(code, pending, strict=True))


def test_instrument_faults_are_for_evaluation_only():
    with pytest.raises(ValueError, match="evaluation only"):
        catalog.require_trained(_fault("LRV", "open", catalog.NovelMode.SWITCH_BROKEN))


@pytest.mark.parametrize(
    "fault",
    [
        _fault("LRV", "closed", catalog.NovelMode.SWITCH_CHATTER),
        _fault("SOV-PT2", "open", catalog.NovelMode.SWITCH_STUCK),
        catalog.VALVE_TELEMETRY_DROPOUT_ID,
    ],
)
def test_an_instrument_fault_records_to_a_bag_and_reads_back(fault, tmp_path):
    """The bag carries what the ground system got: no ValveStates where the telemetry was
    lost, the faulty switch's events elsewhere; read back, the run gives the same features
    and switch checks as the simulated trial."""
    from propanom_sim.bag import bags, telemetry
    from propanom_sim.twin.valve_features import valve_features

    trial = simulate(sample_settings(fault, 9))
    instruments = ValveTelemetry.from_trial(trial)
    run = telemetry.encode_run(
        trial,
        "inst",
        seed=9,
        settings=trial.settings.to_dict(),
        start_ns=10**18,
        instruments=instruments,
    )
    n = bags.write_runs(tmp_path / "bag", [run])
    lost = 0 if instruments.lost is None else int(instruments.lost.sum())
    assert n == 1 + 3 * len(trial.time) - lost
    (back,) = bags.read_runs(tmp_path / "bag")
    got = valve_features(back.valve_telemetry, back.sensors, checks=True)
    np.testing.assert_array_equal(got, trial_valve_features(trial, checks=True))
    if lost:
        np.testing.assert_array_equal(back.valve_telemetry.lost, instruments.lost)
