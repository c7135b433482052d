"""Shared CLI plumbing: one-line errors, thread and device setup."""

from __future__ import annotations

import argparse
import os
import sys
from collections.abc import Callable
from typing import Any, NoReturn


class CliError(Exception):
    """A user error: printed as one line, exit status 2."""


class Parser(argparse.ArgumentParser):
    """argparse that reports bad input in one line (no usage dump)."""

    def error(self, message: str) -> NoReturn:
        self.exit(2, f"{self.prog}: error: {message} (see --help)\n")


def json_default(o: Any) -> Any:
    """``json.dumps(default=...)`` for numpy: arrays as lists, numpy scalars as Python ones."""
    import numpy as np

    if isinstance(o, np.ndarray):
        return o.tolist()
    if isinstance(o, np.generic):
        return o.item()
    raise TypeError(type(o).__name__)


def run_main(prog: str, body: Callable[[], int]) -> int:
    """Run a CLI body; known errors become one readable line and exit status 2."""
    from propanom_classify.modelfile import ModelFileError
    from propanom_sim.dataset import DatasetError

    try:
        return body()
    except (CliError, DatasetError, ModelFileError, FileNotFoundError, ValueError) as e:
        print(f"{prog}: error: {e}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print(f"{prog}: interrupted", file=sys.stderr)
        return 130


def setup_torch(device: str, threads: int | None) -> str:
    """Set the CPU thread count (default: all cores) and check the device exists."""
    import torch

    n = threads if threads else (os.cpu_count() or 1)
    if n < 1:
        raise CliError(f"--threads must be >= 1, got {threads}")
    torch.set_num_threads(n)
    if device not in ("cpu", "cuda"):
        raise CliError(f"--device must be cpu or cuda, got {device!r}")
    if device == "cuda" and not torch.cuda.is_available():
        raise CliError("--device cuda: no CUDA device is available (this torch is CPU-only?)")
    return device
