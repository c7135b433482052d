"""simulate(): API, truth labels, every class's fault visible in valves and sensors."""

from __future__ import annotations

import json
import math
import subprocess
import sys

import numpy as np
import pytest

from propanom_sim import catalog, sample_settings, simulate
from propanom_sim.catalog import Component, FailureMode
from propanom_sim.twin.design import run_stroke_times
from propanom_sim.twin.simulate import SENSOR_NOISE_SIGMA

SEEDS = (3, 11)
VALVE_INDEX = {Component.SOV_TOW: 0, Component.SOV_HB: 1, Component.SOV_PT: 2, Component.LRV: 4}


@pytest.fixture(scope="module")
def trials():
    """Nominal and all 24 anomaly trials for each seed in SEEDS (noise on, as delivered)."""
    return {
        seed: {c: simulate(sample_settings(c, seed)) for c in range(catalog.N_CLASSES)}
        for seed in SEEDS
    }


def test_shapes_and_dtypes(trials):
    tr = trials[SEEDS[0]][21]
    n = catalog.N_SAMPLES
    assert tr.time.shape == (n,) and tr.time.dtype == np.float64
    assert tr.time[0] == 0.0 and tr.time[-1] == catalog.DURATION
    np.testing.assert_allclose(np.diff(tr.time), catalog.SAMPLE_PERIOD, rtol=1e-12)
    assert tr.sensors.shape == (n, len(catalog.CHANNELS)) and tr.sensors.dtype == np.float64
    assert tr.valve_position.shape == (n, 5)
    assert tr.valve_position.min() >= 0.0 and tr.valve_position.max() <= 1.0
    assert tr.valve_command.shape == (n, 5) and tr.valve_command.dtype == bool
    assert tr.lrv_lockup.shape == (n,) and tr.lrv_lockup.dtype == bool
    assert tr.labels.shape == (n,) and np.issubdtype(tr.labels.dtype, np.integer)
    assert tr.class_id == 21
    for t, valve, kind in tr.events:
        assert isinstance(t, float) and valve in catalog.VALVES
        assert kind in ("open", "close", "crack", "reseat", "lockup", "unlock")
    assert [e[0] for e in tr.events] == sorted(e[0] for e in tr.events)


def test_labels_match_window(trials):
    for seed in SEEDS:
        nom = trials[seed][0]
        assert math.isnan(nom.anomaly_start) and math.isnan(nom.anomaly_end)
        assert not nom.labels.any()
        for c in range(1, catalog.N_CLASSES):
            tr = trials[seed][c]
            inside = (tr.time >= tr.anomaly_start) & (tr.time <= tr.anomaly_end)
            assert inside.any(), (seed, c)
            assert (tr.labels[inside] == c).all() and (tr.labels[~inside] == 0).all()
            kind = catalog.class_by_id(c).duration
            if kind is catalog.Duration.TO_END:
                assert tr.anomaly_end == catalog.DURATION


def test_noise_is_seeded_and_small(trials):
    tr = trials[SEEDS[0]][0]
    resid = tr.sensors - tr.sensors_true
    np.testing.assert_allclose(resid.std(axis=0), SENSOR_NOISE_SIGMA, rtol=0.1)
    again = simulate(tr.settings)
    assert np.array_equal(again.sensors, tr.sensors)


def test_same_settings_same_arrays_in_another_process(trials):
    tr = trials[SEEDS[0]][8]
    code = (
        "import json,sys,hashlib; from propanom_sim import sample_settings, simulate; "
        "from propanom_sim.twin.settings import TrialSettings; "
        "s=TrialSettings.from_dict(json.loads(sys.stdin.read())); "
        "assert sample_settings(s.class_id, s.seed) == s; t=simulate(s); "
        "print(hashlib.sha256(t.sensors.tobytes()+t.valve_position.tobytes()).hexdigest())"
    )
    out = subprocess.run(
        [sys.executable, "-c", code],
        input=json.dumps(tr.settings.to_dict()),
        capture_output=True,
        text=True,
        check=True,
        timeout=120,
    )
    import hashlib

    mine = hashlib.sha256(tr.sensors.tobytes() + tr.valve_position.tobytes()).hexdigest()
    assert out.stdout.strip() == mine


def _window(tr):
    return (tr.time >= tr.anomaly_start) & (tr.time <= tr.anomaly_end)


def _check_fault_in_valves(tr) -> None:
    """Assert the catalog's valve signature of ``tr``'s class."""
    cls = catalog.class_by_id(tr.class_id)
    s = tr.settings
    v = VALVE_INDEX[cls.component]
    name = catalog.VALVES[v]
    win = _window(tr)
    pos = tr.valve_position[:, v]
    cmd = tr.valve_command[:, v]
    mode = cls.mode
    if mode is FailureMode.FAIL_CLOSED:
        assert (win & cmd & (pos == 0.0)).any(), "no sample commanded open but shut"
    elif mode is FailureMode.FAIL_OPEN:
        assert (win & ~cmd & (pos > 0.05)).any(), "no sample commanded closed but open"
    elif mode is FailureMode.INTERNAL_LEAKAGE:
        flow = np.abs(tr.valve_flow[:, v])
        closed = pos == 0.0
        assert (win & closed & (flow > 0.0)).any(), "no flow through the closed valve"
        assert (flow[closed & ~win] == 0.0).all(), "leak outside the window"
    elif mode in (FailureMode.SLOW_OPENING, FailureMode.SLOW_CLOSING):
        opening = mode is FailureMode.SLOW_OPENING
        # This run's stroke times: the unit's, scattered for the run (issue 20).
        base = run_stroke_times(s.design, s.seed)[0 if opening else 1][v]
        delay = s.slow_opening_delay_s if opening else s.slow_closing_delay_s
        strokes = [
            (t, x0, x1, dur)
            for t, valve, x0, x1, dur in tr.strokes
            if valve == name and (x1 > x0) == opening and t >= s.anomaly_start_s
        ]
        assert strokes, "the valve never strokes after the fault starts"
        for _t, x0, x1, dur in strokes:
            assert dur == pytest.approx(abs(x1 - x0) * (base + delay), rel=1e-9)
        before = [
            dur / abs(x1 - x0)
            for t, valve, x0, x1, dur in tr.strokes
            if valve == name and (x1 > x0) == opening and t < s.anomaly_start_s
        ]
        assert all(d == pytest.approx(base, rel=1e-9) for d in before)
    elif mode in (FailureMode.HIGH_CRACK, FailureMode.LOW_CRACK):
        _check_lrv_threshold(tr, "crack", s.lrv_anomalous_crack_pa, s.lrv_crack_pa)
    elif mode in (FailureMode.HIGH_RESEAT, FailureMode.LOW_RESEAT):
        _check_lrv_threshold(tr, "reseat", s.lrv_anomalous_reseat_pa, s.lrv_reseat_pa)
    elif mode is FailureMode.LOCKUP_FAILURE:
        locked = [(1100.0, 1125.0), (1200.0, 1250.0)]
        cracks = [
            t
            for t, valve, kind in tr.events
            if valve == "LRV" and kind == "crack" and any(a <= t < b for a, b in locked)
        ]
        assert cracks and min(cracks) >= s.anomaly_start_s, "LRV never cracks while locked"
    else:  # pragma: no cover
        raise AssertionError(mode)


def _check_lrv_threshold(tr, kind: str, anomalous: float, nominal: float) -> None:
    pressures = [
        (t, p)
        for (t, valve, k), p in zip(tr.events, tr.event_pressure, strict=True)
        if valve == "LRV" and k == kind and t not in (1125.0, tr.anomaly_start)
    ]
    after = [p for t, p in pressures if t >= tr.anomaly_start]
    before = [p for t, p in pressures if t < tr.anomaly_start]
    assert after, f"no {kind} after the fault starts"
    assert all(abs(p - anomalous) < 100.0 for p in after), (after, anomalous)
    assert all(abs(p - nominal) < 100.0 for p in before)


@pytest.mark.parametrize("class_id", range(1, catalog.N_CLASSES))
def test_fault_shows_in_valves(trials, class_id):
    for seed in SEEDS:
        _check_fault_in_valves(trials[seed][class_id])


@pytest.mark.parametrize("class_id", range(1, catalog.N_CLASSES))
def test_fault_shows_in_sensors(trials, class_id):
    """The noise-free sensors leave the fault-free run of the same seed by > 1/4 noise sigma
    (the smallest Table A.1 faults, SOV-PT slow opening by 25 ms, sit near the noise)."""
    sigma = np.asarray(SENSOR_NOISE_SIGMA)
    for seed in SEEDS:
        diff = np.abs(trials[seed][class_id].sensors_true - trials[seed][0].sensors_true) / sigma
        assert diff.max() > 0.25, (seed, class_id, diff.max(axis=0))
        before = trials[seed][class_id].time < trials[seed][class_id].anomaly_start
        assert diff[before].max() == 0.0


def test_method_validation(trials):
    with pytest.raises(ValueError, match="method"):
        simulate(trials[SEEDS[0]][0].settings, method="euler")
    with pytest.raises(ValueError, match="settings"):
        simulate({"class_id": 0})


def test_plot_trial_cli(tmp_path, capsys):
    from propanom_sim import plot

    out = tmp_path / "fig.png"
    assert plot.main(["--class", "2", "--seed", "1", "--out", str(out)]) == 0
    assert out.stat().st_size > 20_000
    assert out.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


@pytest.mark.parametrize(
    "argv",
    [
        ["--class", "99", "--seed", "1", "--out", "x.png"],
        ["--class", "2", "--seed", "-4", "--out", "x.png"],
        ["--class", "two", "--out", "x.png"],
        ["--class", "2", "--seed", "1"],
        ["--class", "2", "--seed", "1", "--out", "/nonexistent-dir/x.png"],
    ],
)
def test_plot_trial_cli_bad_input_is_one_line(argv, capsys):
    from propanom_sim import plot

    try:
        status = plot.main(argv)
    except SystemExit as exc:
        status = exc.code
    assert status != 0
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "error" in err and "Traceback" not in err
