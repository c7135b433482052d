"""The detector file: a NumPy ``.npz`` archive read with ``allow_pickle=False``.

Layout (format version 1; version 2 is the same layout for a per-channel-cutoff detector, so
that a reader that predates the ``cutoff`` option refuses it instead of scoring it as
``"max"``), all arrays float64 unless noted:

- ``header``: uint8, UTF-8 JSON object with ``format`` (``"propanom-mdistance-detector"``),
  ``format_version`` (1 or 2), ``channels``, ``windows``, ``strides``, ``theta``, ``p_star``,
  ``cutoff_folds``, ``cutoff`` (``"max"`` or ``"per-channel"``; absent in files written
  before the option, which load as ``"max"``), ``n_nominal``, ``n_samples``, ``fingerprint``
  (sha256 of the nominal data and settings), ``normalization`` and ``propanom_version``.
- ``norm_mean``, ``norm_std``: ``(P,)`` channel normalization.
- per window size ``k`` (in ``windows`` order), with ``S`` starts and ``m`` points:
  ``w{k}_mu (S, P, m)``; ``w{k}_chol (S, P, m(m+1)/2)``, the upper Cholesky factor U of
  ``Sigma + theta^2 I`` packed row by row (``numpy.triu_indices(m)`` order);
  ``w{k}_cutoff (S,)``; ``w{k}_cutoff_channel (P, S)``.

Loading rebuilds exactly the fitted arrays, so a loaded detector scores bit-identically.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from propanom_detect.errors import DetectorFileError
from propanom_detect.state import DetectorState, WindowFit
from propanom_detect.windows import WindowSpec

FORMAT = "propanom-mdistance-detector"
FORMAT_VERSION = 1
#: Version written for per-channel cutoffs (same layout; older readers refuse it).
FORMAT_VERSION_PER_CHANNEL = 2
#: Versions this code reads.
READ_VERSIONS = (FORMAT_VERSION, FORMAT_VERSION_PER_CHANNEL)


def save_detector(det: DetectorState, path: str | Path) -> None:
    """Write a fitted detector's state (see the module docstring for the layout)."""
    from importlib.metadata import PackageNotFoundError, version

    try:
        pkg_version = version("propanom")
    except PackageNotFoundError:  # pragma: no cover - not installed
        pkg_version = "unknown"
    header = {
        "format": FORMAT,
        "format_version": (FORMAT_VERSION if det.cutoff == "max" else FORMAT_VERSION_PER_CHANNEL),
        "channels": list(det.channels or ()),
        **det.settings(),
        "n_nominal": det.n_nominal,
        "n_samples": det.n_samples,
        "fingerprint": det.fingerprint,
        "normalization": "per channel: (x - norm_mean) / norm_std over nominal trials and time",
        "propanom_version": pkg_version,
    }
    arrays = {
        "header": np.frombuffer(json.dumps(header).encode("utf-8"), dtype=np.uint8),
        "norm_mean": det.norm_mean,
        "norm_std": det.norm_std,
    }
    for k, fit in enumerate(det.fits):
        iu = np.triu_indices(fit.spec.points)
        arrays[f"w{k}_mu"] = fit.mu
        arrays[f"w{k}_chol"] = fit.chol[..., iu[0], iu[1]]
        arrays[f"w{k}_cutoff"] = fit.cutoff
        arrays[f"w{k}_cutoff_channel"] = fit.cutoff_channel
    with open(path, "wb") as fh:
        np.savez(fh, **arrays)


def read_header(path: str | Path) -> dict:
    """The JSON header of a detector file, without loading the arrays."""
    with np.load(path, allow_pickle=False) as z:
        return _header(z, path)


def load_state(path: str | Path) -> DetectorState:
    """Read a detector file; raises :class:`DetectorFileError` if it is not one.

    ``MDistanceDetector.load`` makes a detector of it (``MDistanceDetector.from_state``).
    """
    try:
        z = np.load(path, allow_pickle=False)
    except (OSError, ValueError) as exc:
        raise DetectorFileError(f"{path}: not a detector file ({exc})") from exc
    with z:
        h = _header(z, path)
        cutoff = h.get("cutoff", "max")
        expected_version = FORMAT_VERSION if cutoff == "max" else FORMAT_VERSION_PER_CHANNEL
        if h["format_version"] != expected_version:
            raise DetectorFileError(
                f"{path}: format version {h['format_version']} with cutoff {cutoff!r}; "
                f"expected version {expected_version}"
            )
        try:
            det = DetectorState(
                h["windows"], h["strides"], h["theta"], h["p_star"], h["cutoff_folds"], cutoff
            )
        except ValueError as exc:
            raise DetectorFileError(f"{path}: bad settings in the header ({exc})") from exc
        try:
            channels = tuple(h["channels"])
            n_samples = int(h["n_samples"])
            fits = [
                _window_fit(z, k, spec, n_samples, len(channels))
                for k, spec in enumerate(det.specs)
            ]
            det.set_fitted(
                channels,
                n_samples,
                int(h["n_nominal"]),
                z["norm_mean"],
                z["norm_std"],
                fits,
                h["fingerprint"],
            )
        except KeyError as exc:
            raise DetectorFileError(f"{path}: missing entry {exc}") from exc
    return det


def _header(z: np.lib.npyio.NpzFile, path: str | Path) -> dict:
    if "header" not in z.files:
        raise DetectorFileError(f"{path}: no header entry; not a detector file")
    try:
        h = json.loads(z["header"].tobytes().decode("utf-8"))
    except (UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise DetectorFileError(f"{path}: unreadable header ({exc})") from exc
    if h.get("format") != FORMAT:
        raise DetectorFileError(f"{path}: format {h.get('format')!r}, expected {FORMAT!r}")
    if h.get("format_version") not in READ_VERSIONS:
        raise DetectorFileError(
            f"{path}: format version {h.get('format_version')}, this code reads "
            f"{' and '.join(str(v) for v in READ_VERSIONS)}"
        )
    return h


def _window_fit(z, k: int, spec: WindowSpec, n_samples: int, n_channels: int) -> WindowFit:
    m = spec.points
    n_starts = spec.n_starts(n_samples)
    packed = z[f"w{k}_chol"]
    mu = z[f"w{k}_mu"]
    if mu.shape != (n_starts, n_channels, m) or packed.shape != (
        n_starts,
        n_channels,
        m * (m + 1) // 2,
    ):
        raise DetectorFileError(f"window {spec.size}: arrays do not match the header")
    chol = np.zeros((n_starts, n_channels, m, m))
    iu = np.triu_indices(m)
    chol[..., iu[0], iu[1]] = packed
    return WindowFit(
        spec, np.ascontiguousarray(mu), chol, z[f"w{k}_cutoff"], z[f"w{k}_cutoff_channel"]
    )
