"""propanom_classify: dataset format, LSTM classifier, training, evaluation.

``from propanom_classify import load_model; model = load_model(path);
model.predict_proba(sensors)``. Torch is imported only when a model-side name is used, so
the dataset tools stay light.
"""

from __future__ import annotations

from typing import Any

__all__ = ["Classifier", "Dataset", "DatasetWriter", "LiveClassifier", "WindowScheme", "load_model"]

_LAZY = {
    "Dataset": "propanom_classify.dataset",
    "DatasetWriter": "propanom_classify.dataset",
    "WindowScheme": "propanom_classify.windows",
    "Classifier": "propanom_classify.model",
    "LiveClassifier": "propanom_classify.model",
    "load_model": "propanom_classify.modelfile",
}


def __getattr__(name: str) -> Any:
    if name in _LAZY:
        import importlib

        return getattr(importlib.import_module(_LAZY[name]), name)
    raise AttributeError(f"module 'propanom_classify' has no attribute {name!r}")
