"""The classifier tools' CLI plumbing: the project's convention (:mod:`propanom_sim.cli`:
``Parser``, ``run_main``, exit 2 for usage errors and 1 for bad input) and thread and
device setup."""

from __future__ import annotations

import os
from typing import Any

from propanom_classify.errors import DeviceError
from propanom_sim.cli import Parser, run_main
from propanom_sim.errors import UsageError

__all__ = ["CliError", "Parser", "UsageError", "json_default", "run_main", "setup_torch"]


#: The old name of the usage error (exit 2): raised by command-line code about its arguments.
CliError = UsageError


def json_default(o: Any) -> Any:
    """``json.dumps(default=...)`` for numpy: arrays as lists, numpy scalars as Python ones."""
    import numpy as np

    if isinstance(o, np.ndarray):
        return o.tolist()
    if isinstance(o, np.generic):
        return o.item()
    raise TypeError(type(o).__name__)


def setup_torch(device: str, threads: int | None) -> str:
    """Set the CPU thread count (default: all cores) and check the device exists."""
    import torch

    n = threads if threads else (os.cpu_count() or 1)
    if n < 1:
        raise DeviceError(f"threads must be >= 1, got {threads}")
    torch.set_num_threads(n)
    if device not in ("cpu", "cuda"):
        raise DeviceError(f"device must be cpu or cuda, got {device!r}")
    if device == "cuda" and not torch.cuda.is_available():
        raise DeviceError("device cuda: no CUDA device is available (this torch is CPU-only?)")
    return device
