"""The nominal runs a detector is fitted to: :func:`nominal_sensors` of datasets or bags.

``propanom-fit-detector`` and the experiment read them here; a dataset gives the nominal
trials of one split, a bag (or a folder of bags) every nominal run in it.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

import numpy as np

from propanom_sim import bags, catalog
from propanom_sim.bag2data import expand_bag_paths
from propanom_sim.dataset import Dataset


def _is_dataset(path: Path) -> bool:
    return (Path(path) / "dataset.json").is_file()


def nominal_sensors(sources: Sequence[Path], split: str = "train", max_trials: int = 0):
    """(N, n, P) float64 sensors of the nominal runs in datasets or bags, and where from."""
    arrays, origin = [], []
    for source in map(Path, sources):
        if _is_dataset(source):
            ds = Dataset.open(source)
            idx = np.asarray(ds.split[split]) if split != "all" else np.arange(ds.n_trials)
            idx = idx[ds.class_ids[idx] == catalog.NOMINAL]
            arrays.append(np.asarray(ds.sensors[np.sort(idx)], dtype=np.float64))
            origin.append(f"{source} ({split} split, {len(idx)} nominal trials)")
        else:
            for path in expand_bag_paths([source]):
                runs = [r for r in bags.read_runs(path) if r.class_id in (0, None)]
                if runs:
                    arrays.append(np.stack([r.sensors for r in runs]))
                    origin.append(f"{path} ({len(runs)} nominal runs)")
    if not arrays:
        raise ValueError("no nominal trials in " + ", ".join(map(str, sources)))
    sensors = np.concatenate(arrays)
    if max_trials:
        sensors = sensors[:max_trials]
    return sensors, origin
