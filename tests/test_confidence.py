"""The operator state's confidence: an isotonic calibration that means what it says."""

from __future__ import annotations

import numpy as np
import pytest

from propanom_classify.confidence import (
    ConfidenceCalibration,
    expected_calibration_error,
    fit_confidence,
    named_samples,
    state_confidence,
)
from propanom_classify.studies.confidence_fit import fresh_plan, validation_plan
from propanom_sim import catalog


def test_the_calibration_makes_a_miscalibrated_probability_honest():
    rng = np.random.default_rng(3)
    p = rng.uniform(0.0, 1.0, 20000)
    right = rng.uniform(size=p.size) < np.sqrt(p)  # right far more often than p says
    calibration = fit_confidence(p[:10000], right[:10000], made_by="test")
    held_p, held_right = p[10000:], right[10000:]
    raw = expected_calibration_error(held_p, held_right)
    assert raw > 0.1
    assert expected_calibration_error(calibration(held_p), held_right) < 0.03
    assert np.all(np.diff(calibration(np.linspace(0, 1, 50))) >= 0)  # monotone
    assert ConfidenceCalibration.from_dict(calibration.to_dict()) == calibration


def test_expected_calibration_error_by_hand():
    conf = np.array([0.95, 0.95, 0.15, 0.15])
    right = np.array([True, False, False, False])
    # bin 9: |0.95 - 0.5| on 2 samples; bin 1: |0.15 - 0| on 2
    assert expected_calibration_error(conf, right) == pytest.approx((2 * 0.45 + 2 * 0.15) / 4)
    assert np.isnan(expected_calibration_error(np.zeros(0), np.zeros(0)))


@pytest.mark.parametrize(
    ("x", "y", "message"),
    [
        ((0.0, 1.0), (0.5,), "two equal"),
        ((1.0, 0.0), (0.1, 0.2), "non-decreasing"),
        ((0.0, 1.0), (0.1, 1.5), r"\[0, 1\]"),
    ],
)
def test_bad_knots_are_refused(x, y, message):
    with pytest.raises(ValueError, match=message):
        ConfidenceCalibration(x, y)
    with pytest.raises(ValueError, match="not a propanom-confidence"):
        ConfidenceCalibration.from_dict({"x": [0], "y": [0]})


def test_only_reported_classes_have_a_confidence_and_right_means_its_confusable_set():
    proba = np.full((4, catalog.N_CLASSES), 0.01)
    proba[:, 3] = 0.7
    state = np.array([0, -1, 3, 4])
    conf = state_confidence(state, proba, ConfidenceCalibration((0.0, 1.0), (0.0, 0.5)))
    assert np.isnan(conf[:2]).all() and conf[2] == pytest.approx(0.35)
    assert state_confidence(state, proba, None)[2] == pytest.approx(0.7)
    # Class 2 (SOV-TOW fail open) accepts its component's look-alikes (3, internal
    # leakage); a class named on a nominal run is wrong.
    assert 3 in catalog.confusable_set(2) and 4 in catalog.confusable_set(2)
    p, right, cls = named_samples([state, state], [proba, proba], [2, 0])
    np.testing.assert_array_equal(right, [True, True, False, False])
    np.testing.assert_array_equal(cls, [2, 2, 0, 0])
    assert p[0] == pytest.approx(0.7)


def test_the_fitting_set_is_the_studys_validation_split_and_fresh_seeds_are_not_it():
    val = validation_plan()
    assert len(val) == 420
    counts = np.bincount([c for c, _ in val], minlength=catalog.N_CLASSES)
    assert counts[0] == 60 and np.all(counts[1:] == 15)
    fresh = fresh_plan(55, per_class=2, nominal=3)
    assert len(fresh) == 2 * 24 + 3
    assert not {s for _, s in val} & {s for _, s in fresh}
