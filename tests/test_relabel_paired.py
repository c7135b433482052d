"""Paired (counterfactual) relabeling, and the twin's fault-free twin that it relies on."""

from __future__ import annotations

import dataclasses
import math
import time

import numpy as np
import pytest

from propanom_detect import relabel, relabel_report
from propanom_detect.relabel import relabel_paired
from propanom_sim.catalog import NOMINAL


def test_relabel_paired_hand_made() -> None:
    a = np.array(
        [
            # class 3, window [3, 5]: a run before the start is cut at the start, a run that
            # the counterfactual shares is dropped, a run after the window not connected to it
            # is dropped, the run overlapping the window is kept past its end.
            [1, 1, 1, 1, 1, 1, 1, 1, 0, 1, 1, 0],
            [1, 1, 1, 1, 1, 1, 1, 1, 1, 1, 1, 1],  # nominal trial: untouched
            [0, 0, 1, 1, 0, 1, 1, 1, 1, 1, 1, 1],  # class 2, window [2, 3]
            [0, 0, 0, 0, 0, 0, 0, 0, 1, 1, 1, 1],  # class 5, to the end (end >= n)
            [0, 0, 0, 1, 1, 1, 1, 1, 1, 1, 1, 1],  # class 7, starts after the run
        ],
        dtype=bool,
    )
    cf = np.array(
        [
            [0, 0, 0, 0, 1, 0, 0, 0, 0, 0, 0, 0],  # the twin flags sample 4 too
            [0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0],
            [0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0],
            [0, 0, 0, 0, 0, 0, 0, 0, 0, 1, 0, 0],
            [0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0],
        ],
        dtype=bool,
    )
    class_id = np.array([3, NOMINAL, 2, 5, 7])
    start = np.array([2, -1, 2, 4, 12])
    end = np.array([5, -1, 3, 99, 20])
    got = relabel_paired(class_id, a, cf, start, end)
    want = np.array(
        [
            [0, 0, 3, 3, 0, 3, 3, 3, 0, 0, 0, 0],
            [0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0],
            [0, 0, 2, 2, 0, 0, 0, 0, 0, 0, 0, 0],
            [0, 0, 0, 0, 0, 0, 0, 0, 5, 0, 5, 5],
            [0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0],
        ]
    )
    np.testing.assert_array_equal(got, want)
    assert got.dtype == np.int16
    # With no counterfactual flags and windows to the end, it is the paper's rule.
    no_cf = np.zeros_like(a)
    to_end = np.full(5, 12)
    paper = relabel(class_id, a, start)
    np.testing.assert_array_equal(relabel_paired(class_id, a, no_cf, start, to_end), paper)
    # The report counts the paper's labels that the paired rule drops, per class.
    truth = np.where(
        (np.arange(12) >= start[:, None]) & (np.arange(12) <= end[:, None]), class_id[:, None], 0
    )
    rep = relabel_report(truth, got, class_id, paper_labels=paper)
    rows = {r.class_id: r for r in rep.rows}
    assert rows[3].nominal_outlier_samples == 8 - 5
    assert rows[2].nominal_outlier_samples == 9 - 2
    assert rows[5].nominal_outlier_samples == 1 and rows[7].nominal_outlier_samples == 0
    assert "nominal outliers" in rep.to_table()
    assert relabel_report(truth, got, class_id).rows[0].nominal_outlier_samples is None
    assert "nominal outliers" not in relabel_report(truth, got, class_id).to_table()


def test_relabel_paired_bad_args() -> None:
    a = np.ones((2, 5), dtype=bool)
    c = np.array([3, 4])
    s, e = np.array([1, 1]), np.array([2, 2])
    with pytest.raises(ValueError, match="anomalous_counterfactual shape"):
        relabel_paired(c, a, a[:, :4], s, e)
    with pytest.raises(ValueError, match="end_index shape"):
        relabel_paired(c, a, a, s, e[:1])
    with pytest.raises(ValueError, match="start_index >= 0"):
        relabel_paired(c, a, a, np.array([-1, 1]), e)
    with pytest.raises(ValueError, match="trial 1: end_index 0 < start_index 1"):
        relabel_paired(c, a, a, s, np.array([2, 0]))


def _loop(class_id, a, cf, start, end):
    """The definition, one trial and one run at a time."""
    m, n = a.shape
    out = np.zeros((m, n), dtype=np.int16)
    for i in range(m):
        if class_id[i] == NOMINAL:
            continue
        cand = a[i] & ~cf[i]
        cand[: max(start[i], 0)] = False
        t = 0
        while t < n:
            if not cand[t]:
                t += 1
                continue
            u = t
            while u + 1 < n and cand[u + 1]:
                u += 1
            if t <= min(end[i], n - 1) and u >= start[i]:
                out[i, t : u + 1] = class_id[i]
            t = u + 1
    return out


def test_relabel_paired_matches_a_loop_and_is_fast() -> None:
    rng = np.random.default_rng(4)
    m, n = 1000, 2721
    # Flags in bursts (like a detector's), the twin sharing some of them.
    a = rng.random((m, n)) < 0.02
    a = np.maximum.accumulate(np.where(a, np.arange(n), -100), axis=1) > np.arange(n) - 15
    cf = a & (rng.random((m, 1)) < 0.5) & (rng.random((m, n)) < 0.7)
    class_id = rng.integers(0, 25, size=m)
    start = rng.integers(0, n, size=m)
    end = start + rng.integers(0, 400, size=m)
    got = relabel_paired(class_id, a, cf, start, end)
    sel = slice(0, 150)
    np.testing.assert_array_equal(
        got[sel], _loop(class_id[sel], a[sel], cf[sel], start[sel], end[sel])
    )
    best = min(_timed(relabel_paired, class_id, a, cf, start, end) for _ in range(3))
    assert best < 0.5, f"{best:.3f} s for 1000 trials"


def _timed(fn, *args) -> float:
    t0 = time.perf_counter()
    fn(*args)
    return time.perf_counter() - t0


ANOMALY_FIELDS = {
    "class_id",
    "anomaly_start_s",
    "anomaly_end_s",
    "fail_open_fraction",
    "leak_area_fraction",
    "slow_opening_delay_s",
    "slow_closing_delay_s",
    "lrv_anomalous_crack_pa",
    "lrv_anomalous_reseat_pa",
}


def _same(a, b) -> bool:
    """Equal, counting two NaNs (an unset out-of-catalog parameter) as the same."""
    return a == b or (
        isinstance(a, float) and isinstance(b, float) and math.isnan(a) and math.isnan(b)
    )


@pytest.mark.parametrize("seed", [5, 1234])
def test_nominal_settings_is_the_fault_free_twin(seed) -> None:
    """nominal_settings(seed) = sample_settings(c, seed) without its fault, for every class:
    the same dispersions and noise seed, and the same telemetry up to the fault's start."""
    from propanom_sim import catalog, sample_settings, simulate
    from propanom_sim.twin.settings import nominal_settings

    base = nominal_settings(seed)
    twin = simulate(base)
    t = catalog.sample_times()
    for c in range(1, len(catalog.CLASSES)):
        s = sample_settings(c, seed)
        differ = [
            f.name
            for f in dataclasses.fields(s)
            if f.name not in ANOMALY_FIELDS and not _same(getattr(s, f.name), getattr(base, f.name))
        ]
        assert differ == [], f"class {c}: {differ}"
        trial = simulate(s)
        before = t < s.anomaly_start_s
        np.testing.assert_array_equal(trial.sensors[before], twin.sensors[before])
        np.testing.assert_array_equal(trial.valve_position[before], twin.valve_position[before])
