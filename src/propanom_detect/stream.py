"""Live detection fractions for one trial, one sample at a time.

``push(i, values)`` records sample ``i`` and returns ``(provisional, finals)``:

- ``provisional``: for the sample(s) just recorded, each window size's *backward* fraction
  (the window ending at the sample, complete at once) and their maximum. Not the final value:
  the forward window is still open.
- ``finals``: ``F_FB`` / ``F_ovr`` of earlier samples whose forward windows have just
  completed (or do not exist, near the end of the run), in sample order, each sample exactly
  once. After the last sample of the fitted horizon every sample is final; ``flush()`` at an
  earlier end of the trial finalizes the rest, treating the run as ending at the last sample
  received (forward windows that did not complete count as not existing).

The final values equal :meth:`MDistanceDetector.fractions` on the whole trial exactly (same
kernel, same operation order). Bad input is recorded, not guessed: a sample with NaN/inf,
missing channels or a wrong channel list, and every sample skipped by a gap, is stored as NaN,
so every window that contains it has NaN fractions (and so has any ``F_FB`` or ``F_ovr`` that
needs such a window); the stream goes on. See ``docs/detector.md`` for the exact semantics.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from propanom_detect.errors import (
    BadSampleError,
    HorizonError,
    SampleGapError,
    SampleOrderError,
    StreamClosedError,
)
from propanom_detect.kernels import stream_window
from propanom_detect.state import DetectorState


@dataclass
class StreamFractions:
    """Fractions of k samples.

    Attributes
    ----------
    sample_index
        ``(k,)`` int.
    overall
        ``(k,)``: the maximum over window sizes (provisional: of backward fractions; final:
        ``F_ovr``). NaN where unavailable.
    per_window
        ``(k, n_windows)``: provisional: backward-window fraction; final: ``F_FB``.
    per_channel
        ``(k, P)``: the same for each channel's own fraction.
    """

    sample_index: np.ndarray
    overall: np.ndarray
    per_window: np.ndarray
    per_channel: np.ndarray

    @property
    def anomalous(self) -> np.ndarray:
        """``(k,)`` bool: ``overall > 1`` (False where NaN)."""
        return self.overall > 1.0

    def __len__(self) -> int:
        return len(self.sample_index)


class DetectionStream:
    """Streaming detection fractions of one trial (see the module docstring)."""

    def __init__(self, detector: DetectorState) -> None:
        detector.require_fitted()
        assert detector.channels is not None and detector.n_samples is not None
        self.detector = detector
        self.channels = detector.channels
        self.n_samples = detector.n_samples
        self._fits = detector.fits
        self._spans = np.array([f.spec.span for f in self._fits])
        self._n_starts = np.array([f.spec.n_starts(self.n_samples) for f in self._fits])
        self._mean = detector.norm_mean
        self._std = detector.norm_std
        self._scratch = np.empty(len(self.channels))
        self._per_channel = detector.cutoff == "per-channel"
        self.reset()

    def reset(self) -> None:
        """Forget the trial: the next push must be sample 0."""
        n, n_channels = self.n_samples, len(self.channels)
        self._buf = np.full((n_channels, n, 1), np.nan)
        self._bad = np.zeros(n, dtype=bool)
        self._frac = [np.full(int(s), np.nan) for s in self._n_starts]
        self._chan = [np.full((n_channels, int(s)), np.nan) for s in self._n_starts]
        self._next = 0
        self._next_final = 0
        self._closed = False

    # ---------------------------------------------------------------- state
    @property
    def n_received(self) -> int:
        """Samples recorded so far (good or bad)."""
        return self._next

    @property
    def n_final(self) -> int:
        """Samples whose final fractions have been returned."""
        return self._next_final

    @property
    def bad_samples(self) -> np.ndarray:
        """Indices of the samples recorded as bad."""
        return np.flatnonzero(self._bad[: self._next])

    @property
    def lag(self) -> int:
        """Samples between receiving a sample and its final value (the largest span)."""
        return int(self._spans.max())

    # ---------------------------------------------------------------- input
    def push(
        self,
        sample_index: int,
        values: Sequence[float] | np.ndarray,
        channels: Sequence[str] | None = None,
    ) -> tuple[StreamFractions, StreamFractions]:
        """Record one sample; return ``(provisional, finals)``.

        Raises
        ------
        HorizonError, SampleOrderError, StreamClosedError
            The sample is rejected and the state is unchanged (``result`` is None).
        SampleGapError
            Samples were skipped: they are recorded as bad, this sample is recorded, and
            ``err.result`` holds the ``(provisional, finals)`` of all of them.
        BadSampleError
            NaN/inf values, wrong number of values, missing channels or a channel list that
            differs from the fitted one: the sample is recorded as bad and ``err.result``
            holds this push's ``(provisional, finals)``.
        """
        i = int(sample_index)
        if self._closed:
            raise StreamClosedError("stream flushed; call reset() for a new trial", i)
        if i < 0 or i >= self.n_samples:
            raise HorizonError(i, self.n_samples)
        if i < self._next:
            raise SampleOrderError(i, self._next)
        gap_from = self._next
        for j in range(gap_from, i):
            self._record(j, None)
        row, bad = self._validate(i, values, channels)
        self._record(i, row)
        result = (self._provisional(gap_from, i), self._emit_finals(i, flush=False))
        if i > gap_from:
            err = SampleGapError(i, gap_from, result)
            if bad is not None:
                err.args = (f"{err.args[0]}; also: {bad.args[0]}",)
            raise err
        if bad is not None:
            bad.result = result
            raise bad
        return result

    def flush(self) -> StreamFractions:
        """End the trial: return the final fractions of every sample not yet final."""
        if self._closed:
            return self._empty()
        self._closed = True
        return self._emit_finals(self._next - 1, flush=True)

    # ---------------------------------------------------------------- internals
    def _validate(
        self, i: int, values: Sequence[float] | np.ndarray, channels: Sequence[str] | None
    ) -> tuple[np.ndarray | None, BadSampleError | None]:
        """Normalized row, or None and the error describing why the sample is bad."""
        if channels is not None and tuple(channels) != self.channels:
            got = tuple(channels)
            missing = tuple(c for c in self.channels if c not in got)
            reason = "missing-channels" if missing else "channel-mismatch"
            names = missing or tuple(c for c in got if c not in self.channels) or got
            msg = (
                f"sample {i}: channel list {list(got)} differs from the fitted "
                f"{list(self.channels)}; sample recorded as bad"
            )
            return None, BadSampleError(msg, i, reason, names)
        v = np.asarray(values, dtype=np.float64).ravel()
        if v.shape[0] != len(self.channels):
            msg = (
                f"sample {i}: {v.shape[0]} values for {len(self.channels)} channels; "
                "sample recorded as bad"
            )
            return None, BadSampleError(msg, i, "wrong-length", ())
        finite = np.isfinite(v)
        if not finite.all():
            names = tuple(c for c, ok in zip(self.channels, finite, strict=True) if not ok)
            msg = f"sample {i}: non-finite value in {list(names)}; sample recorded as bad"
            return None, BadSampleError(msg, i, "non-finite", names)
        return (v - self._mean) / self._std, None

    def _record(self, j: int, row: np.ndarray | None) -> None:
        if row is None:
            self._bad[j] = True
        else:
            self._buf[:, j, 0] = row
        self._next = j + 1
        for w, fit in enumerate(self._fits):
            a = j - int(self._spans[w])
            if a < 0:
                continue
            stream_window(self._buf, a, fit.spec.stride, fit.mu[a], fit.chol[a], self._scratch)
            scaled = self._scratch / fit.cutoff_channel[:, a]
            self._chan[w][:, a] = scaled
            # The same arithmetic as the batch path, per cutoff mode (bit-identical).
            if self._per_channel:
                self._frac[w][a] = scaled.max()
            else:
                self._frac[w][a] = self._scratch.max() / fit.cutoff[a]

    def _provisional(self, lo: int, hi: int) -> StreamFractions:
        ts = np.arange(lo, hi + 1)
        n_w, n_c = len(self._fits), len(self.channels)
        per_window = np.full((len(ts), n_w), np.nan)
        per_channel_w = np.full((len(ts), n_w, n_c), np.nan)
        has_b = ts[:, None] >= self._spans[None, :]
        for w in range(n_w):
            ok = has_b[:, w]
            a = ts[ok] - self._spans[w]
            per_window[ok, w] = self._frac[w][a]
            per_channel_w[ok, w] = self._chan[w][:, a].T
        return StreamFractions(
            ts,
            _max_existing(per_window, has_b),
            per_window,
            _max_existing(per_channel_w, has_b[:, :, None], axis=1),
        )

    def _emit_finals(self, last: int, flush: bool) -> StreamFractions:
        lo = self._next_final
        if flush:
            hi = last
        else:
            # Sample t is final once, for every window size, its forward window is complete
            # (t + span <= last) or does not exist (t >= n_starts); emitted in order.
            hi = lo - 1
            while hi + 1 <= last and np.all(
                (hi + 1 + self._spans <= last) | (hi + 1 >= self._n_starts)
            ):
                hi += 1
        if hi < lo:
            return self._empty()
        ts = np.arange(lo, hi + 1)
        self._next_final = hi + 1
        n_w, n_c = len(self._fits), len(self.channels)
        fb = np.full((len(ts), n_w), np.nan)
        fbc = np.full((len(ts), n_w, n_c), np.nan)
        has_f = (ts[:, None] < self._n_starts[None, :]) & (ts[:, None] + self._spans <= last)
        has_b = ts[:, None] >= self._spans[None, :]
        for w in range(n_w):
            f = np.full(len(ts), np.nan)
            b = np.full(len(ts), np.nan)
            fc = np.full((len(ts), n_c), np.nan)
            bc = np.full((len(ts), n_c), np.nan)
            okf, okb = has_f[:, w], has_b[:, w]
            f[okf] = self._frac[w][ts[okf]]
            fc[okf] = self._chan[w][:, ts[okf]].T
            b[okb] = self._frac[w][ts[okb] - self._spans[w]]
            bc[okb] = self._chan[w][:, ts[okb] - self._spans[w]].T
            both = okf & okb
            fb[:, w] = np.where(both, np.minimum(f, b), np.where(okf, f, b))
            fbc[:, w] = np.where(both[:, None], np.minimum(fc, bc), np.where(okf[:, None], fc, bc))
        exists = has_f | has_b
        return StreamFractions(
            ts, _max_existing(fb, exists), fb, _max_existing(fbc, exists[:, :, None], axis=1)
        )

    def _empty(self) -> StreamFractions:
        n_w, n_c = len(self._fits), len(self.channels)
        return StreamFractions(
            np.zeros(0, dtype=np.int64), np.zeros(0), np.zeros((0, n_w)), np.zeros((0, n_c))
        )


def _max_existing(values: np.ndarray, exists: np.ndarray, axis: int = -1) -> np.ndarray:
    """Max over window sizes that exist; NaN if an existing one is NaN or none exists."""
    out = np.max(np.where(exists, values, -np.inf), axis=axis)
    return np.where(np.isneginf(out), np.nan, out)
