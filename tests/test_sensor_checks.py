"""Sensor validation checks (propanom_detect.sensor_checks) and the monitor's sensor-fault state."""

from __future__ import annotations

import numpy as np
import pytest

from propanom_detect import sensor_checks as sc
from propanom_sim import catalog, sample_settings, simulate
from propanom_sim.twin.simulate import SENSOR_NOISE_SIGMA


@pytest.fixture(scope="module")
def runs():
    nominal = np.stack([simulate(sample_settings(0, 800 + s)).sensors for s in range(10)])
    fault = simulate(sample_settings(12, 820)).sensors  # SOV-PT fail open: the plant's
    return nominal, fault


@pytest.fixture(scope="module")
def checks(runs):
    nominal, fault = runs
    return sc.SensorChecks().fit(nominal[:8]).calibrate(np.concatenate([nominal[:8], fault[None]]))


def test_noise_sigma_is_the_transducers(checks):
    np.testing.assert_allclose(checks.noise_sigma_, SENSOR_NOISE_SIGMA, rtol=0.15)


def test_healthy_runs_pass_and_each_failure_names_its_channel(runs, checks):
    nominal, _fault = runs
    assert not (checks.flags(nominal[8:]) > 0).any()
    sig = np.asarray(SENSOR_NOISE_SIGMA)
    for c in range(len(catalog.CHANNELS)):
        for kind, code in (("stuck", sc.STUCK), ("dropout", sc.DROPOUT), ("bias", sc.STEP)):
            x = nominal[9].copy()
            if kind == "stuck":
                x[1000:, c] = x[1000, c]
            elif kind == "dropout":
                x[1000:1005, c] = np.nan
            else:
                x[1000:, c] += 40 * sig[c]
            at, channel = checks.first_fault(x)
            assert channel[0] == c, (kind, c)
            assert 1000 <= at[0] <= 1004, (kind, c, at[0])
            assert checks.flags(x)[0, at[0], c] == code


def test_stream_equals_batch_and_card_round_trip(runs, checks):
    nominal, _ = runs
    x = nominal[9, :400].copy()
    x[100:110, 2] = np.nan
    x[200:, 4] = x[200, 4]
    x[300:330, 0] += np.random.default_rng(0).standard_normal(30) * 30 * SENSOR_NOISE_SIGMA[0]
    again = sc.SensorChecks.from_dict(checks.to_dict())
    batch = checks.flags(x)[0]
    stream = again.stream()
    live = np.stack([stream.push(v) for v in x])
    np.testing.assert_array_equal(live, batch)
    assert {sc.DROPOUT, sc.STUCK} <= set(np.unique(batch))


@pytest.mark.parametrize("kwargs", [{"stuck_samples": 1}, {"noise_window": 0}])
def test_bad_settings_are_refused(kwargs):
    with pytest.raises(ValueError, match=next(iter(kwargs))):
        sc.SensorChecks(**kwargs)
