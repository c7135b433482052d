"""WindowSampler: window placement, the anomaly share, the score mask, reproducibility."""

from __future__ import annotations

import numpy as np
import pytest

from propanom_classify.windows import WindowSampler

T, L, S = 400, 100, 50


def _labels() -> np.ndarray:
    y = np.zeros((6, T), dtype=np.int16)
    y[1, 200:203] = 4  # a short fault
    y[2, 10:40] = 7  # a fault at the run start (inside the first window's warm-up)
    y[3, 380:400] = 7  # one at the run end
    y[4, 150:300] = 9  # a long one
    return y


def test_anomaly_windows_score_a_labeled_anomalous_sample():
    y = _labels()
    trials = np.arange(6)
    s = WindowSampler(y, trials, length=L, scored=S, anomaly_fraction=1.0)
    assert s.classes.tolist() == [4, 7, 9]
    w = s.draw(3000, np.random.default_rng(0))
    tr, st = w.trial, w.start
    assert (st >= 0).all() and (st <= T - L).all()
    win = y[tr[:, None], st[:, None] + np.arange(L)]
    scored = np.where(w.score_mask(L), win, 0)
    assert (scored != 0).any(1).all()  # every window's scored part holds an anomaly
    # the classes are balanced (uniform over the 3 classes), not by their sample counts
    first = np.array([np.unique(r[r != 0])[0] for r in scored])
    counts = np.bincount(first, minlength=10)[[4, 7, 9]]
    assert counts.min() > 0.25 * 3000, counts
    # the class-7 windows are spread over both of its trials
    t7 = tr[first == 7]
    assert 0.35 < (t7 == 2).mean() < 0.65


def test_uniform_windows_cover_every_sample_about_equally():
    y = np.zeros((3, T), dtype=np.int16)
    s = WindowSampler(y, np.array([0, 2]), length=L, scored=S, anomaly_fraction=0.5)
    assert len(s.classes) == 0  # nothing labeled: all windows uniform
    w = s.draw(40_000, np.random.default_rng(1))
    assert set(np.unique(w.trial)) == {0, 2}
    mask = w.score_mask(L)
    assert (mask.sum(1) <= S).all() and (mask.sum(1) >= 1).all()
    hits = np.zeros(T)
    for k in range(L):
        np.add.at(hits, w.start[mask[:, k]] + k, 1)
    # the first 50 samples (scored only by start 0) and the last ones get their share too
    assert hits.min() > 0.85 * hits.mean() and hits.max() < 1.15 * hits.mean()
    # context as at inference: a sample at position p of a window starting after 0 has
    # p >= L - S samples before it in the window; in the run-start window p = its index
    assert (np.where(mask, np.arange(L), L)[w.start > 0].min(1) >= L - S).all()
    no_first = WindowSampler(y, np.array([0]), length=L, scored=S, score_first=False)
    w2 = no_first.draw(5000, np.random.default_rng(2))
    assert (np.where(w2.score_mask(L), np.arange(L), L).min(1) >= L - S).all()


def test_draws_are_reproducible_and_half_on_anomalies():
    s = WindowSampler(_labels(), np.arange(6), length=L, scored=S)
    a = s.draw(500, np.random.default_rng([3, 1]))
    b = s.draw(500, np.random.default_rng([3, 1]))
    c = s.draw(500, np.random.default_rng([3, 2]))
    for f in ("trial", "start", "lo", "hi"):
        assert np.array_equal(getattr(a, f), getattr(b, f))
    assert not np.array_equal(a.start, c.start)
    srt = a.sorted()
    assert (np.diff(srt.trial) >= 0).all() and len(srt) == 500
    # about half the windows are anomaly windows
    w = s.draw(4000, np.random.default_rng(5))
    win = _labels()[w.trial[:, None], w.start[:, None] + np.arange(L)]
    share = (np.where(w.score_mask(L), win, 0) != 0).any(1).mean()
    assert 0.5 <= share < 0.65  # 0.5 placed on anomalies, plus uniform ones that hit one


@pytest.mark.parametrize(
    "kw, match",
    [
        ({"scored": 0}, "scored"),
        ({"scored": 101}, "scored"),
        ({"length": 500}, "longer"),
        ({"anomaly_fraction": 1.5}, "fraction"),
    ],
)
def test_bad_settings_refused(kw, match):
    with pytest.raises(ValueError, match=match):
        WindowSampler(_labels(), np.arange(6), **({"length": L, "scored": S} | kw))
