"""Product mode (issue 13): per-channel cutoffs, causal fractions, zero-variance channels."""

from __future__ import annotations

import json
import warnings
import zipfile

import numpy as np
import pytest

from propanom_detect import DetectorFileError, MDistanceDetector, StreamFractions
from propanom_detect import windows as win
from propanom_detect.detector import _fingerprint
from propanom_detect.fileformat import FORMAT_VERSION, FORMAT_VERSION_PER_CHANNEL, read_header

N_SAMPLES, P = 150, 3
CHANNELS = ("a", "b", "c")
MODES = ("max", "per-channel")


def _concat(parts: list[StreamFractions]) -> StreamFractions:
    return StreamFractions(
        np.concatenate([p.sample_index for p in parts]),
        np.concatenate([p.overall for p in parts]),
        np.concatenate([p.per_window for p in parts]),
        np.concatenate([p.per_channel for p in parts]),
    )


def _walks(rng: np.random.Generator, m: int) -> np.ndarray:
    x = rng.normal(size=(m, N_SAMPLES, P)).cumsum(axis=1) * 0.2
    # Channel 0 heavy-tailed (like the tower pressure's refill timing), the others quiet.
    x[:, :, 0] += rng.standard_t(1.5, size=(m, N_SAMPLES))
    return x


@pytest.fixture(scope="module")
def data() -> tuple[np.ndarray, np.ndarray]:
    rng = np.random.default_rng(21)
    nominal = _walks(rng, 40)
    x = _walks(rng, 4)
    x[0, 70:80, 2] += 2.0
    return nominal, x


@pytest.fixture(scope="module", params=[((1, 20, 100), (1, 1, 5)), ((1, 8, 30), (1, 2, 3))])
def fitted(request, data) -> dict[str, MDistanceDetector]:
    nominal, _ = data
    windows, strides = request.param
    return {
        mode: MDistanceDetector(windows, strides, cutoff_folds=5, cutoff=mode).fit(
            nominal, channels=CHANNELS
        )
        for mode in MODES
    }


def _run(det: MDistanceDetector, trial: np.ndarray):
    stream = det.stream()
    provisional, finals = [], []
    for t in range(trial.shape[0]):
        prov, fin = stream.push(t, trial[t], channels=CHANNELS)
        provisional.append(prov)
        finals.append(fin)
    finals.append(stream.flush())
    return _concat(provisional), _concat(finals)


# ---------------------------------------------------------------------- per-channel cutoffs
def test_per_channel_fraction_is_max_of_scaled_channels(fitted, data) -> None:
    _, x = data
    det_max, det_pc = fitted["max"], fitted["per-channel"]
    wf_pc, wf_max = det_pc.window_fractions(x), det_max.window_fractions(x)
    n = N_SAMPLES
    fbs = []
    for k, fit in enumerate(det_pc.fits):
        # Same moments and cutoffs in both modes; only the combination differs.
        np.testing.assert_array_equal(fit.cutoff_channel, det_max.fits[k].cutoff_channel)
        np.testing.assert_array_equal(wf_pc[k].channel, wf_max[k].channel)
        np.testing.assert_array_equal(wf_pc[k].fraction, wf_pc[k].channel.max(axis=1))
        dist = wf_max[k].channel * fit.cutoff_channel[None]
        np.testing.assert_allclose(wf_max[k].fraction, dist.max(axis=1) / fit.cutoff, rtol=1e-12)
        fbs.append(win.forward_backward(wf_pc[k].fraction, fit.spec.span, n)[2])
    exists = np.stack([win.window_exists(s, n) for s in det_pc.specs])
    want = win.overall_fraction(np.stack(fbs, axis=1), exists)
    res = det_pc.fractions(x)
    np.testing.assert_array_equal(res.overall, want)
    # Per-channel fractions do not depend on the mode; F_ovr >= each channel's F^p only in
    # per-channel mode (there it is their maximum up to the min/max order).
    np.testing.assert_array_equal(res.per_channel, det_max.fractions(x).per_channel)


def test_heavy_tailed_channel_does_not_blind_quiet_ones(fitted, data) -> None:
    nominal, _ = data
    det_max, det_pc = fitted["max"], fitted["per-channel"]
    fit_max, fit_pc = det_max.fits[0], det_pc.fits[0]  # T = 1
    # The heavy-tailed channel sets the cutoff of the maximum at every start.
    assert np.all(fit_max.cutoff >= fit_max.cutoff_channel[0])
    ratio = fit_max.cutoff / fit_pc.cutoff_channel[1]
    assert np.median(ratio) > 1.5
    # A step on a quiet channel of 1.3 times its own cutoff, the heavy channel at its mean.
    x = nominal[:2].copy()
    mean, std = det_pc.norm_mean, det_pc.norm_std
    x[:, :, 0] = fit_pc.mu[:, 0, 0] * std[0] + mean[0]
    sd = fit_pc.chol[:, 1, 0, 0]  # sqrt(Sigma + theta^2) of the point window
    x[:, :, 1] = (fit_pc.mu[:, 1, 0] + 1.3 * fit_pc.cutoff_channel[1] * sd) * std[1] + mean[1]
    x[:, :, 2] = fit_pc.mu[:, 2, 0] * std[2] + mean[2]
    wf_max = det_max.window_fractions(x)[0].fraction
    wf_pc = det_pc.window_fractions(x)[0].fraction
    # Per-channel mode flags it everywhere; the paper's mode only where the heavy channel's
    # tail does not set the cutoff above the step.
    np.testing.assert_allclose(wf_pc, 1.3, rtol=1e-6)
    np.testing.assert_array_equal(wf_max > 1, (ratio < 1.3)[None, :].repeat(2, axis=0))
    assert np.mean(wf_max > 1) < 0.5


def test_stream_equals_batch_in_both_modes(fitted, data) -> None:
    _, x = data
    for mode in MODES:
        det = fitted[mode]
        res = det.fractions(x)
        causal = det.causal_fractions(x)
        for m in range(x.shape[0]):
            prov, fin = _run(det, x[m])
            np.testing.assert_array_equal(fin.sample_index, np.arange(N_SAMPLES))
            np.testing.assert_array_equal(fin.overall, res.overall[m])
            np.testing.assert_array_equal(fin.per_window, res.forward_backward[m].T)
            np.testing.assert_array_equal(fin.per_channel, res.per_channel[m].T)
            np.testing.assert_array_equal(prov.overall, causal[m])


def test_modes_differ(fitted, data) -> None:
    _, x = data
    a = fitted["max"].fractions(x).overall
    b = fitted["per-channel"].fractions(x).overall
    assert not np.array_equal(a, b)


def test_settings_fingerprint_and_validation(fitted, data) -> None:
    nominal, _ = data
    det_max, det_pc = fitted["max"], fitted["per-channel"]
    assert det_max.settings()["cutoff"] == "max"
    assert det_pc.settings()["cutoff"] == "per-channel"
    assert MDistanceDetector().cutoff == "max"
    # The paper's mode keeps the fingerprint formula of detectors fitted before the option.
    old = {k: v for k, v in det_max.settings().items() if k != "cutoff"}
    assert det_max.fingerprint == _fingerprint(nominal, CHANNELS, old)
    assert det_pc.fingerprint != det_max.fingerprint
    with pytest.raises(ValueError, match="cutoff must be one of"):
        MDistanceDetector(cutoff="per_channel")


# ---------------------------------------------------------------------- file format
def _rewrite_header(path, change) -> None:
    with np.load(path, allow_pickle=False) as z:
        arrays = {k: z[k] for k in z.files}
    h = json.loads(arrays["header"].tobytes().decode())
    change(h)
    arrays["header"] = np.frombuffer(json.dumps(h).encode(), dtype=np.uint8)
    with open(path, "wb") as fh:
        np.savez(fh, **arrays)


def test_file_round_trip_per_channel_and_old_files(fitted, data, tmp_path) -> None:
    _, x = data
    det_pc, det_max = fitted["per-channel"], fitted["max"]
    path = tmp_path / "pc.npz"
    det_pc.save(path)
    h = read_header(path)
    assert h["cutoff"] == "per-channel" and h["format_version"] == FORMAT_VERSION_PER_CHANNEL
    loaded = MDistanceDetector.load(path)
    assert loaded.settings() == det_pc.settings() and loaded.fingerprint == det_pc.fingerprint
    np.testing.assert_array_equal(loaded.fractions(x).overall, det_pc.fractions(x).overall)
    np.testing.assert_array_equal(loaded.causal_fractions(x), det_pc.causal_fractions(x))

    # A file written before the option (no "cutoff" key, version 1) loads as "max".
    old = tmp_path / "old.npz"
    det_max.save(old)
    assert read_header(old)["format_version"] == FORMAT_VERSION
    _rewrite_header(old, lambda h: h.pop("cutoff"))
    assert zipfile.is_zipfile(old)
    loaded = MDistanceDetector.load(old)
    assert loaded.cutoff == "max" and loaded.fingerprint == det_max.fingerprint
    np.testing.assert_array_equal(loaded.fractions(x).overall, det_max.fractions(x).overall)

    # A per-channel header under version 1 (what an old writer could never produce) and an
    # unknown mode are refused.
    _rewrite_header(path, lambda h: h.update(format_version=FORMAT_VERSION))
    with pytest.raises(DetectorFileError, match="cutoff 'per-channel'"):
        MDistanceDetector.load(path)
    _rewrite_header(path, lambda h: h.update(format_version=2, cutoff="median"))
    with pytest.raises(DetectorFileError, match="cutoff"):
        MDistanceDetector.load(path)


# ---------------------------------------------------------------------- causal fractions
def test_causal_fractions_are_backward_windows_and_causal(fitted, data) -> None:
    _, x = data
    for mode in MODES:
        det = fitted[mode]
        causal = det.causal_fractions(x, channels=CHANNELS, chunk_size=3)
        wf = det.window_fractions(x, per_channel=False)
        back = np.full((x.shape[0], len(wf), N_SAMPLES), -np.inf)
        for k, w in enumerate(wf):
            back[:, k, w.spec.span :] = w.fraction
        np.testing.assert_array_equal(causal, back.max(axis=1))
        # Changing the future does not change the past.
        y = x.copy()
        y[:, 100:] += 5.0
        np.testing.assert_array_equal(det.causal_fractions(y)[:, :100], causal[:, :100])


def test_causal_fractions_with_nan_equal_stream(fitted, data) -> None:
    _, x = data
    det = fitted["per-channel"]
    y = x[:1].copy()
    y[0, 60, 1] = np.nan
    causal = det.causal_fractions(y, allow_nan=True)[0]
    stream = det.stream()
    prov = []
    for t in range(N_SAMPLES):
        try:
            p, _ = stream.push(t, y[0, t])
        except ValueError as err:  # the bad sample: recorded, result attached
            p, _ = err.result
        prov.append(p.overall)
    np.testing.assert_array_equal(np.concatenate(prov), causal)
    assert np.isnan(causal[60]) and not np.isnan(causal[:60]).any()


# ---------------------------------------------------------------------- zero variance, many P
def test_many_channels_with_zero_nominal_variance() -> None:
    """40 channels, most identically 0 (or a fixed level) in every nominal run."""
    rng = np.random.default_rng(5)
    n_ch, n = 40, 200
    nominal = np.zeros((30, n, n_ch))
    nominal[:, :, :7] = rng.normal(size=(30, n, 7)).cumsum(axis=1) * 0.1
    nominal[:, :, 7] = rng.normal(size=n)[None, :]  # a fixed level per sample, no dispersion
    nominal[3, 50:60, 8] = 0.7  # mostly zero, once nonzero
    # channels 9..39: exactly 0 always
    x = np.zeros((3, n, n_ch))
    x[:, :, :7] = nominal[:3, :, :7]
    x[:, :, 7] = nominal[0, :, 7]
    x[1, 120, 9] = 1e-3  # a deviation on an always-zero channel
    x[2, 150, 7] += 1e-6  # a deviation on the fixed level
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        with np.errstate(all="raise"):
            for mode in MODES:
                det = MDistanceDetector(cutoff_folds=5, cutoff=mode).fit(nominal)
                res = det.fractions(x)
                causal = det.causal_fractions(x)
                assert np.isfinite(res.overall).all() and np.isfinite(res.per_channel).all()
                assert np.isfinite(causal).all()
                pc = res.per_channel
                # Matching zero-variance channels score exactly 0 (the mostly-zero channel
                # where no window touches its one nonzero stretch).
                assert (pc[0, 9:] == 0).all() and (pc[0, 7] == 0).all()
                assert (pc[0, 8, 160:] == 0).all() and (pc[0, 8, 50:60] > 0).all()
                # Deviations: large but finite.
                assert 1e6 < pc[1, 9, 120] < 1e300 and res.anomalous[1, 120]
                assert 1e3 < pc[2, 7, 150] < 1e300
                if mode == "per-channel":
                    # The paper's mode misses this one: the dispersed channels set the cutoff.
                    assert res.anomalous[2, 150] and causal[2, 150] > 1e3
                    assert causal[1, 120] > 1e6
                prov, fin = [], []
                stream = det.stream()
                for t in range(n):
                    p_, f_ = stream.push(t, x[1, t])
                    prov.append(p_.overall)
                    fin.append(f_.overall)
                np.testing.assert_array_equal(np.concatenate(fin), res.overall[1])
                np.testing.assert_array_equal(np.concatenate(prov), causal[1])
