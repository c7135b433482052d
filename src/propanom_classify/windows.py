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
