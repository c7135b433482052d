"""propanom_classify: LSTM classifier, training, evaluation, the operator monitor.

``from propanom_classify import load_model; model = load_model(path);
model.predict_proba(sensors)``; ``from propanom_classify import assess; assess(trials)``: the
operator state of each run by the shipped monitor (docs/monitor.md). Torch is imported only
when a model-side name is used, so the dataset tools stay light. ``Dataset`` and
``DatasetWriter`` are :mod:`propanom_sim.data.dataset`'s (the format sits below detect and
classify).
"""

from __future__ import annotations

from typing import Any

__all__ = [
    "Assessment",
    "Classifier",
    "Dataset",
    "DatasetWriter",
    "LiveClassifier",
    "Monitor",
    "WindowScheme",
    "assess",
    "load_model",
    "load_monitor",
]

_LAZY = {
    "Dataset": "propanom_sim.data.dataset",
    "DatasetWriter": "propanom_sim.data.dataset",
    "WindowScheme": "propanom_classify.windows",
    "Classifier": "propanom_classify.model",
    "LiveClassifier": "propanom_classify.model",
    "load_model": "propanom_classify.modelfile",
    "assess": "propanom_classify.monitor",
    "Assessment": "propanom_classify.monitor",
    "Monitor": "propanom_classify.monitor",
    "load_monitor": "propanom_classify.monitor",
    "commission": "propanom_classify.commissioning",
}


def __getattr__(name: str) -> Any:
    if name in _LAZY:
        import importlib

        return getattr(importlib.import_module(_LAZY[name]), name)
    raise AttributeError(f"module 'propanom_classify' has no attribute {name!r}")
