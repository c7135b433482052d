"""GP validation data (Table A.2) and forward-backward localization."""

from __future__ import annotations

import numpy as np
import pytest

from propanom_detect.studies import gp
from propanom_detect.studies.gp_figures import f1_table, fit_gp_detector, sided_fractions


def test_nominal_kernel_is_rank_three_and_numerically_indefinite() -> None:
    t = gp.grid(150)
    check = gp.psd_check(gp.k_nom(t, t))
    assert check.rank == 3
    assert check.n_negative > 0  # roundoff: Cholesky would fail without clipping
    assert check.min_eigenvalue > -1e-10 * check.max_eigenvalue
    with pytest.raises(np.linalg.LinAlgError):
        np.linalg.cholesky(gp.k_nom(t, t))


def test_nominal_draws_are_quadratics_with_the_kernel_covariance() -> None:
    t = gp.grid(100)
    rng = np.random.default_rng(0)
    y = gp.nominal_trials(4000, t, rng)
    coef = np.polynomial.polynomial.polyfit(t, y.T, 2)
    resid = y.T - np.polynomial.polynomial.polyval(t, coef).T
    assert np.abs(resid).max() < 1e-9
    emp = np.cov(y, rowvar=False)
    np.testing.assert_allclose(emp, gp.k_nom(t, t), atol=0.15 * gp.k_nom(t, t).max())


def test_anomaly_kernel_differs_only_inside_the_window() -> None:
    t = gp.grid(100)
    diff = gp.k_anom(t, t, 0.3, 0.5) - gp.k_nom(t, t)
    inside = (t > 0.3) & (t < 0.5)
    assert np.all(diff[~inside] == 0) and np.all(diff[:, ~inside] == 0)
    assert np.all(np.diag(diff)[inside] > 0)
    assert gp.psd_check(gp.k_anom(t, t, 0.3, 0.5)).min_eigenvalue > -1e-10


@pytest.fixture(scope="module")
def gp_case():
    rng = np.random.default_rng(1)
    t = gp.grid(200)
    nominal = gp.nominal_trials(150, t, rng)
    anom = gp.anomaly_trials(t, gp.random_windows(30, 0.2, rng), rng)
    return nominal, anom


def test_forward_backward_localizes_better_than_either_side(gp_case) -> None:
    nominal, anom = gp_case
    det = fit_gp_detector(nominal, 10)
    fwd, bwd, fb = sided_fractions(det, anom.y)
    err = {
        name: gp.localization_error(f > 1, anom.truth)
        for name, f in (("forward", fwd), ("backward", bwd), ("fb", fb))
    }
    total = {k: s + e for k, (s, e) in err.items()}
    # Forward windows fire early (start error), backward windows late (end error); the
    # minimum takes the backward start and the forward end.
    assert total["fb"] < 0.6 * total["forward"] and total["fb"] < 0.6 * total["backward"]
    assert err["fb"][0] < 0.5 * err["forward"][0]
    assert err["fb"][1] < 0.5 * err["backward"][1]
    assert err["fb"][0] <= err["backward"][0] + 1.0
    assert err["fb"][1] <= err["forward"][1] + 1.0


def test_f1_peaks_at_short_windows() -> None:
    table = f1_table((1, 5, 40), (0.1,), n_nominal=100, n_anomaly=15, n_points=200, seed=3)
    assert table[0, 1] > 0.8 and table[0, 1] > table[0, 2] > table[0, 0]


def test_detected_interval_picks_the_run_overlapping_truth() -> None:
    det = np.array([1, 0, 0, 1, 1, 1, 0, 1, 0], dtype=bool)
    truth = np.array([0, 0, 0, 0, 1, 1, 1, 0, 0], dtype=bool)
    assert gp.detected_interval(det, truth) == (3, 5)
    assert gp.detected_interval(np.zeros(9, dtype=bool), truth) is None
    assert gp.localization_error(det[None], truth[None]) == (1.0, 1.0)
