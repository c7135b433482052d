"""Metrics: hand-computed scores, the post-failure correction, first reports."""

from __future__ import annotations

import numpy as np
import pytest

from propanom_classify.metrics import (
    confusion_counts,
    correct_post_failure,
    first_reports,
    gate_by_detector,
    normalize_rows,
    timestep_scores,
    trial_reports,
)
from propanom_sim.catalog import N_CLASSES, confusable_set


def test_scores_match_hand_computed():
    y_true = np.array([[0, 0, 1, 1, 2, 2]])
    y_pred = np.array([[0, 1, 1, 1, 2, 0]])
    s = timestep_scores(y_true, y_pred)
    # class 0: P 1/2 R 1/2 F 1/2; class 1: P 2/3 R 1 F 4/5; class 2: P 1 R 1/2 F 2/3
    p = (1 / 2 + 2 / 3 + 1) / 3
    r = (1 / 2 + 1 + 1 / 2) / 3
    f = (1 / 2 + 4 / 5 + 2 / 3) / 3
    # macro is over all 25 classes: the 22 absent ones count as zero, never dropped
    assert s["macro"] == pytest.approx(
        {"precision": 3 * p / N_CLASSES, "recall": 3 * r / N_CLASSES, "f1": 3 * f / N_CLASSES}
    )
    assert s["macro_present"] == pytest.approx({"precision": p, "recall": r, "f1": f})
    assert s["weighted"] == pytest.approx({"precision": p, "recall": r, "f1": f})  # equal support
    assert s["micro"] == pytest.approx({"precision": 4 / 6, "recall": 4 / 6, "f1": 4 / 6})
    pc = s["per_class"]
    assert len(pc) == N_CLASSES
    assert pc[1]["precision"] == pytest.approx(2 / 3) and pc[1]["recall"] == 1.0
    assert pc[2]["f1"] == pytest.approx(2 / 3) and pc[2]["support"] == 2
    assert pc[5]["support"] == 0 and pc[5]["f1"] == 0.0
    c = confusion_counts(y_true, y_pred)
    assert c.shape == (N_CLASSES, N_CLASSES) and c[0, 1] == 1 and c[2, 0] == 1 and c.sum() == 6
    n = normalize_rows(c)
    assert n[1, 1] == 1.0 and n[0, 0] == 0.5 and (n[3] == 0).all()


def test_weighted_differs_with_unequal_support():
    s = timestep_scores(np.array([0, 0, 0, 1]), np.array([0, 0, 1, 1]))
    # class 0: P 1 R 2/3 F 4/5 (support 3); class 1: P 1/2 R 1 F 2/3 (support 1)
    assert s["weighted"]["f1"] == pytest.approx((3 * 4 / 5 + 2 / 3) / 4)
    assert s["macro"]["f1"] == pytest.approx((4 / 5 + 2 / 3) / N_CLASSES)
    assert s["macro_present"]["f1"] == pytest.approx((4 / 5 + 2 / 3) / 2)


def test_macro_counts_a_class_only_predicted_or_only_labeled_as_zero():
    # class 7 predicted once where the label is 0: P 0, R 0 for 7 (no positives), counted
    s = timestep_scores(np.array([0, 0, 0, 1]), np.array([0, 0, 7, 1]))
    f0 = 2 * 1 * (2 / 3) / (1 + 2 / 3)
    assert s["macro"]["f1"] == pytest.approx((f0 + 1.0) / N_CLASSES)
    assert s["macro_present"]["f1"] == pytest.approx((f0 + 1.0) / 3)
    assert s["per_class"][7]["precision"] == 0.0 and s["per_class"][7]["support"] == 0


TIMES = np.arange(10, dtype=float)  # sample k at k seconds


def _correct(cls, end, y_true, y_pred):
    return correct_post_failure(
        np.array([y_true]), np.array([y_pred]), np.array([cls]), np.array([end]), TIMES
    )[0]


def test_correction_only_confusable_only_after_failure_only_where_labelled():
    c = 2  # SOV-TOW fail open; confusable with internal leakage, slow opening, slow closing
    assert confusable_set(c) == {2, 3, 4, 5}
    # failure [2, 5] s; relabeled label extends to 7 s, then nominal
    y_true = [0, 0, 2, 2, 2, 2, 2, 2, 0, 0]
    y_pred = [0, 0, 3, 3, 3, 3, 3, 1, 3, 2]
    out = _correct(c, 5.0, y_true, y_pred)
    # t=2..5: inside (t <= end): no correction; t=6: 3 after end, labelled 2 -> 2;
    # t=7: 1 (fail closed) is not confusable; t=8, 9: label nominal -> stays wrong
    assert out.tolist() == [0, 0, 3, 3, 3, 3, 2, 1, 3, 2]


@pytest.mark.parametrize("c", [2, 3, 8, 14, 21])
def test_correction_accepts_exactly_the_confusable_set(c):
    for k in range(N_CLASSES):
        out = _correct(c, 3.0, [c] * 10, [k] * 10)
        after = out[4:]
        if k in confusable_set(c):
            assert (after == c).all(), k
        else:
            assert (after == k).all(), k
        assert (out[:4] == k).all()  # t <= end: never corrected


def test_correction_non_confusable_class_and_nominal_trial_unchanged():
    # class 1 (fail closed) has only itself in its set
    assert _correct(1, 2.0, [1] * 10, [2] * 10).tolist() == [2] * 10
    # nominal trial: NaN end, never corrected
    assert _correct(0, np.nan, [0] * 10, [3] * 10).tolist() == [3] * 10


def test_first_reports_and_debounce():
    y = np.array([[0, 0, 3, 0, 2, 2, 2, 0], [0] * 8, [5, 5, 5, 0, 0, 0, 0, 0]])
    cls, at = first_reports(y, debounce=1)
    assert cls.tolist() == [3, -1, 5] and at.tolist() == [2, -1, 0]
    cls, at = first_reports(y, debounce=3)
    assert cls.tolist() == [2, -1, 5] and at.tolist() == [6, -1, 2]
    r = trial_reports(y, np.array([2, 0, 4]), np.array([3.0, np.nan, 1.0]), np.arange(8.0), 3)
    assert r["first_class_accuracy"] == 0.5
    assert r["first_class_accuracy_confusable"] == 1.0  # 5 is confusable with 4 (SOV-TOW)
    assert r["per_trial"]["delay_s"] == [3.0, None, 1.0]
    assert r["false_alarm_rate_nominal"] == 0.0 and r["detected_fraction"] == 1.0


def test_gating_keeps_classes_only_where_the_detector_flags():
    y_pred = np.array([[0, 3, 3, 5, 0, 7]], dtype=np.int16)
    anomalous = np.array([[True, False, True, True, False, False]])
    gated = gate_by_detector(y_pred, anomalous)
    assert gated.tolist() == [[0, 0, 3, 5, 0, 0]] and gated.dtype == np.int16
    with pytest.raises(ValueError, match="shape"):
        gate_by_detector(y_pred, anomalous[:, :3])
