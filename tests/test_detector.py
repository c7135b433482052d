"""The fast detector against a direct numpy implementation of the definition."""

from __future__ import annotations

import numpy as np
import pytest

from propanom_detect import MDistanceDetector
from propanom_detect import reference as ref
from propanom_detect.fitting import NominalSet, fit_window
from propanom_detect.windows import WindowSpec, forward_backward

N, N_SAMPLES, P = 30, 150, 3


def _data(seed: int, n_trials: int, n: int = N_SAMPLES, p: int = P) -> np.ndarray:
    rng = np.random.default_rng(seed)
    t = np.linspace(0.0, 1.0, n)
    curve = np.sin(6 * t)[None, :, None] * rng.normal(1.0, 0.2, size=(n_trials, 1, p))
    noise = rng.normal(size=(n_trials, n, p))
    smooth = 0.5 * (noise + np.roll(noise, 1, axis=1))
    return curve + 0.3 * smooth + np.arange(p)[None, None, :]


@pytest.fixture(scope="module")
def data() -> tuple[np.ndarray, np.ndarray]:
    nominal = _data(0, N)
    x = _data(1, 6)
    x[0, 60:75, 1] += 1.5  # an anomaly
    x[1, 5:9, 0] -= 3.0
    return nominal, x


def _rel(a: np.ndarray, b: np.ndarray) -> float:
    assert a.shape == b.shape
    assert np.array_equal(np.isnan(a), np.isnan(b))
    ok = ~np.isnan(b)
    return float(np.max(np.abs(a[ok] - b[ok]) / np.abs(b[ok])))


CASES = [((1, 20, 100), (1, 1, 5)), ((1, 8, 30), (1, 2, 3)), ((4,), (1,))]


@pytest.mark.parametrize(("windows", "strides"), CASES)
def test_in_sample_matches_reference(data, windows, strides) -> None:
    nominal, x = data
    det = MDistanceDetector(windows, strides, cutoff_folds=0).fit(nominal)
    want = ref.detect(nominal, x, windows, strides, folds=0)
    got = det.fractions(x)
    wf = det.window_fractions(x)
    for k, fit in enumerate(det.fits):
        assert _rel(fit.cutoff, want["cutoff"][k]) < 1e-9
        assert _rel(fit.cutoff_channel, want["cutoff_channel"][k]) < 1e-9
        assert _rel(wf[k].fraction * fit.cutoff, want["distance"][k]) < 1e-9
        assert _rel(wf[k].fraction, want["fraction"][k]) < 1e-9
        assert _rel(got.forward_backward[:, k], want["fb"][k]) < 1e-9
    assert _rel(got.overall, want["overall"]) < 1e-9
    assert _rel(got.per_channel, want["per_channel"]) < 1e-9
    assert np.array_equal(got.anomalous, got.overall > 1)


def test_short_run_leaves_samples_without_a_window(data) -> None:
    """n = 150 < 2 * 95 + 1: samples 55..94 have no 100-sample window (NaN), F_ovr skips it."""
    nominal, x = data
    det = MDistanceDetector(cutoff_folds=0).fit(nominal)
    fb = det.fractions(x).forward_backward
    assert np.isnan(fb[:, 2, 55:95]).all()
    assert not np.isnan(fb[:, 2, :55]).any() and not np.isnan(fb[:, 2, 95:]).any()
    assert not np.isnan(det.fractions(x).overall).any()


@pytest.mark.parametrize(("windows", "strides"), CASES[:2])
def test_cross_fitted_cutoffs_match_explicit_refits(data, windows, strides) -> None:
    nominal, x = data
    det = MDistanceDetector(windows, strides, cutoff_folds=5).fit(nominal)
    want = ref.detect(nominal, x, windows, strides, folds=5)
    for k, fit in enumerate(det.fits):
        assert _rel(fit.cutoff, want["cutoff"][k]) < 1e-9
        assert _rel(fit.cutoff_channel, want["cutoff_channel"][k]) < 1e-9
    assert _rel(det.fractions(x).overall, want["overall"]) < 1e-9


def test_final_moments_use_all_nominal_trials(data) -> None:
    """Cross-fitting changes only the cutoffs, not the scoring moments."""
    nominal, x = data
    a = MDistanceDetector(cutoff_folds=0).fit(nominal)
    b = MDistanceDetector(cutoff_folds=3).fit(nominal)
    for fa, fb_ in zip(a.fits, b.fits, strict=True):
        # Equal up to the order the per-fold sums are added in.
        np.testing.assert_allclose(fa.mu, fb_.mu, rtol=1e-12, atol=1e-14)
        np.testing.assert_allclose(fa.chol, fb_.chol, rtol=1e-10, atol=1e-14)
    ra, rb = a.window_fractions(x), b.window_fractions(x)
    for wa, wb, fa, fb_ in zip(ra, rb, a.fits, b.fits, strict=True):
        np.testing.assert_allclose(wa.fraction * fa.cutoff, wb.fraction * fb_.cutoff, rtol=1e-9)


def test_cross_fitted_cutoffs_exceed_in_sample(data) -> None:
    """In-sample distances are biased low, so held-out cutoffs are larger (20-point window)."""
    nominal, _ = data
    a = MDistanceDetector(cutoff_folds=0).fit(nominal)
    b = MDistanceDetector(cutoff_folds=5).fit(nominal)
    assert np.median(b.fits[1].cutoff / a.fits[1].cutoff) > 1.2


def test_fold_assignment_is_documented_modulo() -> None:
    from propanom_detect.fitting import fold_assignment

    assert fold_assignment(7, 3).tolist() == [0, 1, 2, 0, 1, 2, 0]
    assert fold_assignment(4, 0).tolist() == [0, 0, 0, 0]


def test_normalization_is_applied(data) -> None:
    nominal, x = data
    det = MDistanceDetector(cutoff_folds=0).fit(nominal)
    np.testing.assert_allclose(det.norm_mean, nominal.mean(axis=(0, 1)))
    np.testing.assert_allclose(det.norm_std, nominal.std(axis=(0, 1)))
    # An affine change of units in a channel changes nothing.
    scaled = det.fractions(x).overall
    det2 = MDistanceDetector(cutoff_folds=0).fit(nominal * 1e5 + 3e6)
    np.testing.assert_allclose(det2.fractions(x * 1e5 + 3e6).overall, scaled, rtol=1e-6)


def test_fit_window_single_start_by_hand() -> None:
    """One window start, checked against the formula written out."""
    rng = np.random.default_rng(3)
    xn = rng.normal(size=(12, 1, 6))  # (N, P, n)
    spec = WindowSpec(6, 2)  # points 0, 2, 4
    _, chol, dist = fit_window(NominalSet.build(xn, 0), spec, 1e-4)
    w = xn[:, 0, [0, 2, 4]]
    a = np.cov(w, rowvar=False) + 1e-8 * np.eye(3)
    np.testing.assert_allclose(chol[0, 0].T @ chol[0, 0], a, rtol=1e-12)
    diff = w - w.mean(axis=0)
    d = np.sqrt(np.einsum("ij,ij->i", diff, np.linalg.solve(a, diff.T).T))
    np.testing.assert_allclose(dist[0, 0, :], d, rtol=1e-10)


def test_forward_backward_by_hand() -> None:
    frac = np.array([[1.0, 5.0, 2.0, 0.5]])  # 4 starts, span 2, n = 6
    fwd, bwd, fb = forward_backward(frac, 2, 6)
    assert np.allclose(fwd[0, :4], frac[0]) and np.isnan(fwd[0, 4:]).all()
    assert np.allclose(bwd[0, 2:], frac[0]) and np.isnan(bwd[0, :2]).all()
    np.testing.assert_array_equal(fb[0], [1.0, 5.0, 1.0, 0.5, 2.0, 0.5])


def test_sample_without_dispersion_gives_finite_fractions() -> None:
    """A channel identical in every nominal trial at some samples: no 0/0, deviations flagged."""
    nominal = _data(4, 20)
    nominal[:, :30, 0] = 1.0  # e.g. a level that starts at a fixed value
    nominal[:, :30, 1] = 2.0
    nominal[:, :30, 2] = 3.0
    det = MDistanceDetector(cutoff_folds=4).fit(nominal)
    x = _data(5, 2)
    x[:, :30] = nominal[0, :30]
    x[1, 10, 0] += 1e-6
    res = det.fractions(x)
    assert np.isfinite(res.overall).all() and np.isfinite(res.per_channel).all()
    assert not res.anomalous[0, :10].any()
    assert res.anomalous[1, 10]
