"""The staggered-window scheme (paper II.D): 100-sample windows, only the last 50 scored.

Windows start every ``stride`` samples and each runs from a zero LSTM state. Window ``k``
covers ``[s_k, s_k + length)`` and scores its last ``stride`` samples, so every sample is
scored exactly once, by the window in which it lies in the last ``stride`` positions and so
has ``length - stride`` to ``length - 1`` samples of earlier context. Two edge rules:

- Run start: no earlier window covers samples ``[0, length - stride)``. With
  ``score_first=True`` (our default) the first window scores them too, from 1..50 samples of
  context; this is exactly what the live node sees at the start of a run, so the start is
  trained rather than left to chance. ``score_first=False`` is the paper's literal scheme
  (those samples are never in the loss); prediction still takes them from the first window.
- Run end: if the regular windows do not reach the last sample, one more window is aligned to
  end at the last sample and scores only the samples not yet scored (all in its last
  ``stride`` positions, so the context rule holds).

Because the scored positions, in window order, are the samples in time order, the stitched
output is simply ``windowed_outputs[:, score_mask]``; no scatter is needed.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass
from functools import lru_cache

import numpy as np
import torch


@dataclass(frozen=True)
class WindowScheme:
    """Window length, stride (= samples scored per window), and the run-start rule."""

    length: int = 100
    stride: int = 50
    score_first: bool = True

    def __post_init__(self) -> None:
        if not 0 < self.stride <= self.length:
            raise ValueError(f"need 0 < stride <= length, got {self.stride}, {self.length}")

    @property
    def warmup(self) -> int:
        """Unscored leading samples of every window but the first."""
        return self.length - self.stride

    def to_json(self) -> dict[str, int | bool]:
        return asdict(self)

    def plan(self, n_samples: int) -> WindowPlan:
        """Window starts and scored masks for a run of ``n_samples``."""
        return _plan(self.length, self.stride, self.score_first, int(n_samples))


@dataclass(frozen=True, eq=False)
class WindowPlan:
    """``index`` (K, L): sample index of each window position; masks (K, L) bool."""

    index: np.ndarray
    score_mask: np.ndarray  # in the loss
    predict_mask: np.ndarray  # source of each sample's prediction (covers every sample once)

    @property
    def n_windows(self) -> int:
        return self.index.shape[0]

    @property
    def window_length(self) -> int:
        return self.index.shape[1]

    @property
    def scored_samples(self) -> np.ndarray:
        """Sample indices that enter the loss, in time order."""
        return self.index[self.score_mask]

    def tensors(self, device: torch.device | str = "cpu") -> dict[str, torch.Tensor]:
        """index, score_mask, predict_mask and scored_samples as tensors on ``device``."""
        return _tensors(self, str(device))


@lru_cache(maxsize=64)
def _tensors(plan: WindowPlan, device: str) -> dict[str, torch.Tensor]:
    arrays = {
        "index": plan.index,
        "score_mask": plan.score_mask,
        "predict_mask": plan.predict_mask,
        "scored_samples": plan.scored_samples,
    }
    # Cached for the process: made as normal tensors even when first asked for under
    # torch.inference_mode (predict_proba), or training would later fail on them.
    with torch.inference_mode(False):
        return {k: torch.from_numpy(np.array(v)).to(device) for k, v in arrays.items()}


@lru_cache(maxsize=32)
def _plan(length: int, stride: int, score_first: bool, n: int) -> WindowPlan:
    if n < 1:
        raise ValueError(f"n_samples must be >= 1, got {n}")
    length_eff = min(length, n)
    warmup = length - stride
    starts = list(range(0, n - length_eff + 1, stride))
    covered = starts[-1] + length_eff  # end of what the regular windows score
    if covered < n:
        starts.append(n - length_eff)
    index = np.asarray(starts)[:, None] + np.arange(length_eff)[None, :]
    predict = np.zeros(index.shape, dtype=bool)
    predict[0, :] = True
    for k in range(1, len(starts)):
        lo = starts[k - 1] + length_eff  # first sample not yet scored
        predict[k] = index[k] >= lo
    score = predict.copy()
    if not score_first:
        score[0, : min(warmup, length_eff)] = False
    flat = index[predict]
    assert np.array_equal(flat, np.arange(n)), "window plan must cover every sample once"
    for m in (index, predict, score):
        m.setflags(write=False)
    return WindowPlan(index=index, score_mask=score, predict_mask=predict)


def to_windows(x: torch.Tensor, plan: WindowPlan) -> torch.Tensor:
    """(B, T, ...) -> (B * K, L, ...): the overlapping windows of each run, batched."""
    w = x[:, plan.tensors(x.device)["index"]]  # (B, K, L, ...)
    return w.reshape(-1, *w.shape[2:])


def from_windows(y: torch.Tensor, plan: WindowPlan, n_runs: int, *, scored: bool) -> torch.Tensor:
    """(B * K, L, ...) -> (B, T', ...): the scored (or predicted) positions in time order."""
    y = y.reshape(n_runs, plan.n_windows, plan.window_length, *y.shape[2:])
    mask = plan.tensors(y.device)["score_mask" if scored else "predict_mask"]
    return y[:, mask]


@dataclass(frozen=True, eq=False)
class WindowDraw:
    """Sampled windows: trial index, first sample ``start``, and the scored positions
    ``[lo, hi)`` of each (all (n,) int arrays); index it with a slice or an index array."""

    trial: np.ndarray
    start: np.ndarray
    lo: np.ndarray
    hi: np.ndarray

    def __len__(self) -> int:
        return len(self.trial)

    def __getitem__(self, idx: slice | np.ndarray) -> WindowDraw:
        return WindowDraw(self.trial[idx], self.start[idx], self.lo[idx], self.hi[idx])

    def score_mask(self, length: int) -> np.ndarray:
        """(n, length) bool: True at each window's scored positions."""
        pos = np.arange(length)[None, :]
        return (pos >= self.lo[:, None]) & (pos < self.hi[:, None])

    def sorted(self) -> WindowDraw:
        """By trial, then start (memory-mapped reads go forward)."""
        return self[np.lexsort((self.start, self.trial))]


class WindowSampler:
    """Training windows drawn at random from training trials (``propanom-train --sampler
    windows``), scored as the window scheme predicts.

    Whole-trial batches are ~92 % nominal samples and hold a few trials of each class; here
    an epoch is ``n`` independent windows of ``length`` samples, a share of them on
    anomalies. Placement uses a *virtual* start v: the window scores the samples
    ``[v + length - scored, v + length)`` that exist, and runs from
    ``clip(v, 0, T - length)``. Inside the run that is the window at v scoring its last
    ``scored`` positions (each scored sample has ``length - scored`` to ``length - 1``
    samples of context, as at inference); a v before 0 is the run-start window scoring some
    of its first positions (1.. samples of context, as the scheme's first window with
    ``score_first``), a v past the end the last window scoring some of its last ones. Every
    sample then has the same number of virtual starts that score it, the first and last ones
    included. ``score_first=False`` (the paper's literal scheme) never scores the first
    ``length - scored`` samples (v >= 0). Two kinds of windows:

    - anomaly windows (``anomaly_fraction`` of them): a class uniformly among the anomaly
      classes labeled in the training trials, a trial uniformly among those with samples of
      that class, one such sample uniformly, and v uniformly among those that score it; the
      anomaly classes come out balanced;
    - uniform windows: a trial uniformly and v uniformly: every sample of every training
      trial scored equally often.

    ``draw(n, rng)`` returns a :class:`WindowDraw` in random order (train.py sorts each
    batch for reading); reproducible from the generator (``default_rng([seed, epoch])``).
    """

    def __init__(
        self,
        labels: np.ndarray,
        trials: np.ndarray,
        *,
        length: int = 100,
        scored: int = 50,
        anomaly_fraction: float = 0.5,
        score_first: bool = True,
        chunk: int = 256,
    ) -> None:
        self.trials = np.sort(np.asarray(trials, dtype=np.int64))
        self.n_samples = int(labels.shape[1])
        self.length, self.scored = int(length), int(scored)
        self.anomaly_fraction = float(anomaly_fraction)
        self.score_first = bool(score_first)
        if not 0 < self.scored <= self.length:
            raise ValueError(f"need 0 < scored <= window, got {self.scored}, {self.length}")
        if self.length > self.n_samples:
            raise ValueError(f"window {self.length} is longer than the runs ({self.n_samples})")
        if not 0.0 <= self.anomaly_fraction <= 1.0:
            raise ValueError(f"anomaly fraction must be in [0, 1], got {anomaly_fraction}")
        if len(self.trials) == 0:
            raise ValueError("no training trials to draw windows from")
        # Per anomaly class: its trials, and the labeled samples of the class in each.
        per_class: dict[int, list[tuple[int, np.ndarray]]] = {}
        for i in range(0, len(self.trials), chunk):
            idx = self.trials[i : i + chunk]
            block = np.asarray(labels[idx])
            rows, cols = np.nonzero(block != 0)
            if rows.size == 0:
                continue
            cls = block[rows, cols]
            key = rows.astype(np.int64) * 1024 + cls  # (trial row, class) groups, in order
            order = np.argsort(key, kind="stable")
            key, cols, cls, rows = key[order], cols[order], cls[order], rows[order]
            cut = np.flatnonzero(np.diff(key)) + 1
            for r, c, t in zip(
                np.split(rows, cut), np.split(cls, cut), np.split(cols, cut), strict=True
            ):
                per_class.setdefault(int(c[0]), []).append((int(idx[r[0]]), t))
        self.classes = np.array(sorted(per_class), dtype=np.int64)
        self._class_trials = [np.array([m for m, _ in per_class[c]]) for c in self.classes]
        self._class_offsets = [
            np.concatenate([[0], np.cumsum([len(t) for _, t in per_class[c]])])
            for c in self.classes
        ]
        self._class_samples = [np.concatenate([t for _, t in per_class[c]]) for c in self.classes]

    def draw(self, n: int, rng: np.random.Generator) -> WindowDraw:
        """``n`` windows in random order (anomaly and uniform ones mixed)."""
        n = int(n)
        n_anom = round(n * self.anomaly_fraction) if len(self.classes) else 0
        length, scored, t = self.length, self.scored, self.n_samples
        v_lo = -(length - 1) if self.score_first else 0  # virtual starts scoring something
        v_hi = t - length + scored - 1
        u_trial = self.trials[rng.integers(0, len(self.trials), n - n_anom)]
        u_v = rng.integers(v_lo, v_hi + 1, n - n_anom)
        a_trial = np.empty(n_anom, dtype=np.int64)
        a_sample = np.empty(n_anom, dtype=np.int64)
        which = rng.integers(0, len(self.classes), n_anom) if n_anom else np.zeros(0, int)
        u1, u2 = rng.random(n_anom), rng.random(n_anom)
        for j in range(len(self.classes)):
            sel = np.flatnonzero(which == j)
            if sel.size == 0:
                continue
            trials, off = self._class_trials[j], self._class_offsets[j]
            k = np.minimum((u1[sel] * len(trials)).astype(np.int64), len(trials) - 1)
            count = off[k + 1] - off[k]
            pick = off[k] + np.minimum((u2[sel] * count).astype(np.int64), count - 1)
            a_trial[sel] = trials[k]
            a_sample[sel] = self._class_samples[j][pick]
        # v such that the sample is at a uniformly chosen one of the scored places
        a_v = a_sample - (length - 1) + rng.integers(0, scored, n_anom)
        a_v = np.clip(a_v, v_lo, v_hi)
        order = rng.permutation(n)  # the two kinds mixed: every batch holds both
        trial = np.concatenate([u_trial, a_trial])[order]
        v = np.concatenate([u_v, a_v])[order]
        start = np.clip(v, 0, t - length)
        lo = np.maximum(v + length - scored, 0) - start
        hi = np.minimum(v + length, t) - start
        return WindowDraw(trial, start, lo, hi)
