"""The shipped model (models/propanom-lstm.pt) on freshly simulated trials it never saw."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from propanom_sim import catalog, sample_settings, simulate

MODELS = Path(__file__).resolve().parents[1] / "models"
#: Fresh seeds: small integers, while the experiment's trial seeds are 63-bit SeedSequence
#: draws (checked against the recorded training seeds below).
FRESH_SEEDS = range(9_000_000, 9_000_002)
#: Measured on these 50 trials when the model was shipped: macro F1 0.129 against the injected
#: labels (test split: 0.162; predicting nominal everywhere: 0.033), nominal samples classified
#: nominal 95.3 %. The bounds leave room for float differences across CPUs, not for a worse
#: model.
MIN_FRESH_MACRO_F1 = 0.10
MIN_NOMINAL_ACCURACY = 0.90


@pytest.fixture(scope="module")
def shipped():
    from propanom_classify import load_model

    path = MODELS / "propanom-lstm.pt"
    assert path.is_file(), "the shipped model is missing: see models/propanom-lstm.md"
    return load_model(path)


@pytest.fixture(scope="module")
def fresh():
    trials = [
        simulate(sample_settings(c, s)) for c in range(catalog.N_CLASSES) for s in FRESH_SEEDS
    ]
    return np.stack([t.sensors for t in trials]), np.stack([t.labels for t in trials])


def test_card_and_header_describe_the_model(shipped):
    card = (MODELS / "propanom-lstm.md").read_text()
    assert "propanom-experiment" in card and "Test split scores" in card
    header = shipped.header
    assert header["classes"] == list(catalog.CLASSES)
    assert header["channels"] == list(catalog.CHANNELS)
    assert header["training"]["labels"] == "relabeled"
    assert header["command"].startswith("propanom-experiment")
    train_seeds = set(json.loads((MODELS / "propanom-lstm.train-seeds.json").read_text()))
    assert not train_seeds & set(FRESH_SEEDS), "the fresh seeds must be unseen"


def test_accuracy_on_fresh_trials(shipped, fresh):
    from sklearn.metrics import precision_recall_fscore_support

    sensors, labels = fresh
    pred = shipped.predict_proba(sensors).argmax(-1)
    # Against the injected labels on unseen seeds, the model must do clearly better than the
    # predict-nominal baseline (macro F1 over the 25 classes present ~ 0.04) and near its
    # test-split score against the same kind of labels (models/propanom-lstm.md).
    _p, _r, f1, _ = precision_recall_fscore_support(
        labels.ravel(),
        pred.ravel(),
        labels=list(range(catalog.N_CLASSES)),
        average="macro",
        zero_division=0,
    )
    baseline = precision_recall_fscore_support(
        labels.ravel(),
        np.zeros(labels.size, int),
        labels=list(range(catalog.N_CLASSES)),
        average="macro",
        zero_division=0,
    )[2]
    assert f1 >= MIN_FRESH_MACRO_F1 > baseline
    nominal_accuracy = (pred[labels == 0] == 0).mean()
    assert nominal_accuracy >= MIN_NOMINAL_ACCURACY
