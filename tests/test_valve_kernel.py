"""The compiled valve-feature kernel: the plain-Python extractor's numbers, bit for bit, in
batch and live, on every class (issue 21, item 6)."""

from __future__ import annotations

import numpy as np
import pytest

import valve_features_oracle as oracle
from propanom_sim import catalog, sample_settings, simulate
from propanom_sim.twin.design import DEFAULT_DESIGN
from propanom_sim.twin.instruments import ValveTelemetry
from propanom_sim.twin.stroke_reference import StrokeReference
from propanom_sim.twin.valve_features import ValveFeatureExtractor, valve_features

VEHICLE = DEFAULT_DESIGN.perturbed(4711)


@pytest.fixture(scope="module")
def runs():
    """A trial of every class on the twin, and nominal and fault runs of another build."""
    out = [simulate(sample_settings(c, 40 + c)) for c in range(catalog.N_CLASSES)]
    out += [simulate(sample_settings(c, 7, design=VEHICLE)) for c in (0, 0, 17, 22, 23)]
    return out


@pytest.mark.parametrize("reference", ["prior", "vehicle"])
def test_the_kernel_gives_the_python_extractors_bits(runs, reference):
    ref = None if reference == "prior" else StrokeReference.from_design(VEHICLE)
    for trial in runs:
        telemetry = ValveTelemetry.from_trial(trial)
        log_new, log_old = [], []
        new = valve_features(telemetry, trial.sensors, ref, log=log_new)
        old = oracle.valve_features(telemetry, trial.sensors, ref, log=log_old)
        np.testing.assert_array_equal(new, old, err_msg=f"class {trial.class_id}")
        assert log_new == log_old


def test_live_pushes_equal_the_batch_run(runs):
    trial = runs[22]  # LRV slow closing: strokes, partial strokes, crack and reseat shifts
    telemetry = ValveTelemetry.from_trial(trial)
    log: list = []
    batch = valve_features(telemetry, trial.sensors)
    live = ValveFeatureExtractor(log=log)
    events = np.column_stack((telemetry.event_time, telemetry.event_valve, telemetry.event_kind))
    for k in range(telemetry.n_samples):
        got = live.push(
            telemetry.time[k],
            trial.sensors[k],
            telemetry.open_switch[k],
            telemetry.closed_switch[k],
            telemetry.commanded_open[k],
            bool(telemetry.lrv_lockup[k]),
            events[telemetry.sample_events(k)].tolist(),
        )
        assert np.array_equal(got, batch[k]), k
    assert log == oracle.measure_stages(telemetry, trial.sensors)
    live.reset()  # a fresh run starts from nothing
    first = live.push(
        telemetry.time[0], trial.sensors[0], telemetry.open_switch[0], telemetry.closed_switch[0],
        telemetry.commanded_open[0], bool(telemetry.lrv_lockup[0]),
        events[telemetry.sample_events(0)].tolist(),
    )  # fmt: skip
    assert np.array_equal(first, batch[0])
