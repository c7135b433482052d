"""operator_scores: the per-run figures an operator reads (alarm, first class, delay)."""

from __future__ import annotations

import numpy as np
import pytest

from propanom_classify.metrics import operator_scores
from propanom_sim.catalog import CLASSES, N_CLASSES, confusable_set

TIMES = np.arange(10, dtype=float)  # sample k at k seconds


def _scores(rows, classes, starts, **kw):
    return operator_scores(
        np.array(rows), np.array(classes), np.array(starts, dtype=float), TIMES, **kw
    )


def test_per_trial_alarm_class_and_delay():
    rows = [
        [0, 0, 0, 0, 2, 2, 2, 0, 0, 0],  # class 2, right, delay 4 - 3 = 1
        [0, 0, 0, -1, -1, 5, 5, 0, 0, 0],  # class 2: alarm at 3 (unknown), class 5: confusable
        [0, 3, 0, 0, 0, 0, 8, 8, 0, 0],  # class 8: early report at 1 (start 5) of class 3: wrong
        [0] * 10,  # class 8: never alarmed
        [0, 0, 0, 0, 0, -1, -1, 0, 0, 0],  # class 1: unknown only: alarmed, no class
        [0] * 10,  # nominal, quiet
        [0, 0, 0, 0, 0, 0, 0, 0, 4, 0],  # nominal, false alarm
    ]
    s = _scores(rows, [2, 2, 8, 8, 1, 0, 0], [3, 3, 5, 5, 2, np.nan, np.nan])
    pt = s.per_trial
    assert pt["alarmed"] == [True, True, True, False, True, False, True]
    assert pt["first_alarm_index"] == [4, 3, 1, -1, 5, -1, 8]
    assert pt["reported_class"] == [2, 5, 3, -1, -1, -1, 4]
    assert pt["right"] == [True, False, False, False, False, False, False]
    assert 5 in confusable_set(2) and 3 not in confusable_set(8)
    assert pt["right_confusable"] == [True, True, False, False, False, False, False]
    assert pt["delay_s"] == [1.0, 0.0, -4.0, None, 3.0, None, None]
    o = s.overall
    assert o["n_trials"] == 5 and o["n_alarmed"] == 4
    assert o["alarmed"] == pytest.approx(4 / 5)
    assert o["first_class_right"] == pytest.approx(1 / 5)
    assert o["first_class_confusable"] == pytest.approx(2 / 5)
    assert o["first_class_right_of_alarmed"] == pytest.approx(1 / 4)
    assert o["first_class_confusable_of_alarmed"] == pytest.approx(2 / 4)
    assert o["n_early"] == 1 and o["n_unknown_only"] == 1
    d = np.array([1.0, 0.0, -4.0, 3.0])
    assert o["delay_s"]["median"] == pytest.approx(np.median(d))
    assert o["delay_s"]["p90"] == pytest.approx(np.percentile(d, 90))
    assert s.nominal == {"n_trials": 2, "n_alarmed": 1, "false_alarm_rate": 0.5}
    pc = {r["class_id"]: r for r in s.per_class}
    assert sorted(pc) == list(range(1, N_CLASSES))
    assert pc[2]["n_trials"] == 2 and pc[2]["first_class_right"] == 0.5
    assert pc[2]["first_class_confusable"] == 1.0 and pc[2]["delay_s"]["median"] == 0.5
    assert pc[8]["alarmed"] == 0.5 and pc[8]["n_early"] == 1 and pc[8]["first_class_right"] == 0
    assert pc[1]["alarmed"] == 1.0 and pc[1]["first_class_right_of_alarmed"] == 0
    # a class without trials: a row, no figures
    assert pc[20]["n_trials"] == 0 and pc[20]["alarmed"] is None
    assert pc[20]["delay_s"] == {"median": None, "p90": None}


def test_sensor_fault_states_alarm_without_a_class():
    """-2 (a sensor fault) is an alarm that names no class, as -1 is; a class after it counts."""
    rows = [
        [0, 0, -2, -2, 0, 0, 0, 0, 0, 0],
        [0, -2, 0, 0, 7, 7, 0, 0, 0, 0],
        [0, 0, 0, -2] + [0] * 6,
    ]
    s = _scores(rows, [101, 7, 0], [2.0, 1.0, np.nan])
    assert s.per_trial["alarmed"] == [True, True, True]
    assert s.per_trial["reported_class"] == [-1, 7, -1]
    assert s.per_trial["right"] == [False, True, False]
    assert s.per_trial["delay_s"][:2] == [0.0, 0.0]
    assert s.nominal["false_alarm_rate"] == 1.0


def test_custom_confusable_and_no_nominal_trials():
    s = _scores([[0, 0, 0, 0, 9, 9, 0, 0, 0, 0]], [2], [1.0], confusable=lambda c: {c, 9})
    assert s.overall["first_class_confusable"] == 1.0 and s.overall["first_class_right"] == 0
    assert s.nominal["false_alarm_rate"] is None


def test_table_has_one_row_per_class():
    rows = [[0, 0, 2, 2, 0, 0, 0, 0, 0, 0], [0] * 10]
    table = _scores(rows, [2, 0], [1.0, np.nan]).to_table()
    lines = table.splitlines()
    assert len(lines) == 2 + (N_CLASSES - 1) + 2  # header, rule, 24 classes, all, nominal
    assert lines[3].startswith(f"| 2 {CLASSES[2]} | 1 | 100 % | 100 % |")
    assert f"| 0 {CLASSES[0]}" in lines[-1] and "| 0 % |" in lines[-1]
    assert "all anomalies" in lines[-2]
    d = _scores(rows, [2, 0], [1.0, np.nan]).to_dict()
    assert set(d) == {"overall", "nominal", "per_class", "per_trial"}


@pytest.mark.parametrize(
    "states, match",
    [
        (np.zeros((2, 10, 1), int), r"\(M, T\)"),
        (np.full((1, 10), 25), "-3..24"),
        (np.full((1, 10), -4), "-3..24"),
        (np.zeros((1, 10)), "integers"),
    ],
)
def test_bad_states_refused(states, match):
    with pytest.raises(ValueError, match=match):
        operator_scores(states, np.zeros(len(states), int), np.full(len(states), np.nan), TIMES)
