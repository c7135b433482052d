"""The monitor's study data and paired labels (propanom_classify.studies.study_data, study)."""

from __future__ import annotations

import numpy as np
import pytest

from propanom_classify.monitor import ALL_INPUTS, Monitor, nominal_inputs, run_inputs
from propanom_classify.studies import study_data
from propanom_classify.studies.study import paired_labels
from propanom_detect import MDistanceDetector
from propanom_detect.alarm import AlarmRule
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
    np.testing.assert_array_equal(cf[1], twin.astype(np.float32))
    assert ds.valve_features is not None and x.names == ALL_INPUTS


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
