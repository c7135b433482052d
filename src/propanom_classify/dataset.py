"""The dataset format, at its old path: it lives in :mod:`propanom_sim.data.dataset`.

The dataset is written by the bag converter and read by the detector's tools and by the
classifier, so it sits below both (docs/architecture.md). Every name this module ever offered
is re-exported here, so ``from propanom_classify.dataset import Dataset`` keeps working.
"""

from propanom_sim.data.dataset import (
    DEFAULT_FRACTIONS,
    FORMAT,
    HEADER,
    LABEL_SETS,
    SPLITS,
    VERSION,
    Dataset,
    DatasetError,
    DatasetWriter,
    InputView,
    stratified_split,
)

__all__ = [
    "DEFAULT_FRACTIONS",
    "FORMAT",
    "HEADER",
    "LABEL_SETS",
    "SPLITS",
    "VERSION",
    "Dataset",
    "DatasetError",
    "DatasetWriter",
    "InputView",
    "stratified_split",
]
