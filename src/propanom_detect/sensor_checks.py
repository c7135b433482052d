"""Sensor validation: the checks a ground team runs on each transducer, causal per sample.

A bad transducer is not a bad valve, and a ground team treats it very differently. The
plant's physics moves smoothly between samples and is seen through white transducer noise;
a failing transducer shows itself in ways the physics cannot:

- **dropout**: a non-finite value;
- **stuck**: the same value on ``stuck_samples`` consecutive samples (white noise never
  repeats a float);
- **noise**: the causal mean of the absolute second difference over ``noise_window``
  samples, in units of what the channel's noise gives, above its calibrated level;
- **step**: an isolated jump: one first difference far above the noise while the ones
  before and after are not (judged one sample late, at the sample after the jump).

The levels are fitted from nominal runs (the noise) and set by :meth:`SensorChecks.calibrate`
to a per-run budget over nominal runs and runs of the trained faults, so valve and plant
faults rarely trip them. Plain numpy; fitted like a scikit-learn estimator.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

#: Check codes (0: none).
DROPOUT, STUCK, NOISE, STEP = 1, 2, 3, 4
CHECK_NAMES = {DROPOUT: "dropout", STUCK: "stuck", NOISE: "noise", STEP: "step"}


class SensorChecks:
    """Per-channel transducer checks (see the module docstring).

    Parameters
    ----------
    stuck_samples:
        Consecutive identical values that make a stuck channel.
    noise_window:
        Samples of the causal mean of the absolute second difference.
    neighbor_sigmas:
        A jump counts as isolated when the differences beside it are below this many
        noise sigmas of a difference.
    """

    def __init__(
        self, stuck_samples: int = 4, noise_window: int = 10, neighbor_sigmas: float = 4.0
    ) -> None:
        if stuck_samples < 2:
            raise ValueError(f"stuck_samples must be >= 2, got {stuck_samples}")
        if noise_window < 1:
            raise ValueError(f"noise_window must be >= 1, got {noise_window}")
        self.stuck_samples = int(stuck_samples)
        self.noise_window = int(noise_window)
        self.neighbor_sigmas = float(neighbor_sigmas)

    # ------------------------------------------------------------------------ fitting
    def fit(self, nominal: np.ndarray, channels: Sequence[str] | None = None) -> SensorChecks:
        """Noise sigma per channel from nominal runs ``(N, T, P)``; levels at their nominal max."""
        x = _runs(nominal)
        if not np.isfinite(x).all():
            raise ValueError("nominal runs must be finite")
        self.channels_ = list(channels) if channels is not None else None
        d2 = np.diff(x, n=2, axis=-2).reshape(-1, x.shape[-1])
        # White noise of sigma s has second differences of sigma s sqrt(6); the median
        # absolute deviation ignores the kinks valve events put into a few samples.
        mad = np.median(np.abs(d2 - np.median(d2, axis=0)), axis=0)
        self.noise_sigma_ = np.where(mad > 0, mad / 0.6745 / np.sqrt(6.0), 1.0)
        noise, step = self.statistics(x)
        self.noise_level_ = np.nanmax(noise, axis=(0, 1))
        self.step_level_ = np.nanmax(step, axis=(0, 1))
        return self

    def statistics(self, x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(noise, step) statistics ``(N, T, P)`` of runs ``x``, in noise units; causal.

        Both count only what one channel does alone: the physics moves the channels of a
        volume (and the volumes a flow connects) together, so a kink or jump seen at the same
        sample on another channel is the plant's, not the transducer's."""
        from numpy.lib.stride_tricks import sliding_window_view

        x = _runs(x)
        sig = self.noise_sigma_
        d1 = np.diff(x, axis=-2) / (sig * np.sqrt(2.0))  # (N, T-1, P); ~N(0,1) on noise
        d2 = np.abs(np.diff(x, n=2, axis=-2)) / (sig * np.sqrt(6.0))  # |N(0,1)| on noise
        n, t, p = x.shape
        alone = _alone(d2, self.neighbor_sigmas)
        w = self.noise_window
        noise = np.full((n, t, p), np.nan)
        if d2.shape[1] >= w:
            # Median over the window / median of |N(0,1)|: 1 on noise, blind to a few kinks.
            med = np.median(sliding_window_view(np.where(alone, d2, 0.0), w, axis=1), axis=-1)
            noise[:, 1 + w :] = med / 0.6745
        # Step at sample k (d1 index k-1), judged at sample k+1: |d1[k-1]| with both
        # neighbours d1[k-2] and d1[k] small, and no other channel jumping at k.
        step = np.full((n, t, p), np.nan)
        jump = np.abs(d1[:, 1:-1])
        beside = np.maximum(np.abs(d1[:, :-2]), np.abs(d1[:, 2:]))
        isolated = (beside < self.neighbor_sigmas) & _alone(
            np.abs(d1[:, 1:-1]), self.neighbor_sigmas
        )
        step[:, 3:] = np.where(isolated, jump, 0.0)
        return noise, step

    def calibrate(
        self, runs: np.ndarray, budget: float = 0.01, margin: float = 1.3
    ) -> SensorChecks:
        """Raise the noise and step levels so at most ``budget`` of ``runs`` (nominal and
        trained-fault runs, none with a sensor fault) trip either check on any channel, then
        widen them by ``margin`` (1.3: no fresh nominal or trained-fault run of 30 + 72 held
        out tripped them, fitted on 80 nominal runs; 1.05 let 10 % of the nominal ones trip)."""
        noise, step = self.statistics(runs)
        peak = np.fmax(np.nanmax(noise, axis=1), 0.0)  # (N, P)
        peak_step = np.fmax(np.nanmax(step, axis=1), 0.0)
        q = 1.0 - budget / 2.0  # the budget shared by the two checks
        self.noise_level_ = margin * np.fmax(self.noise_level_, np.quantile(peak, q, axis=0))
        self.step_level_ = margin * np.fmax(self.step_level_, np.quantile(peak_step, q, axis=0))
        return self

    # ------------------------------------------------------------------------ checking
    def flags(self, x: np.ndarray) -> np.ndarray:
        """``(N, T, P)`` int8 check code per sample and channel (0: passes), causal."""
        x = _runs(x)
        out = np.zeros(x.shape, dtype=np.int8)
        noise, step = self.statistics(x)
        out[np.nan_to_num(step) > self.step_level_] = STEP
        out[np.nan_to_num(noise) > self.noise_level_] = NOISE
        same = np.zeros(x.shape, dtype=np.int64)
        eq = np.diff(x, axis=-2) == 0
        for t in range(1, x.shape[1]):  # consecutive repeats so far
            same[:, t] = np.where(eq[:, t - 1], same[:, t - 1] + 1, 0)
        out[same >= self.stuck_samples - 1] = STUCK
        out[~np.isfinite(x)] = DROPOUT
        return out

    def to_dict(self) -> dict:
        """The fitted checks as JSON-safe values (a monitor card holds them)."""
        return {
            "stuck_samples": self.stuck_samples,
            "noise_window": self.noise_window,
            "neighbor_sigmas": self.neighbor_sigmas,
            "channels": self.channels_,
            "noise_sigma": self.noise_sigma_.tolist(),
            "noise_level": self.noise_level_.tolist(),
            "step_level": self.step_level_.tolist(),
        }

    @classmethod
    def from_dict(cls, d: dict) -> SensorChecks:
        out = cls(int(d["stuck_samples"]), int(d["noise_window"]), float(d["neighbor_sigmas"]))
        out.channels_ = d.get("channels")
        for name in ("noise_sigma", "noise_level", "step_level"):
            setattr(out, f"{name}_", np.asarray(d[name], dtype=np.float64))
        return out

    def stream(self) -> SensorCheckStream:
        """The same flags one sample at a time (the live monitor)."""
        return SensorCheckStream(self)

    def first_fault(self, x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Per run: (sample index, channel) of the first failed check, (-1, -1) if none."""
        f = self.flags(x) > 0
        n = f.shape[0]
        at, channel = np.full(n, -1), np.full(n, -1)
        for i in range(n):
            hit = np.argwhere(f[i])
            if len(hit):
                at[i], channel[i] = hit[0]
        return at, channel


def _alone(z: np.ndarray, sigmas: float) -> np.ndarray:
    """(N, S, P) bool: no other channel is above ``sigmas`` at the same sample."""
    above = z > sigmas
    others = above.sum(axis=-1, keepdims=True) - above
    return others == 0


def _runs(x: np.ndarray) -> np.ndarray:
    x = np.asarray(x, dtype=np.float64)
    if x.ndim == 2:
        x = x[None]
    if x.ndim != 3 or x.shape[1] < 4:
        raise ValueError(f"runs must be (N, T >= 4, P), got {x.shape}")
    return x


class SensorCheckStream:
    """:meth:`SensorChecks.flags` sample by sample: the flags of the latest sample, equal to
    the batch flags (each statistic needs only the last ``noise_window + 2`` samples)."""

    def __init__(self, checks: SensorChecks) -> None:
        self.checks = checks
        self._recent: list[np.ndarray] = []
        self._same: np.ndarray | None = None

    def push(self, values: np.ndarray) -> np.ndarray:
        """(P,) int8 check codes of the next sample with channel ``values``."""
        c = self.checks
        x = np.asarray(values, dtype=np.float64)
        if self._recent:
            eq = x == self._recent[-1]
            assert self._same is not None
            self._same = np.where(eq, self._same + 1, 0)
        else:
            self._same = np.zeros(x.shape, dtype=np.int64)
        self._recent.append(x)
        del self._recent[: -(c.noise_window + 3)]
        out = np.zeros(x.shape, dtype=np.int8)
        if len(self._recent) >= 4:
            noise, step = c.statistics(np.stack(self._recent)[None])
            out[np.nan_to_num(step[0, -1]) > c.step_level_] = STEP
            if len(self._recent) > c.noise_window + 1:
                out[np.nan_to_num(noise[0, -1]) > c.noise_level_] = NOISE
        out[self._same >= c.stuck_samples - 1] = STUCK
        out[~np.isfinite(x)] = DROPOUT
        return out
