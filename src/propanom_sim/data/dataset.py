"""The on-disk training dataset: one directory of memory-mapped ``.npy`` arrays plus JSON.

Layout (format ``propanom-dataset``, version 1; docs/classifier.md has the full table)::

    DATASET/
      dataset.json          header, written last: format, version, shapes, channels, classes,
                            per-array digests, split seed; its presence marks a complete set
      sensors.npy           (N, T, 7) float32, SI units, columns = catalog.CHANNELS
      labels_truth.npy      (N, T) int16, class id per sample from the injection
      labels_relabeled.npy  (N, T) int16, optional, written by ``Dataset.set_labels``
      valve_position.npy    (N, T, 5) float32, columns = catalog.VALVES
      valve_command.npy     (N, T, 5) bool
      lrv_lockup.npy        (N, T) bool
      valve_features.npy    (N, T, 27) float32, optional: the causal valve-telemetry
                            features (catalog.VALVE_FEATURES, propanom_sim.twin.valve_features)
      times.npy             (T,) float64, elapsed time of each sample [s]
      trials.json           per trial: trial_id, class_id, seed, anomaly_start/end [s],
                            settings, source
      split.json            train/val/test trial indices, seed, fractions, method

Every array is opened with ``np.load(mmap_mode="r")``, so a 15000-trial set (about 1.1 GB of
sensors) is never read whole. The writer streams trials in one at a time, so the bag
converter and the generator never hold the whole set either.
"""

from __future__ import annotations

import hashlib
import json
import os
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from numpy.lib.format import open_memmap

from propanom_sim.catalog import (
    CHANNELS,
    CLASSES,
    DURATION,
    INPUT_SETS,
    N_CLASSES,
    N_SAMPLES,
    VALVE_FEATURES,
    VALVES,
    is_novel,
    require_trained,
    sample_times,
)
from propanom_sim.errors import DatasetError

FORMAT = "propanom-dataset"
VERSION = 1
HEADER = "dataset.json"
LABEL_SETS = ("truth", "relabeled")
SPLITS = ("train", "val", "test")
DEFAULT_FRACTIONS = (0.8, 0.1, 0.1)

#: name -> (trailing shape given n_channels/n_valves, dtype); leading dims are (N, T).
_FIELDS: dict[str, tuple[tuple[int, ...], np.dtype]] = {
    "sensors": ((len(CHANNELS),), np.dtype(np.float32)),
    "labels_truth": ((), np.dtype(np.int16)),
    "valve_position": ((len(VALVES),), np.dtype(np.float32)),
    "valve_command": ((len(VALVES),), np.dtype(np.bool_)),
    "lrv_lockup": ((), np.dtype(np.bool_)),
}
#: Optional fields: written when the writer is asked for them, None in a dataset without them.
_OPTIONAL: dict[str, tuple[tuple[int, ...], np.dtype]] = {
    "valve_features": ((len(VALVE_FEATURES),), np.dtype(np.float32)),
}


def _digest() -> Any:
    return hashlib.blake2b(digest_size=16)


def _hash_array_chunks(arr: np.ndarray, chunk: int = 256) -> str:
    """Digest of an array's bytes, read in chunks of trials (memmap-friendly).

    Bytes only, the same stream the writer hashes trial by trial; shape and dtype enter the
    fingerprint separately.
    """
    h = _digest()
    for i in range(0, arr.shape[0], chunk):
        h.update(np.ascontiguousarray(arr[i : i + chunk]).tobytes())
    return h.hexdigest()


def _refuse_novel(class_id: Any, where: str) -> None:
    """DatasetError for an out-of-catalog fault id: those are for evaluation only."""
    if is_novel(class_id):
        try:
            require_trained(class_id, where)
        except ValueError as e:
            raise DatasetError(str(e)) from None


def _check_labels(name: str, labels: np.ndarray, where: str) -> None:
    if labels.size and (labels.min() < 0 or labels.max() >= N_CLASSES):
        bad = labels[(labels < 0) | (labels >= N_CLASSES)][0]
        _refuse_novel(int(bad), f"{where}: field '{name}'")
        raise DatasetError(f"{where}: field '{name}' has class id {bad}, not in 0..{N_CLASSES - 1}")


def stratified_split(
    class_ids: np.ndarray,
    seed: int,
    fractions: Sequence[float] = DEFAULT_FRACTIONS,
) -> tuple[dict[str, np.ndarray], str]:
    """Split trial indices into train/val/test, stratified by class, reproducible from ``seed``.

    Uses scikit-learn's ``train_test_split(stratify=...)`` twice. Sets too small for that (a
    class with one trial, or fewer val/test trials than classes) fall back to a per-class
    allocation with the same fractions (largest remainder), so tiny test sets still split.
    Returns the indices (each sorted) and the method used.
    """
    from sklearn.model_selection import train_test_split

    class_ids = np.asarray(class_ids)
    n = len(class_ids)
    f_train, f_val, f_test = (float(f) for f in fractions)
    if min(f_train, f_val, f_test) < 0 or abs(f_train + f_val + f_test - 1.0) > 1e-9:
        raise DatasetError(f"split fractions must be >= 0 and sum to 1, got {tuple(fractions)}")
    idx = np.arange(n)
    try:
        rest_frac = f_val + f_test
        train, rest = train_test_split(
            idx, test_size=rest_frac, random_state=seed, stratify=class_ids
        )
        val, test = train_test_split(
            rest,
            test_size=f_test / rest_frac,
            random_state=seed + 1,
            stratify=class_ids[rest],
        )
        method = "sklearn.train_test_split(stratify=class_id)"
    except ValueError:
        rng = np.random.default_rng(seed)
        parts: dict[str, list[np.ndarray]] = {s: [] for s in SPLITS}
        for c in np.unique(class_ids):
            members = rng.permutation(idx[class_ids == c])
            m = len(members)
            n_val = round(m * f_val)
            n_test = round(m * f_test)
            if m >= 3 and f_val > 0:
                n_val = max(n_val, 1)
            if m >= 3 and f_test > 0:
                n_test = max(n_test, 1)
            n_train = max(m - n_val - n_test, 0)
            parts["train"].append(members[:n_train])
            parts["val"].append(members[n_train : n_train + n_val])
            parts["test"].append(members[n_train + n_val :])
        train, val, test = (np.concatenate(parts[s]) if parts[s] else idx[:0] for s in SPLITS)
        method = "per-class allocation (set too small for stratified train_test_split)"
    return {
        "train": np.sort(train).astype(np.int64),
        "val": np.sort(val).astype(np.int64),
        "test": np.sort(test).astype(np.int64),
    }, method


class DatasetWriter:
    """Stream trials into a new dataset directory, one at a time, in index order.

    ``DatasetWriter(path, n_trials, n_samples)`` preallocates memory-mapped arrays for
    ``n_trials``; :meth:`add` validates and writes one trial; :meth:`close` writes the split
    and the header. Used as a context manager, it closes on success and leaves an incomplete
    directory (no ``dataset.json``, refused by :meth:`Dataset.open`) on error. Closing after
    fewer trials than planned (skipped bags) shrinks the arrays to the trials written.
    """

    def __init__(
        self,
        path: str | os.PathLike[str],
        n_trials: int,
        n_samples: int,
        *,
        times: np.ndarray | None = None,
        overwrite: bool = False,
        valve_features: bool = False,
    ) -> None:
        if n_trials < 1 or n_samples < 1:
            raise DatasetError(f"n_trials and n_samples must be >= 1, got {n_trials}, {n_samples}")
        self.path = Path(path)
        if self.path.exists() and any(self.path.iterdir()) and not overwrite:
            raise DatasetError(f"{self.path}: exists and is not empty (pass overwrite=True)")
        self.path.mkdir(parents=True, exist_ok=True)
        (self.path / HEADER).unlink(missing_ok=True)
        (self.path / "labels_relabeled.npy").unlink(missing_ok=True)  # stale from an overwrite
        (self.path / "valve_features.npy").unlink(missing_ok=True)
        self._fields = dict(_FIELDS)
        if valve_features:
            self._fields["valve_features"] = _OPTIONAL["valve_features"]
        self.n_trials = int(n_trials)
        self.n_samples = int(n_samples)
        if times is None:
            times = (
                sample_times()
                if self.n_samples == N_SAMPLES
                else np.linspace(0.0, DURATION, self.n_samples)
            )
        times = np.asarray(times, dtype=np.float64)
        if times.shape != (self.n_samples,):
            raise DatasetError(f"times has shape {times.shape}, expected ({self.n_samples},)")
        np.save(self.path / "times.npy", times)
        self.times = times
        self._arrays = {
            name: open_memmap(
                self.path / f"{name}.npy",
                mode="w+",
                dtype=dtype,
                shape=(self.n_trials, self.n_samples, *tail),
            )
            for name, (tail, dtype) in self._fields.items()
        }
        self._hashes = {name: _digest() for name in self._fields}
        self._trials: list[dict[str, Any]] = []
        self._ids: set[str] = set()
        self._closed = False

    @property
    def n_written(self) -> int:
        """Trials written so far."""
        return len(self._trials)

    def add(
        self,
        *,
        trial_id: str,
        sensors: np.ndarray,
        labels: np.ndarray,
        valve_position: np.ndarray,
        valve_command: np.ndarray,
        lrv_lockup: np.ndarray,
        class_id: int,
        anomaly_start: float | None,
        valve_features: np.ndarray | None = None,
        anomaly_end: float | None,
        seed: int | None = None,
        settings: Mapping[str, Any] | None = None,
        source: str | None = None,
        times: np.ndarray | None = None,
    ) -> int:
        """Validate one trial and write it at the next index; returns that index.

        Refuses (DatasetError naming the trial and field) a wrong shape, non-finite sensors,
        a class id out of range, sample times off the dataset's grid (when ``times`` is
        given), a duplicate trial id, or a full writer. Nothing is padded.
        """
        if self._closed:
            raise DatasetError(f"{self.path}: writer is closed")
        i = len(self._trials)
        where = f"trial {trial_id!r} (index {i})"
        _refuse_novel(class_id, where)
        if i >= self.n_trials:
            raise DatasetError(f"{where}: writer is full ({self.n_trials} trials planned)")
        if str(trial_id) in self._ids:
            raise DatasetError(f"{where}: duplicate trial_id")
        given = {
            "sensors": sensors,
            "labels_truth": labels,
            "valve_position": valve_position,
            "valve_command": valve_command,
            "lrv_lockup": lrv_lockup,
            "valve_features": valve_features,
        }
        if valve_features is not None and "valve_features" not in self._fields:
            raise DatasetError(f"{where}: valve_features given to a writer without them")
        checked: dict[str, np.ndarray] = {}
        for name, (tail, dtype) in self._fields.items():
            if given[name] is None:
                raise DatasetError(f"{where}: field '{name}' is required by this writer")
            a = np.asarray(given[name])
            want = (self.n_samples, *tail)
            field = "labels" if name == "labels_truth" else name
            if a.shape != want:
                raise DatasetError(f"{where}: field '{field}' has shape {a.shape}, expected {want}")
            if dtype.kind == "f" and not np.isfinite(a).all():
                bad = int(np.argwhere(~np.isfinite(a))[0][0])
                raise DatasetError(f"{where}: field '{field}' is not finite at sample {bad}")
            if name == "labels_truth":
                if not np.issubdtype(a.dtype, np.integer):
                    raise DatasetError(f"{where}: field 'labels' must be integer, got {a.dtype}")
                _check_labels(field, a, where)
            checked[name] = a.astype(dtype, copy=False)
        if times is not None:
            t = np.asarray(times, dtype=np.float64)
            if t.shape != self.times.shape or not np.allclose(t, self.times, rtol=0, atol=1e-6):
                raise DatasetError(f"{where}: field 'times' is not the dataset's sample grid")
        if not 0 <= int(class_id) < N_CLASSES:
            raise DatasetError(f"{where}: class_id {class_id} not in 0..{N_CLASSES - 1}")
        for name, a in checked.items():
            self._arrays[name][i] = a
            self._hashes[name].update(np.ascontiguousarray(a).tobytes())
        self._trials.append(
            {
                "trial_id": str(trial_id),
                "class_id": int(class_id),
                "seed": None if seed is None else int(seed),
                "anomaly_start": _none_if_nan(anomaly_start),
                "anomaly_end": _none_if_nan(anomaly_end),
                "settings": _jsonable(dict(settings or {})),
                "source": source,
            }
        )
        self._ids.add(str(trial_id))
        return i

    def add_trial(self, trial: Any, *, trial_id: str, seed: int | None = None, **info: Any) -> int:
        """Add a ``propanom_sim`` Trial-like object (sensors, labels, valve_*, lrv_lockup, ...)."""
        settings = info.pop("settings", None)
        if settings is None:
            s = getattr(trial, "settings", None)
            if s is not None and hasattr(s, "__dataclass_fields__"):
                from dataclasses import asdict

                settings = asdict(s)
                if getattr(s, "design", None) is not None and s.design.is_default:
                    del settings["design"]  # the twin's own build: recorded by its absence
            elif isinstance(s, Mapping):
                settings = s
        features = None
        if "valve_features" in self._fields:
            from propanom_sim.twin.valve_features import trial_valve_features

            features = trial_valve_features(trial)
        return self.add(
            trial_id=trial_id,
            valve_features=features,
            sensors=trial.sensors,
            labels=trial.labels,
            valve_position=trial.valve_position,
            valve_command=trial.valve_command,
            lrv_lockup=trial.lrv_lockup,
            class_id=int(trial.class_id),
            anomaly_start=getattr(trial, "anomaly_start", None),
            anomaly_end=getattr(trial, "anomaly_end", None),
            seed=seed,
            settings=settings,
            times=getattr(trial, "time", None),
            **info,
        )

    def close(
        self, *, split_seed: int = 0, fractions: Sequence[float] = DEFAULT_FRACTIONS
    ) -> Dataset:
        """Shrink to the trials written if fewer, write split and header; returns the dataset."""
        if self._closed:
            raise DatasetError(f"{self.path}: writer is already closed")
        n = len(self._trials)
        if n == 0:
            raise DatasetError(f"{self.path}: no trials were written")
        for a in self._arrays.values():
            a.flush()
        if n < self.n_trials:
            self._shrink(n)
        self._arrays.clear()
        class_ids = np.array([t["class_id"] for t in self._trials])
        split, method = stratified_split(class_ids, split_seed, fractions)
        _write_json(self.path / "trials.json", self._trials)
        _write_json(
            self.path / "split.json",
            {
                "seed": int(split_seed),
                "fractions": [float(f) for f in fractions],
                "method": method,
                **{s: split[s].tolist() for s in SPLITS},
            },
        )
        header = {
            "format": FORMAT,
            "version": VERSION,
            "n_trials": n,
            "n_samples": self.n_samples,
            "channels": list(CHANNELS),
            "valves": list(VALVES),
            **(
                {"valve_features": list(VALVE_FEATURES)} if "valve_features" in self._fields else {}
            ),
            "classes": list(CLASSES),
            "arrays": {
                name: {
                    "shape": [n, self.n_samples, *tail],
                    "dtype": dtype.str,
                    "digest": self._hashes[name].hexdigest(),
                }
                for name, (tail, dtype) in self._fields.items()
            },
            "label_sets": ["truth"],
        }
        _write_json(self.path / HEADER, header)
        self._closed = True
        return Dataset.open(self.path)

    def _shrink(self, n: int) -> None:
        """Copy the first ``n`` trials of every array into right-sized files (rare path)."""
        for name, a in self._arrays.items():
            tmp = self.path / f"{name}.tmp.npy"
            b = open_memmap(tmp, mode="w+", dtype=a.dtype, shape=(n, *a.shape[1:]))
            for i in range(0, n, 256):
                b[i : i + 256] = a[i : min(i + 256, n)]
            b.flush()
            del b
            os.replace(tmp, self.path / f"{name}.npy")

    def __enter__(self) -> DatasetWriter:
        return self

    def __exit__(self, exc_type: Any, exc: Any, tb: Any) -> None:
        if exc_type is None and not self._closed:
            self.close()


@dataclass
class Dataset:
    """An opened dataset: memory-mapped arrays, split indices and per-trial metadata."""

    path: Path
    header: dict[str, Any]
    sensors: np.ndarray
    labels_truth: np.ndarray
    valve_position: np.ndarray
    valve_command: np.ndarray
    lrv_lockup: np.ndarray
    times: np.ndarray
    trials: list[dict[str, Any]]
    split: dict[str, np.ndarray]
    split_info: dict[str, Any]
    labels_relabeled: np.ndarray | None = None
    valve_features: np.ndarray | None = None

    @classmethod
    def open(cls, path: str | os.PathLike[str]) -> Dataset:
        """Open a complete dataset read-only; DatasetError names a missing or mismatched part."""
        path = Path(path)
        if not path.is_dir():
            raise DatasetError(f"{path}: no such dataset directory")
        if not (path / HEADER).is_file():
            raise DatasetError(f"{path}: no {HEADER} (not a dataset, or its writer never closed)")
        header = json.loads((path / HEADER).read_text())
        if header.get("format") != FORMAT:
            raise DatasetError(f"{path}: format is {header.get('format')!r}, expected {FORMAT!r}")
        if header.get("version") != VERSION:
            raise DatasetError(f"{path}: version {header.get('version')} unsupported")
        if tuple(header["channels"]) != CHANNELS or tuple(header["classes"]) != CLASSES:
            raise DatasetError(f"{path}: channels or classes differ from propanom_sim.catalog")
        arrays = {}
        for name, spec in header["arrays"].items():
            f = path / f"{name}.npy"
            if not f.is_file():
                raise DatasetError(f"{path}: missing {f.name}")
            a = np.load(f, mmap_mode="r")
            if list(a.shape) != spec["shape"] or a.dtype.str != spec["dtype"]:
                raise DatasetError(
                    f"{path}: {f.name} is {a.shape} {a.dtype.str}, "
                    f"header says {tuple(spec['shape'])} {spec['dtype']}"
                )
            arrays[name] = a
        split_raw = json.loads((path / "split.json").read_text())
        split = {s: np.asarray(split_raw[s], dtype=np.int64) for s in SPLITS}
        trials = json.loads((path / "trials.json").read_text())
        for t in trials:
            _refuse_novel(t.get("class_id"), f"{path}: trial {t.get('trial_id')!r}")
        if len(trials) != header["n_trials"]:
            raise DatasetError(
                f"{path}: trials.json has {len(trials)} trials, header says {header['n_trials']}"
            )
        if "valve_features" in arrays and tuple(header.get("valve_features", ())) != VALVE_FEATURES:
            raise DatasetError(f"{path}: valve features differ from propanom_sim.catalog")
        relabeled = arrays.pop("labels_relabeled", None)
        return cls(
            path=path,
            header=header,
            times=np.load(path / "times.npy"),
            trials=trials,
            split=split,
            split_info={k: v for k, v in split_raw.items() if k not in SPLITS},
            labels_relabeled=relabeled,
            **arrays,
        )

    @property
    def n_trials(self) -> int:
        return int(self.header["n_trials"])

    @property
    def n_samples(self) -> int:
        return int(self.header["n_samples"])

    @property
    def class_ids(self) -> np.ndarray:
        """(N,) class id of each trial."""
        return np.array([t["class_id"] for t in self.trials], dtype=np.int64)

    def anomaly_window(self) -> tuple[np.ndarray, np.ndarray]:
        """(N,) anomaly start and end times [s]; NaN for nominal trials."""
        start = np.array(
            [np.nan if t["anomaly_start"] is None else t["anomaly_start"] for t in self.trials]
        )
        end = np.array(
            [np.nan if t["anomaly_end"] is None else t["anomaly_end"] for t in self.trials]
        )
        return start, end

    def inputs(self, input_set: str = "sensors") -> InputView:
        """The model/detector inputs of ``input_set`` (catalog.INPUT_SETS), read lazily."""
        if input_set not in INPUT_SETS:
            raise DatasetError(f"input set must be one of {tuple(INPUT_SETS)}, got {input_set!r}")
        if input_set == "sensors":
            return InputView((self.sensors,), INPUT_SETS[input_set])
        if self.valve_features is None:
            raise DatasetError(
                f"{self.path}: has no valve_features (made from bags without valve telemetry)"
            )
        return InputView((self.sensors, self.valve_features), INPUT_SETS[input_set])

    def labels(self, which: str = "truth") -> np.ndarray:
        """The (N, T) label array of a label set: ``truth`` or ``relabeled``."""
        if which == "truth":
            return self.labels_truth
        if which == "relabeled":
            if self.labels_relabeled is None:
                raise DatasetError(f"{self.path}: has no relabeled labels (run the relabel tool)")
            return self.labels_relabeled
        raise DatasetError(f"label set must be one of {LABEL_SETS}, got {which!r}")

    def set_labels(self, which: str, labels: np.ndarray) -> None:
        """Store a new label set (only ``relabeled``) and record its digest in the header."""
        if which != "relabeled":
            raise DatasetError(f"only the 'relabeled' label set can be written, got {which!r}")
        labels = np.asarray(labels)
        want = (self.n_trials, self.n_samples)
        if labels.shape != want:
            raise DatasetError(f"relabeled labels have shape {labels.shape}, expected {want}")
        if not np.issubdtype(labels.dtype, np.integer):
            raise DatasetError(f"relabeled labels must be integer, got {labels.dtype}")
        _check_labels("labels_relabeled", labels, f"{self.path}")
        name = "labels_relabeled"
        tmp = self.path / f"{name}.tmp.npy"
        out = open_memmap(tmp, mode="w+", dtype=np.int16, shape=want)
        out[:] = labels
        out.flush()
        del out
        os.replace(tmp, self.path / f"{name}.npy")
        self.labels_relabeled = np.load(self.path / f"{name}.npy", mmap_mode="r")
        self.header["arrays"][name] = {
            "shape": list(want),
            "dtype": np.dtype(np.int16).str,
            "digest": _hash_array_chunks(self.labels_relabeled),
        }
        self.header["label_sets"] = list(LABEL_SETS)
        _write_json(self.path / HEADER, self.header)

    def fingerprint(self, labels: str = "truth") -> str:
        """Content fingerprint of sensors + one label set + split: digests stored at write time.

        Cheap (no array is reread); :meth:`verify` recomputes the digests from the files.
        """
        arrays = self.header["arrays"]
        key = "labels_truth" if labels == "truth" else "labels_relabeled"
        if key not in arrays:
            raise DatasetError(f"{self.path}: has no {labels!r} labels")
        h = _digest()
        for name in ("sensors", key):
            h.update(repr((arrays[name]["shape"], arrays[name]["dtype"])).encode())
            h.update(arrays[name]["digest"].encode())
        h.update(json.dumps({s: self.split[s].tolist() for s in SPLITS}).encode())
        return h.hexdigest()

    def verify(self) -> None:
        """Recompute every array digest from disk; DatasetError naming the first mismatch."""
        for name, spec in self.header["arrays"].items():
            if _hash_array_chunks(getattr(self, name)) != spec["digest"]:
                raise DatasetError(f"{self.path}: {name}.npy digest mismatch (file changed)")


class InputView:
    """Columns of several (N, T, C_i) arrays side by side, read per index as float32.

    ``view[idx]`` indexes the leading (trial, sample) axes of every part and concatenates
    the channels, so a memory-mapped set is read only where asked.
    """

    def __init__(self, parts: Sequence[np.ndarray], names: Sequence[str]) -> None:
        self.parts = tuple(parts)
        self.names = tuple(names)
        n = sum(p.shape[-1] for p in self.parts)
        if n != len(self.names):
            raise DatasetError(f"input parts have {n} channels, names {len(self.names)}")

    @property
    def shape(self) -> tuple[int, ...]:
        return (*self.parts[0].shape[:-1], len(self.names))

    def __len__(self) -> int:
        return self.parts[0].shape[0]

    def __getitem__(self, idx: Any) -> np.ndarray:
        blocks = [np.asarray(p[idx], dtype=np.float32) for p in self.parts]
        return blocks[0] if len(blocks) == 1 else np.concatenate(blocks, axis=-1)


def _none_if_nan(x: Any) -> float | None:
    if x is None:
        return None
    x = float(x)
    return None if np.isnan(x) else x


def _jsonable(obj: Any) -> Any:
    """Settings dicts may hold numpy scalars/arrays and enums; make them plain JSON."""
    if isinstance(obj, Mapping):
        return {str(k): _jsonable(v) for k, v in obj.items()}
    if isinstance(obj, list | tuple):
        return [_jsonable(v) for v in obj]
    if isinstance(obj, np.ndarray):
        return obj.tolist()
    if isinstance(obj, np.generic):
        obj = obj.item()
    if isinstance(obj, float) and not np.isfinite(obj):
        return None  # strict JSON has no NaN/inf
    if hasattr(obj, "value") and not isinstance(obj, int | float | str | bool):
        return _jsonable(obj.value)
    return obj


def _write_json(path: Path, obj: Any) -> None:
    tmp = path.with_suffix(path.suffix + ".tmp")
    tmp.write_text(json.dumps(obj, indent=1, allow_nan=False))
    os.replace(tmp, path)
