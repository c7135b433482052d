"""The model file: a ``torch.save`` of plain tensors plus a JSON header string.

Contents (a dict, loaded with ``torch.load(weights_only=True)``, so loading never unpickles
code): ``{"format": "propanom-lstm", "version": 1, "header": <JSON str>, "state_dict":
{name: tensor}}``. The header records what a reader needs to use and trust the weights:
channels, input names (``inputs``; absent in older files: the 7 sensor channels), classes,
hidden sizes, normalization, window scheme, the training data fingerprint
and label set, metrics, the command that produced it, and the torch version. safetensors is
not a project dependency, so the file uses torch's restricted loader instead.
"""

from __future__ import annotations

import json
import os
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import torch

from propanom_classify.errors import ModelFileError
from propanom_classify.model import Classifier, LSTMNet
from propanom_classify.windows import WindowScheme
from propanom_sim.catalog import CHANNELS, CLASSES, INPUT_SETS

FORMAT = "propanom-lstm"
VERSION = 1


def build_header(
    net: LSTMNet, scheme: WindowScheme, *, inputs: Sequence[str] = CHANNELS, **extra: Any
) -> dict[str, Any]:
    """The header fields every model file carries, plus ``extra`` (data, metrics, command).

    ``inputs``: the names of the network's input columns (a catalog.INPUT_SETS value).
    """
    inputs = list(inputs)
    if len(inputs) != net.n_channels:
        raise ValueError(f"{len(inputs)} input names for a network of {net.n_channels} inputs")
    return {
        "channels": list(CHANNELS),
        "inputs": inputs,
        "classes": list(CLASSES),
        "hidden": list(net.hidden),
        "normalization": (
            {"kind": "per-sample", "samples": net.norm_samples}  # statistics in the weights
            if net.norm_samples
            else {"kind": "per-channel", "mean": net.mean.tolist(), "std": net.std.tolist()}
        ),
        "window": scheme.to_json(),
        "torch_version": torch.__version__,
        **extra,
    }


def save_model(path: str | os.PathLike[str], net: LSTMNet, header: dict[str, Any]) -> None:
    """Write weights and header atomically (tmp file then rename)."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    state = {k: v.detach().cpu().contiguous() for k, v in net.state_dict().items()}
    blob = {"format": FORMAT, "version": VERSION, "header": json.dumps(header), "state_dict": state}
    tmp = path.with_name(path.name + ".tmp")
    torch.save(blob, tmp)
    os.replace(tmp, path)


def read_header(path: str | os.PathLike[str]) -> dict[str, Any]:
    """The JSON header of a model file."""
    return _read(path)[0]


def load_model(path: str | os.PathLike[str], device: str = "cpu") -> Classifier:
    """Load a model file into a :class:`Classifier` ready for ``predict_proba``."""
    header, state = _read(path)
    norm_samples = int(header.get("normalization", {}).get("samples", 0))
    net = LSTMNet(len(header["inputs"]), header["hidden"], len(header["classes"]), norm_samples)
    try:
        net.load_state_dict(state)
    except RuntimeError as e:
        raise ModelFileError(f"{path}: weights do not match the header: {e}") from None
    return Classifier(net, WindowScheme(**header["window"]), header, device)


def _read(path: str | os.PathLike[str]) -> tuple[dict[str, Any], dict[str, torch.Tensor]]:
    path = Path(path)
    if not path.is_file():
        raise ModelFileError(f"{path}: no such model file")
    try:
        blob = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as e:
        raise ModelFileError(f"{path}: not a readable model file ({type(e).__name__})") from None
    if not isinstance(blob, dict) or blob.get("format") != FORMAT:
        raise ModelFileError(f"{path}: not a {FORMAT} file")
    if blob.get("version") != VERSION:
        raise ModelFileError(f"{path}: version {blob.get('version')} unsupported")
    header = json.loads(blob["header"])
    if tuple(header["channels"]) != CHANNELS or tuple(header["classes"]) != CLASSES:
        raise ModelFileError(f"{path}: channels or classes differ from propanom_sim.catalog")
    # Files written before input sets existed take the 7 sensor channels.
    header.setdefault("inputs", list(CHANNELS))
    # A model may be older than the newest valve features: it takes the inputs it names.
    names = header["inputs"]
    unknown = [n for n in names if n not in INPUT_SETS["sensors+valves"]]
    if unknown:
        raise ModelFileError(f"{path}: inputs {unknown} are not in catalog.INPUT_SETS")
    if len(set(names)) != len(names):
        raise ModelFileError(f"{path}: inputs repeat a name")
    return header, blob["state_dict"]
