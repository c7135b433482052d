"""The operator alarm rule: persistence, latching, calibration, JSON, live tracker."""

from __future__ import annotations

import json

import numpy as np
import pytest

from propanom_detect import DetectorFileError
from propanom_detect.alarm import (
    AlarmRule,
    calibrate,
    run_alarm_rate,
    run_scores,
    sample_alarm_rate,
)

NAN = np.nan


def test_persistence_latch_and_nan_by_hand() -> None:
    f = np.array(
        [
            [0.5, 1.5, 1.6, 0.9, 1.7, 1.8, 1.9, 0.1, 0.1],  # 3 in a row at 4..6: alarm at 6
            [1.5, 1.5, NAN, 1.5, 1.5, 0.0, 0.0, 0.0, 0.0],  # NaN breaks the run: never
            [2.0, 2.0, 2.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0],  # from the start: alarm at 2
            [1.2, 1.2, 1.2, 1.2, 1.2, 1.2, 1.2, 1.2, 1.2],  # == threshold is not exceeding
        ]
    )
    rule = AlarmRule(1.2, 3)
    trig = rule.triggered(f)
    np.testing.assert_array_equal(np.flatnonzero(trig[0]), [6])
    np.testing.assert_array_equal(np.flatnonzero(trig[2]), [2])
    assert not trig[1].any() and not trig[3].any()
    alarms = rule.alarms(f)
    np.testing.assert_array_equal(alarms[0], [0, 0, 0, 0, 0, 0, 1, 1, 1])  # latched
    np.testing.assert_array_equal(alarms[2], [0, 0, 1, 1, 1, 1, 1, 1, 1])
    np.testing.assert_array_equal(rule.first_alarm(f), [6, -1, 2, -1])
    assert int(rule.first_alarm(f[0])) == 6 and rule.alarms(f[0]).shape == (9,)
    assert run_alarm_rate(rule, f) == 0.5
    assert sample_alarm_rate(rule, f) == 2 / 36
    assert sample_alarm_rate(rule, f, latched=True) == 10 / 36
    # Persistence 1 is the plain threshold; longer than the run never alarms.
    np.testing.assert_array_equal(AlarmRule(1.2, 1).triggered(f), f > 1.2)
    assert not AlarmRule(1.0, 10).alarms(f).any()


def _brute_first(f: np.ndarray, threshold: float, k: int) -> np.ndarray:
    out = []
    for row in f:
        run, first = 0, -1
        for t, v in enumerate(row):
            run = run + 1 if v > threshold else 0
            if run >= k:
                first = t
                break
        out.append(first)
    return np.array(out)


def test_vectorized_matches_a_loop_and_the_tracker() -> None:
    rng = np.random.default_rng(0)
    f = rng.gamma(2.0, 0.4, size=(50, 300))
    f[rng.random(f.shape) < 0.02] = NAN
    for k in (1, 2, 5, 17):
        rule = AlarmRule(1.1, k)
        first = rule.first_alarm(f)
        np.testing.assert_array_equal(first, _brute_first(f, 1.1, k))
        for m in range(5):
            tr = rule.tracker()
            states = [tr.update(v) for v in f[m]]
            np.testing.assert_array_equal(states, rule.alarms(f[m]))
            assert tr.first_alarm == (None if first[m] < 0 else first[m])
        # A run alarms exactly when its score exceeds the threshold.
        np.testing.assert_array_equal(run_scores(f, k) > 1.1, first >= 0)


def test_calibrate_is_exact_and_smallest() -> None:
    rng = np.random.default_rng(1)
    f = rng.gamma(2.0, 0.45, size=(200, 400))
    for k, target in ((1, 0.02), (3, 0.02), (8, 0.1), (3, 0.0)):
        rule = calibrate(f, target, k)
        assert rule.threshold >= 1.0 and rule.persistence == k
        rate = run_alarm_rate(rule, f)
        assert rate <= target and rate == rule.calibration_run_rate
        assert rule.target_run_rate == target and rule.n_calibration_runs == 200
        if rule.threshold > 1.0:
            # Any smaller threshold breaks the budget.
            lower = AlarmRule(np.nextafter(rule.threshold, 0.0), k)
            assert run_alarm_rate(lower, f) > target
    # A budget the data already meet at 1.0 gives 1.0.
    quiet = np.full((10, 50), 0.5)
    quiet[0, 10:20] = 3.0
    assert calibrate(quiet, 0.1, 3).threshold == 1.0
    assert calibrate(quiet, 0.0, 3).threshold == 3.0
    assert calibrate(quiet, 0.0, 11).threshold == 1.0  # the run is too short to persist
    # Ties: several runs share the score; none of them may alarm when the budget is 1 run.
    tied = np.full((10, 20), 0.5)
    tied[:3, 5:9] = 2.5
    rule = calibrate(tied, 0.1, 2)
    assert rule.threshold == 2.5 and run_alarm_rate(rule, tied) == 0.0


def test_calibrate_and_rule_errors() -> None:
    f = np.ones((5, 10))
    with pytest.raises(ValueError, match="target_run_rate"):
        calibrate(f, 1.5, 3)
    with pytest.raises(ValueError, match="persistence"):
        calibrate(f, 0.1, 0)
    with pytest.raises(ValueError, match="persistence"):
        AlarmRule(1.0, 0)
    with pytest.raises(ValueError, match="threshold"):
        AlarmRule(float("inf"), 2)
    with pytest.raises(ValueError, match="fractions"):
        AlarmRule(1.0, 2).alarms(np.ones((2, 3, 4)))
    g = np.ones((5, 10))
    g[:, 2:5] = np.inf
    with pytest.raises(ValueError, match="infinite"):
        calibrate(g, 0.1, 2)


def test_json_round_trip(tmp_path) -> None:
    rng = np.random.default_rng(2)
    rule = calibrate(rng.gamma(2.0, 0.45, size=(100, 200)), 0.02, 4)
    d = json.loads(json.dumps(rule.to_dict()))
    assert AlarmRule.from_dict(d) == rule
    path = tmp_path / "alarm.json"
    rule.save(path)
    assert AlarmRule.load(path) == rule
    assert AlarmRule.from_dict(AlarmRule(1.5, 2).to_dict()) == AlarmRule(1.5, 2)
    with pytest.raises(DetectorFileError, match="not an alarm rule"):
        AlarmRule.from_dict({"threshold": 1.0})
    with pytest.raises(DetectorFileError, match="version"):
        AlarmRule.from_dict({**d, "format_version": 99})
    with pytest.raises(DetectorFileError, match="persistence"):
        AlarmRule.from_dict({**d, "persistence": 0})
    (tmp_path / "bad.json").write_text("{")
    with pytest.raises(DetectorFileError, match="not an alarm rule file"):
        AlarmRule.load(tmp_path / "bad.json")


def test_alarm_on_detector_causal_fractions() -> None:
    """End to end: calibrate on held-out nominal runs, alarm on a fault, causally."""
    from propanom_detect import MDistanceDetector

    rng = np.random.default_rng(3)

    def walks(m: int) -> np.ndarray:
        return rng.normal(size=(m, 200, 3)).cumsum(axis=1) * 0.2

    det = MDistanceDetector(cutoff_folds=5, cutoff="per-channel").fit(walks(60))
    held = det.causal_fractions(walks(100))
    rule = calibrate(held, 0.05, 3)
    assert run_alarm_rate(rule, held) <= 0.05
    x = walks(2)
    x[0, 120:, 1] += 3.0
    first = rule.first_alarm(det.causal_fractions(x))
    assert 120 <= first[0] < 130
