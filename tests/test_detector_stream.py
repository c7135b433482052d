"""Streaming fractions: equal to batch, and the bad-input semantics."""

from __future__ import annotations

import numpy as np
import pytest

from propanom_detect import (
    BadSampleError,
    HorizonError,
    MDistanceDetector,
    SampleGapError,
    SampleOrderError,
    StreamClosedError,
    StreamFractions,
)

N_SAMPLES, P = 150, 3
CHANNELS = ("a", "b", "c")


def _concat(parts: list[StreamFractions]) -> StreamFractions:
    return StreamFractions(
        np.concatenate([p.sample_index for p in parts]),
        np.concatenate([p.overall for p in parts]),
        np.concatenate([p.per_window for p in parts]),
        np.concatenate([p.per_channel for p in parts]),
    )


@pytest.fixture(scope="module", params=[((1, 20, 100), (1, 1, 5)), ((1, 8, 30), (1, 2, 3))])
def fitted(request) -> tuple[MDistanceDetector, np.ndarray]:
    rng = np.random.default_rng(7)
    nominal = rng.normal(size=(25, N_SAMPLES, P)).cumsum(axis=1) * 0.2
    x = rng.normal(size=(3, N_SAMPLES, P)).cumsum(axis=1) * 0.2
    x[0, 70:80, 2] += 2.0
    windows, strides = request.param
    det = MDistanceDetector(windows, strides, cutoff_folds=5).fit(nominal, channels=CHANNELS)
    return det, x


def _run(det: MDistanceDetector, trial: np.ndarray, flush_at: int | None = None):
    stream = det.stream()
    provisional, finals = [], []
    for t in range(trial.shape[0] if flush_at is None else flush_at):
        prov, fin = stream.push(t, trial[t], channels=CHANNELS)
        provisional.append(prov)
        finals.append(fin)
    finals.append(stream.flush())
    return _concat(provisional), _concat(finals), stream


def test_stream_equals_batch_exactly(fitted) -> None:
    det, x = fitted
    res = det.fractions(x)
    for m in range(x.shape[0]):
        _, fin, _ = _run(det, x[m])
        np.testing.assert_array_equal(fin.sample_index, np.arange(N_SAMPLES))
        np.testing.assert_array_equal(fin.overall, res.overall[m])
        np.testing.assert_array_equal(fin.per_window, res.forward_backward[m].T)
        np.testing.assert_array_equal(fin.per_channel, res.per_channel[m].T)


def test_every_sample_final_once_and_last_push_flushes(fitted) -> None:
    det, x = fitted
    stream = det.stream()
    seen = []
    for t in range(N_SAMPLES):
        _, fin = stream.push(t, x[0, t])
        seen.extend(fin.sample_index.tolist())
        # A final never comes before its forward windows are complete.
        for s in fin.sample_index:
            for spec in det.specs:
                assert s + spec.span <= t or s >= spec.n_starts(N_SAMPLES)
    assert seen == list(range(N_SAMPLES))
    assert len(stream.flush()) == 0


def test_provisional_is_the_backward_window(fitted) -> None:
    det, x = fitted
    prov, _, _ = _run(det, x[0])
    wf = det.window_fractions(x[:1])
    for k, spec in enumerate(det.specs):
        t = np.arange(spec.span, N_SAMPLES)
        np.testing.assert_array_equal(prov.per_window[t, k], wf[k].fraction[0, t - spec.span])
        assert np.isnan(prov.per_window[: spec.span, k]).all()
    assert not np.isnan(prov.overall).any()


def test_causal_channel_fractions_are_the_streams_provisional_per_channel(fitted) -> None:
    det, x = fitted
    batch = det.causal_channel_fractions(x, channels=CHANNELS)
    assert batch.shape == x.shape
    for m in range(x.shape[0]):
        prov, _, _ = _run(det, x[m])
        np.testing.assert_array_equal(batch[m], prov.per_channel)
        # The overall causal fraction is the largest channel's (per-channel cutoffs).
        np.testing.assert_array_equal(np.nanmax(batch[m], axis=-1)[200:], prov.overall[200:])


def test_early_flush_treats_run_as_ending_there(fitted) -> None:
    det, x = fitted
    _, fin, stream = _run(det, x[0], flush_at=60)
    np.testing.assert_array_equal(fin.sample_index, np.arange(60))
    full = det.fractions(x[:1]).forward_backward[0]
    wf = det.window_fractions(x[:1])
    for k, spec in enumerate(det.specs):
        done = 60 - spec.span  # samples whose forward window completed before the flush
        if done > 0:
            np.testing.assert_array_equal(fin.per_window[:done, k], full[k, :done])
        # The rest: the backward window alone, or nothing.
        for t in range(max(done, 0), 60):
            if t >= spec.span:
                assert fin.per_window[t, k] == wf[k].fraction[0, t - spec.span]
            else:
                assert np.isnan(fin.per_window[t, k])
    with pytest.raises(StreamClosedError):
        stream.push(60, x[0, 60])
    stream.reset()
    stream.push(0, x[0, 0])


def test_nan_sample_marks_its_windows_unavailable_and_stream_goes_on(fitted) -> None:
    det, x = fitted
    trial = x[1].copy()
    stream = det.stream()
    finals = []
    for t in range(N_SAMPLES):
        values = trial[t].copy()
        if t == 40:
            values[1] = np.nan
        try:
            _, fin = stream.push(t, values)
        except BadSampleError as err:
            assert err.sample_index == 40 and err.reason == "non-finite"
            assert err.channels == ("b",)
            assert "non-finite" in str(err) and "b" in str(err)
            prov, fin = err.result
            assert np.isnan(prov.overall).all()
        finals.append(fin)
    finals.append(stream.flush())
    fin = _concat(finals)
    np.testing.assert_array_equal(stream.bad_samples, [40])
    # Same as batch on the data with NaN propagated.
    bad = trial.copy()
    bad[40, :] = np.nan  # a bad sample is bad on every channel
    want = det.fractions(bad[None], allow_nan=True)
    np.testing.assert_array_equal(fin.overall, want.overall[0])
    np.testing.assert_array_equal(fin.per_window, want.forward_backward[0].T)
    # Windows touching sample 40 are NaN; samples far from it are not.
    assert np.isnan(fin.overall[40])
    far = [t for t in range(N_SAMPLES) if abs(t - 40) > 100]
    assert not np.isnan(fin.overall[far]).any()
    wf = det.window_fractions(bad[None], allow_nan=True)
    for k, spec in enumerate(det.specs):
        touches = np.array(
            [
                40 in range(a, a + spec.span + 1, spec.stride)
                for a in range(spec.n_starts(N_SAMPLES))
            ]
        )
        assert np.array_equal(np.isnan(wf[k].fraction[0]), touches)


def test_gap_records_missing_samples_as_bad(fitted) -> None:
    det, x = fitted
    stream = det.stream()
    for t in range(10):
        stream.push(t, x[0, t])
    with pytest.raises(SampleGapError) as info:
        stream.push(13, x[0, 13])
    err = info.value
    assert err.missing == (10, 11, 12) and err.expected == 10
    prov, _ = err.result
    np.testing.assert_array_equal(prov.sample_index, [10, 11, 12, 13])
    np.testing.assert_array_equal(stream.bad_samples, [10, 11, 12])
    assert stream.n_received == 14
    stream.push(14, x[0, 14])  # keeps working


def test_repeated_out_of_order_and_past_horizon_are_rejected(fitted) -> None:
    det, x = fitted
    stream = det.stream()
    for t in range(5):
        stream.push(t, x[0, t])
    with pytest.raises(SampleOrderError) as info:
        stream.push(4, x[0, 4])
    assert info.value.kind == "repeated" and info.value.result is None
    with pytest.raises(SampleOrderError) as info:
        stream.push(2, x[0, 2])
    assert info.value.kind == "out-of-order"
    with pytest.raises(HorizonError):
        stream.push(N_SAMPLES, x[0, 0])
    with pytest.raises(HorizonError):
        stream.push(-1, x[0, 0])
    assert stream.n_received == 5
    stream.push(5, x[0, 5])  # state unchanged: 5 is next


def test_missing_and_mismatched_channels_are_bad_samples(fitted) -> None:
    det, x = fitted
    stream = det.stream()
    with pytest.raises(BadSampleError) as info:
        stream.push(0, x[0, 0, :2], channels=("a", "b"))
    assert info.value.reason == "missing-channels" and info.value.channels == ("c",)
    with pytest.raises(BadSampleError) as info:
        stream.push(1, x[0, 1], channels=("a", "c", "b"))
    assert info.value.reason == "channel-mismatch"
    with pytest.raises(BadSampleError) as info:
        stream.push(2, x[0, 2, :2])
    assert info.value.reason == "wrong-length"
    with pytest.raises(BadSampleError) as info:
        stream.push(3, x[0, 3], channels=("a", "b", "zzz"))
    assert info.value.channels == ("c",)
    np.testing.assert_array_equal(stream.bad_samples, [0, 1, 2, 3])
    prov, _ = stream.push(4, x[0, 4])
    assert np.isfinite(prov.per_window[0, 0])  # the 1-sample window of a good sample
