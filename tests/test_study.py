"""The monitor's study data and paired labels (propanom_classify.studies.study_data, study)."""

from __future__ import annotations

import numpy as np
import pytest

from propanom_classify.monitor import MODEL_INPUTS, Monitor, nominal_inputs, run_inputs
from propanom_classify.studies import study_data
from propanom_classify.studies.study import paired_labels
from propanom_detect import MDistanceDetector
from propanom_detect.alarm import AlarmRule, run_scores
from propanom_sim import catalog
from propanom_sim.twin.settings import nominal_settings
from propanom_sim.twin.simulate import simulate


class _NoClassifier:
    inputs = catalog.CHANNELS


@pytest.fixture(scope="module")
def study(tmp_path_factory):
    plan = [("n", 0, 41), ("fail-open", 12, 42), ("slow-opening", 4, 43)]
    ds = study_data.build(tmp_path_factory.mktemp("study") / "ds", plan, chunk=2)
    # Six nominal runs, in-sample cutoffs: a detector that flags nominal samples often.
    det = MDistanceDetector(windows=(1, 20), strides=(1, 1), cutoff="per-channel", cutoff_folds=0)
    det.fit(nominal_inputs(range(500, 506), catalog.CHANNELS), channels=catalog.CHANNELS)
    bounds = [[-5000.0, 5000.0], [-15000.0, 15000.0]]
    mon = Monitor(_NoClassifier(), det, AlarmRule(1.0, 3), shift_bounds=bounds)
    return ds, mon


def test_counterfactuals_are_the_fault_free_twins(study):
    ds, _ = study
    cf = study_data.counterfactual_inputs(ds)
    x = ds.inputs("sensors+valves")
    np.testing.assert_array_equal(cf[0], x[0])  # a nominal trial is its own counterfactual
    _, twin = run_inputs(simulate(nominal_settings(42)))
    np.testing.assert_array_equal(cf[1], twin[:, : len(MODEL_INPUTS)].astype(np.float32))
    assert ds.valve_features is not None and x.names == MODEL_INPUTS


def test_paired_labels_keep_what_only_the_fault_explains(study):
    ds, mon = study
    labels, flagged = paired_labels(mon, ds)
    assert (labels[0] == 0).all()  # nominal stays nominal, however often it is flagged
    assert flagged[0].any()  # (this detector does flag it)
    lim = mon.limit_fractions(np.asarray(ds.inputs("sensors+valves")[1], np.float64)).max(-1) > 1
    start = int(np.searchsorted(ds.times, ds.trials[1]["anomaly_start"]))
    assert lim[start:].any() and not lim[:start].any()
    # The uncommanded excursion is held: every sample from it on is the class, even where
    # the counterfactual's detector flags (pairing the valve check with itself).
    first = start + int(np.argmax(lim[start:]))
    assert (labels[1, first:] == 12).all()
    assert (labels[1, :start] == 0).all()
    assert set(np.unique(labels[2])) <= {0, 4} and (labels[2] == 4).any()


def test_the_band_gets_what_the_other_parts_leave_of_the_budget(tmp_path):
    """fit_band: the margin is the smallest at which the whole alarm (the monitor's parts and
    the band) alarms at most the budget of the calibration runs, exactly on them."""
    import torch

    from propanom_classify.model import Classifier, LSTMNet
    from propanom_classify.studies.study import fit_band, monitor_alarmed
    from propanom_classify.windows import WindowScheme

    fit = study_data.build(tmp_path / "fit", [(f"n{s}", 0, s) for s in range(600, 612)])
    calib = study_data.build(tmp_path / "calib", [(f"c{s}", 0, s) for s in range(700, 710)])
    det = MDistanceDetector(windows=(1,), strides=(1,), cutoff="per-channel", cutoff_folds=0)
    det.fit(nominal_inputs(range(500, 506), catalog.CHANNELS), channels=catalog.CHANNELS)
    torch.manual_seed(0)
    net = LSTMNet(n_channels=len(MODEL_INPUTS), hidden=(6,))
    x = nominal_inputs(range(500, 502), MODEL_INPUTS).reshape(-1, len(MODEL_INPUTS))
    net.set_normalization(x.mean(0), x.std(0))
    clf = Classifier(net, WindowScheme(), header={"inputs": list(MODEL_INPUTS)})

    def monitor(threshold: float, band=None) -> Monitor:
        return Monitor(
            clf,
            det,
            AlarmRule(threshold, 3),
            classifier_rule=AlarmRule(1.99, 3),  # above an untrained net
            band=band,
        )

    xc = calib.inputs("sensors+valves")[:]
    quiet = monitor(1e9)  # nothing but the band can alarm
    band = fit_band(quiet, fit, calib, budget=0.2)
    assert band.n_nominal_ == sum(fit.trials[i]["class_id"] == 0 for i in fit.split["train"])
    assert band.calibration_.calibration_run_rate == 0.2 and band.margin > 0
    assert monitor_alarmed(monitor(1e9, band), xc).sum() == 2
    band.margin *= 1 - 1e-9  # any narrower: one run more
    assert monitor_alarmed(monitor(1e9, band), xc).sum() == 3
    # Runs the other parts alarm already spend the budget first.
    scores = np.sort(run_scores(monitor(1.0).causal_fraction(np.asarray(xc, np.float64)), 3))
    noisy = monitor(float(scores[-2] + scores[-1]) / 2)  # its detector alarms one run
    assert monitor_alarmed(noisy, xc).sum() == 1
    assert (
        monitor_alarmed(monitor(noisy.rule.threshold, fit_band(noisy, fit, calib, 0.2)), xc).sum()
        == 2
    )
    # A budget the other parts spend already: the band adds no run.
    spent = monitor(noisy.rule.threshold, fit_band(noisy, fit, calib, budget=0.05))
    assert monitor_alarmed(spent, xc).sum() == 1
