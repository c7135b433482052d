"""Relabeling semantics on hand-made cases."""

from __future__ import annotations

import numpy as np
import pytest

from propanom_detect import MDistanceDetector, relabel, relabel_report
from propanom_detect.relabel import detect_and_relabel
from propanom_sim.catalog import CLASSES, NOMINAL


def test_relabel_hand_made() -> None:
    anomalous = np.array(
        [
            [0, 1, 1, 0, 1, 1, 1, 0],  # class 3, starts at 3: early detections dropped
            [1, 1, 1, 1, 1, 1, 1, 1],  # nominal trial: untouched
            [0, 0, 0, 0, 0, 0, 0, 0],  # class 8 never detected
            [0, 0, 1, 1, 1, 1, 1, 1],  # class 2, start 2: extends to the end
        ],
        dtype=bool,
    )
    class_id = np.array([3, NOMINAL, 8, 2])
    start = np.array([3, -1, 1, 2])
    got = relabel(class_id, anomalous, start)
    want = np.array(
        [
            [0, 0, 0, 0, 3, 3, 3, 0],
            [0, 0, 0, 0, 0, 0, 0, 0],
            [0, 0, 0, 0, 0, 0, 0, 0],
            [0, 0, 2, 2, 2, 2, 2, 2],
        ]
    )
    np.testing.assert_array_equal(got, want)
    truth = np.array(
        [
            [0, 0, 0, 3, 3, 0, 0, 0],
            [0, 0, 0, 0, 0, 0, 0, 0],
            [0, 8, 8, 8, 0, 0, 0, 0],
            [0, 0, 2, 2, 0, 0, 0, 0],
        ]
    )
    rep = relabel_report(truth, got, class_id, dt=0.5)
    rows = {r.class_id: r for r in rep.rows}
    assert set(rows) == {2, 3, 8}
    assert rows[3].injected_samples == 2 and rows[3].unseen_share == 0.5
    assert rows[3].extended_samples == 2 and rows[3].extended_seconds_per_trial == 1.0
    assert rows[8].unseen_share == 1.0 and rows[8].undetected_trials == 1.0
    assert rows[2].unseen_share == 0.0 and rows[2].extended_samples == 4
    assert rows[2].name == CLASSES[2]
    assert "| 3 |" in rep.to_table()


def test_relabel_start_after_run_and_bad_args() -> None:
    anomalous = np.ones((1, 4), dtype=bool)
    assert not relabel(np.array([5]), anomalous, np.array([9])).any()
    with pytest.raises(ValueError, match="start"):
        relabel(np.array([5]), anomalous, np.array([-1]))
    with pytest.raises(ValueError):
        relabel(np.array([5, 6]), anomalous, np.array([0, 0]))


def test_detect_and_relabel_matches_relabel() -> None:
    rng = np.random.default_rng(2)
    nominal = rng.normal(size=(20, 120, 2)).cumsum(axis=1)
    x = rng.normal(size=(5, 120, 2)).cumsum(axis=1)
    x[1, 50:70, 0] += 20.0
    x[3, 50:70, 0] += 20.0
    det = MDistanceDetector(cutoff_folds=0).fit(nominal)
    class_id = np.array([0, 4, 0, 9, 9])
    start = np.array([-1, 50, -1, 60, 200])
    done = []
    labels = detect_and_relabel(det, x, class_id, start, chunk_size=2, progress=done.append)
    assert sum(done) == 5
    np.testing.assert_array_equal(labels, relabel(class_id, det.anomalous(x), start))
    assert labels[1, 55] == 4 and labels[3, 55] == 0 and labels[3, 65] == 9
    assert not labels[[0, 2, 4]].any()
